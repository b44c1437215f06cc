#include "tools/eval/eval.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <map>
#include <sstream>

namespace rivermap::eval {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kDegPerRad = 180.0 / M_PI;
constexpr double kSecondsPerNs = 1e-9;

Eigen::Vector3d vec(const Vec3& v) { return {v[0], v[1], v[2]}; }
Eigen::Quaterniond quat(const Quat& q) { return Eigen::Quaterniond(q[0], q[1], q[2], q[3]).normalized(); }
bool finite3(const Vec3& v) { return std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]); }

// Closest point of segment a-b to p.
Eigen::Vector3d closest_on_segment(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& p) {
  const Eigen::Vector3d ab = b - a;
  const double len2 = ab.squaredNorm();
  const double t = len2 > 0.0 ? std::clamp((p - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
  return a + t * ab;
}

// An estimate paired with gt interpolated at its time.
struct Pair {
  const PoseSample* est;
  PoseSample gt;
};
std::vector<Pair> pair_with_gt(std::span<const PoseSample> gt, std::span<const PoseSample> est) {
  std::vector<Pair> out;
  for (const PoseSample& e : est) {
    if (!finite3(e.position_m)) continue;
    std::optional<PoseSample> g = interpolate(gt, e.t_ns);
    if (g) out.push_back({&e, *g});
  }
  std::stable_sort(out.begin(), out.end(), [](const Pair& a, const Pair& b) { return a.est->t_ns < b.est->t_ns; });
  return out;
}

}  // namespace

std::optional<PoseSample> interpolate(std::span<const PoseSample> gt, std::uint64_t t_ns) {
  if (gt.empty() || t_ns < gt.front().t_ns || t_ns > gt.back().t_ns) return std::nullopt;
  auto hi = std::lower_bound(gt.begin(), gt.end(), t_ns, [](const PoseSample& s, std::uint64_t t) { return s.t_ns < t; });
  if (hi->t_ns == t_ns || hi == gt.begin()) return *hi;
  const PoseSample& b = *hi;
  const PoseSample& a = *(hi - 1);
  const double f = static_cast<double>(t_ns - a.t_ns) / static_cast<double>(b.t_ns - a.t_ns);
  PoseSample r;
  r.t_ns = t_ns;
  for (int k = 0; k < 3; ++k) {
    r.position_m[k] = a.position_m[k] + f * (b.position_m[k] - a.position_m[k]);
    r.velocity_m_s[k] = a.velocity_m_s[k] + f * (b.velocity_m_s[k] - a.velocity_m_s[k]);
  }
  const Eigen::Quaterniond q = quat(a.orientation_q).slerp(f, quat(b.orientation_q));
  r.orientation_q = {q.w(), q.x(), q.y(), q.z()};
  return r;
}

std::optional<AteResult> absolute_trajectory_error(std::span<const PoseSample> gt, std::span<const PoseSample> est) {
  const std::vector<Pair> pairs = pair_with_gt(gt, est);
  if (pairs.empty()) return std::nullopt;
  const Eigen::Index n = static_cast<Eigen::Index>(pairs.size());
  Eigen::Matrix3Xd src(3, n), dst(3, n);
  double sum2 = 0.0;
  for (Eigen::Index k = 0; k < n; ++k) {
    src.col(k) = vec(pairs[k].est->position_m);
    dst.col(k) = vec(pairs[k].gt.position_m);
    sum2 += (src.col(k) - dst.col(k)).squaredNorm();
  }
  AteResult r;
  r.pose_count = pairs.size();
  r.ate_m = std::sqrt(sum2 / static_cast<double>(n));
  const Eigen::Matrix4d T = Eigen::umeyama(src, dst, /*with_scaling=*/false);
  const Eigen::Matrix3Xd aligned = (T.topLeftCorner<3, 3>() * src).colwise() + T.topRightCorner<3, 1>();
  r.ate_aligned_m = std::sqrt((aligned - dst).colwise().squaredNorm().sum() / static_cast<double>(n));
  return r;
}

std::optional<RpeResult> relative_pose_error(std::span<const PoseSample> gt, std::span<const PoseSample> est,
                                             double segment_m) {
  const std::vector<Pair> pairs = pair_with_gt(gt, est);
  if (pairs.size() < 2 || !(segment_m > 0.0)) return std::nullopt;
  // Cumulative gt path length at each gt sample, then s(t) at each estimate.
  std::vector<double> s_gt(gt.size(), 0.0);
  for (std::size_t k = 1; k < gt.size(); ++k) {
    s_gt[k] = s_gt[k - 1] + (vec(gt[k].position_m) - vec(gt[k - 1].position_m)).norm();
  }
  std::vector<double> s(pairs.size());
  for (std::size_t k = 0; k < pairs.size(); ++k) {
    const std::uint64_t t = pairs[k].est->t_ns;
    auto hi = std::lower_bound(gt.begin(), gt.end(), t, [](const PoseSample& g, std::uint64_t v) { return g.t_ns < v; });
    const std::size_t i = static_cast<std::size_t>(hi - gt.begin());
    if (hi->t_ns == t || i == 0) {
      s[k] = s_gt[i];
    } else {
      // Within a gt step the path is the straight segment: its length to the interpolated point.
      s[k] = s_gt[i - 1] + (vec(pairs[k].gt.position_m) - vec(gt[i - 1].position_m)).norm();
    }
  }
  double sum = 0.0;
  std::size_t count = 0;
  std::size_t j = 0;
  for (std::size_t i = 0; i < pairs.size(); ++i) {
    j = std::max(j, i + 1);
    while (j < pairs.size() && s[j] - s[i] < segment_m) ++j;
    if (j >= pairs.size()) break;  // later i only have shorter tails
    const double d = s[j] - s[i];
    const Eigen::Vector3d dg =
        quat(pairs[i].gt.orientation_q).conjugate() * (vec(pairs[j].gt.position_m) - vec(pairs[i].gt.position_m));
    const Eigen::Vector3d de = quat(pairs[i].est->orientation_q).conjugate() *
                               (vec(pairs[j].est->position_m) - vec(pairs[i].est->position_m));
    sum += (dg - de).norm() / d;
    ++count;
  }
  if (count == 0) return std::nullopt;
  return RpeResult{100.0 * sum / static_cast<double>(count), count};
}

bool SegmentationAccumulator::add(const MaskFrame& m, const ProbabilityFrame& p) {
  const std::size_t n = static_cast<std::size_t>(m.width_px) * m.height_px;
  if (p.width_px != m.width_px || p.height_px != m.height_px || p.probability.size() != n || m.mask.size() != n) {
    return false;
  }
  const double centre_u = (static_cast<double>(m.width_px) - 1.0) / 2.0;
  const bool horizon_known = std::isfinite(m.horizon_row_px);
  for (std::size_t v = 0; v < m.height_px; ++v) {
    for (std::size_t u = 0; u < m.width_px; ++u) {
      const std::size_t idx = v * m.width_px + u;
      const bool truth_river = m.mask[idx] != 0;
      const std::uint8_t value = p.probability[idx];
      const bool predicted = value >= kRiverProbabilityThreshold && value != kRiverNotEvaluated;
      // Baseline: river strictly below the true horizon line.
      const double horizon_v =
          static_cast<double>(m.horizon_row_px) + static_cast<double>(m.horizon_slope) * (static_cast<double>(u) - centre_u);
      const bool below = horizon_known && static_cast<double>(v) > horizon_v;
      errors_ += predicted != truth_river ? 1 : 0;
      baseline_errors_ += below != truth_river ? 1 : 0;
    }
  }
  pixels_ += n;
  ++frames_;
  return true;
}

std::optional<SegResult> SegmentationAccumulator::result() const {
  if (frames_ == 0 || pixels_ == 0) return std::nullopt;
  return SegResult{100.0 * static_cast<double>(errors_) / static_cast<double>(pixels_),
                   100.0 * static_cast<double>(baseline_errors_) / static_cast<double>(pixels_), frames_};
}

std::optional<SegResult> segmentation_error(std::span<const MaskFrame> truth, std::span<const ProbabilityFrame> pred) {
  std::map<std::pair<std::uint64_t, std::int32_t>, const MaskFrame*> by_key;
  for (const MaskFrame& m : truth) by_key[{m.t_ns, m.camera_frame}] = &m;
  SegmentationAccumulator acc;
  for (const ProbabilityFrame& p : pred) {
    auto it = by_key.find({p.t_ns, p.camera_frame});
    if (it != by_key.end()) static_cast<void>(acc.add(*it->second, p));  // a size mismatch is simply not matched
  }
  return acc.result();
}

// --- Centerline ---------------------------------------------------------------

namespace {
constexpr double kBucketM = 8.0;  // bucket edge of the segment grid
constexpr std::int64_t kMaxRingSearch = 64;  // rings (~500 m) before falling back to a full scan
std::int64_t bucket_of(double v) { return static_cast<std::int64_t>(std::floor(v / kBucketM)); }
}  // namespace

Centerline::Centerline(std::vector<Station> stations) : stations_(std::move(stations)) {
  if (stations_.empty()) return;
  const std::size_t segs = stations_.size() > 1 ? stations_.size() - 1 : 1;
  for (std::size_t s = 0; s < segs; ++s) {
    const Station& a = stations_[s];
    const Station& b = stations_[std::min(s + 1, stations_.size() - 1)];
    for (std::int64_t bx = bucket_of(std::min(a.east_m, b.east_m)); bx <= bucket_of(std::max(a.east_m, b.east_m)); ++bx) {
      for (std::int64_t by = bucket_of(std::min(a.north_m, b.north_m)); by <= bucket_of(std::max(a.north_m, b.north_m));
           ++by) {
        buckets_[key(bx, by)].push_back(static_cast<std::uint32_t>(s));
      }
    }
  }
}

Centerline::Nearest Centerline::segment_distance(std::size_t seg, double e, double n) const {
  const Station& a = stations_[seg];
  const Station& b = stations_[std::min(seg + 1, stations_.size() - 1)];
  const Eigen::Vector3d pa(a.east_m, a.north_m, 0.0), pb(b.east_m, b.north_m, 0.0), p(e, n, 0.0);
  const Eigen::Vector3d c = closest_on_segment(pa, pb, p);
  const bool a_nearer = (c - pa).squaredNorm() <= (c - pb).squaredNorm();
  return {(p - c).norm(), (a_nearer ? a.width_m : b.width_m) / 2.0};
}

std::optional<Centerline::Nearest> Centerline::nearest(double east_m, double north_m) const {
  if (stations_.empty()) return std::nullopt;
  const std::size_t segs = stations_.size() > 1 ? stations_.size() - 1 : 1;
  std::optional<Nearest> best;
  const std::int64_t cx = bucket_of(east_m), cy = bucket_of(north_m);
  // Ring r holds buckets at Chebyshev distance r; anything outside ring r is
  // at least r * kBucketM away, so the search can stop once best beats that.
  for (std::int64_t r = 0; r <= kMaxRingSearch; ++r) {
    for (std::int64_t bx = cx - r; bx <= cx + r; ++bx) {
      for (std::int64_t by = cy - r; by <= cy + r; ++by) {
        if (std::max(std::abs(bx - cx), std::abs(by - cy)) != r) continue;
        auto it = buckets_.find(key(bx, by));
        if (it == buckets_.end()) continue;
        for (std::uint32_t s : it->second) {
          const Nearest d = segment_distance(s, east_m, north_m);
          if (!best || d.distance_m < best->distance_m) best = d;
        }
      }
    }
    if (best && best->distance_m <= static_cast<double>(r) * kBucketM) return best;
  }
  for (std::size_t s = 0; s < segs; ++s) {
    const Nearest d = segment_distance(s, east_m, north_m);
    if (!best || d.distance_m < best->distance_m) best = d;
  }
  return best;
}

std::optional<std::pair<std::size_t, double>> Centerline::nearest_station(double east_m, double north_m) const {
  std::optional<std::pair<std::size_t, double>> best;
  for (std::size_t i = 0; i < stations_.size(); ++i) {
    const double d = std::hypot(stations_[i].east_m - east_m, stations_[i].north_m - north_m);
    if (!best || d < best->second) best = {{i, d}};
  }
  return best;
}

// --- River map ---------------------------------------------------------------

void LatestTiles::add(MapTile tile) {
  const std::pair<std::int32_t, std::int32_t> k{tile.tile_east, tile.tile_north};
  auto it = latest_.find(k);
  if (it == latest_.end()) {
    latest_.emplace(k, std::move(tile));
  } else if (tile.t_ns >= it->second.t_ns) {
    it->second = std::move(tile);
  }
}

std::vector<MapTile> LatestTiles::tiles() const {
  std::vector<MapTile> out;
  out.reserve(latest_.size());
  for (const auto& [k, t] : latest_) out.push_back(t);
  return out;
}

std::vector<MapTile> latest_tiles(std::span<const MapTile> tiles) {
  LatestTiles latest;
  for (const MapTile& t : tiles) latest.add(t);
  return latest.tiles();
}

RiverMapResult river_map_accuracy(std::span<const MapTile> tiles, const Centerline& centerline) {
  RiverMapResult r;
  if (tiles.empty() || centerline.stations().empty()) return r;
  const std::uint16_t size = tiles.front().size_cells;
  const float res = tiles.front().resolution_m;
  auto cell_key = [](std::int64_t gx, std::int64_t gy) { return (gx << 32) ^ (gy & 0xffffffff); };
  // Global cell -> predicted river (observed cells only).
  std::unordered_map<std::int64_t, bool> predicted;
  struct Cell {
    std::int64_t gx, gy;
    double distance_m, half_width_m;
    bool pred;
  };
  std::vector<Cell> cells;
  std::uint64_t inter = 0, uni = 0;
  for (const MapTile& t : tiles) {
    const std::size_t n = static_cast<std::size_t>(t.size_cells) * t.size_cells;
    if (t.size_cells != size || t.resolution_m != res || t.cells.size() != n || !(t.resolution_m > 0.0f)) {
      ++r.tiles_skipped;
      continue;
    }
    for (std::size_t row = 0; row < t.size_cells; ++row) {
      for (std::size_t col = 0; col < t.size_cells; ++col) {
        const std::uint8_t v = t.cells[row * t.size_cells + col];
        if (v == kCellUnobserved) continue;
        const bool pred = (static_cast<int>(v) - kCellLogOddsOffset) * t.log_odds_scale > 0.0f;
        const double e = t.origin_east_m + (static_cast<double>(col) + 0.5) * t.resolution_m;
        const double nn = t.origin_north_m + (static_cast<double>(row) + 0.5) * t.resolution_m;
        const std::optional<Centerline::Nearest> near = centerline.nearest(e, nn);
        if (!near) continue;
        const bool truth = near->distance_m < near->half_width_m;
        inter += pred && truth ? 1 : 0;
        uni += pred || truth ? 1 : 0;
        const std::int64_t gx = static_cast<std::int64_t>(t.tile_east) * size + static_cast<std::int64_t>(col);
        const std::int64_t gy = static_cast<std::int64_t>(t.tile_north) * size + static_cast<std::int64_t>(row);
        predicted[cell_key(gx, gy)] = pred;
        cells.push_back({gx, gy, near->distance_m, near->half_width_m, pred});
        ++r.observed_cells;
      }
    }
  }
  if (uni > 0) r.iou = static_cast<double>(inter) / static_cast<double>(uni);
  double bank_sum = 0.0;
  constexpr std::array<std::array<int, 2>, 4> kNeighbours{{{1, 0}, {-1, 0}, {0, 1}, {0, -1}}};
  for (const Cell& c : cells) {
    if (!c.pred) continue;
    bool bank = false;
    for (const auto& d : kNeighbours) {
      auto it = predicted.find(cell_key(c.gx + d[0], c.gy + d[1]));
      if (it != predicted.end() && !it->second) bank = true;
    }
    if (!bank) continue;
    bank_sum += std::abs(c.distance_m - c.half_width_m);
    ++r.bank_cells;
  }
  if (r.bank_cells > 0) r.bank_error_m = bank_sum / static_cast<double>(r.bank_cells);
  return r;
}

// --- Products ----------------------------------------------------------------

WidthResult width_error(std::span<const WidthRow> rows, const Centerline& centerline) {
  WidthResult r;
  double sum = 0.0;
  for (const WidthRow& row : rows) {
    if (!row.width_m || !std::isfinite(*row.width_m)) {
      ++r.unobserved;
      continue;
    }
    const auto near = centerline.nearest_station(row.east_m, row.north_m);
    if (!near || !(near->second <= kWidthMatchRadiusM)) {
      ++r.unmatched;
      continue;
    }
    sum += std::abs(*row.width_m - centerline.stations()[near->first].width_m);
    ++r.stations;
  }
  if (r.stations > 0) r.width_mae_m = sum / static_cast<double>(r.stations);
  return r;
}

CanopyResult canopy_error(std::span<const CanopyRow> rows, const CanopyGrid& grid) {
  CanopyResult r;
  const std::size_t n = static_cast<std::size_t>(grid.width_cells) * grid.height_cells;
  if (!(grid.resolution_m > 0.0) || grid.canopy_top_m.size() != n) return r;
  const bool grade_clearance = grid.clearance_m.size() == n && grid.ground_m.size() == n;
  double sum_top = 0.0, bias_top = 0.0, sum_clear = 0.0, bias_clear = 0.0;
  for (const CanopyRow& row : rows) {
    if (!std::isfinite(row.east_m) || !std::isfinite(row.north_m)) continue;
    const double cx = std::floor((row.east_m - grid.origin_east_m) / grid.resolution_m);
    const double cy = std::floor((row.north_m - grid.origin_north_m) / grid.resolution_m);
    if (cx < 0.0 || cy < 0.0 || cx >= grid.width_cells || cy >= grid.height_cells) continue;
    const std::size_t i = static_cast<std::size_t>(cy) * grid.width_cells + static_cast<std::size_t>(cx);
    const double top = grid.canopy_top_m[i];
    if (std::isfinite(row.canopy_top_m) && std::isfinite(top)) {
      sum_top += std::abs(row.canopy_top_m - top);
      bias_top += row.canopy_top_m - top;
      ++r.cells;
    }
    if (!grade_clearance) continue;
    const double clear = grid.clearance_m[i];
    if (std::isfinite(row.clearance_m) && std::isfinite(clear) && grid.ground_m[i] <= kWaterGroundM) {
      sum_clear += std::abs(row.clearance_m - clear);
      bias_clear += row.clearance_m - clear;
      ++r.clearance_cells;
    }
  }
  if (r.cells > 0) {
    r.canopy_height_mae_m = sum_top / static_cast<double>(r.cells);
    r.canopy_height_bias_m = bias_top / static_cast<double>(r.cells);
  }
  if (r.clearance_cells > 0) {
    r.clearance_mae_m = sum_clear / static_cast<double>(r.clearance_cells);
    r.clearance_bias_m = bias_clear / static_cast<double>(r.clearance_cells);
  }
  return r;
}

// --- Obstacles -----------------------------------------------------------------

bool is_thin(ObstacleKind k) { return k == ObstacleKind::kBranch || k == ObstacleKind::kVine; }

SurfacePoint distance_to_surface(const Obstacle& o, const Vec3& p_m) {
  const Eigen::Vector3d p = vec(p_m), a = vec(o.p0_m), b = vec(o.p1_m);
  auto out = [](double d, const Eigen::Vector3d& q) { return SurfacePoint{d, {q.x(), q.y(), q.z()}}; };
  switch (o.kind) {
    case ObstacleKind::kTrunk:
    case ObstacleKind::kBranch:
    case ObstacleKind::kVine:
    case ObstacleKind::kCanopy: {
      // A sphere is a capsule with p1 == p0.
      const Eigen::Vector3d axis = o.kind == ObstacleKind::kCanopy ? a : closest_on_segment(a, b, p);
      const Eigen::Vector3d to_p = p - axis;
      const double d = to_p.norm();
      const Eigen::Vector3d surface = d > 0.0 ? Eigen::Vector3d(axis + to_p * (o.radius_m / d)) : axis;
      return out(d - o.radius_m, surface);
    }
    case ObstacleKind::kBridge:
    case ObstacleKind::kPier:
    case ObstacleKind::kBoat: {
      const Eigen::Vector3d lo = a.cwiseMin(b), hi = a.cwiseMax(b);
      const Eigen::Vector3d q = p.cwiseMax(lo).cwiseMin(hi);
      if (q != p) return out((p - q).norm(), q);
      const double inside = std::min((p - lo).minCoeff(), (hi - p).minCoeff());
      return out(-inside, p);
    }
  }
  return out(kInf, p);
}

namespace {
constexpr double kVoxelM = 1.0;  // voxel edge of the thin-obstacle index
std::int64_t voxel_of(double v) { return static_cast<std::int64_t>(std::floor(v / kVoxelM)); }
}  // namespace

std::int64_t ThinObstacleDetector::voxel_key(std::int64_t x, std::int64_t y, std::int64_t z) const {
  constexpr std::int64_t kBits = 21;
  constexpr std::int64_t kMask = (std::int64_t{1} << kBits) - 1;
  return ((x & kMask) << (2 * kBits)) | ((y & kMask) << kBits) | (z & kMask);
}

ThinObstacleDetector::ThinObstacleDetector(std::span<const Obstacle> obstacles, std::span<const PoseSample> gt,
                                           double range_m, double tolerance_m)
    : tolerance_m_(tolerance_m) {
  for (const Obstacle& o : obstacles) {
    if (!is_thin(o.kind)) continue;
    bool passed = false;
    for (const PoseSample& g : gt) {
      if (finite3(g.position_m) && distance_to_surface(o, g.position_m).distance_m <= range_m) {
        passed = true;
        break;
      }
    }
    if (passed) candidates_.push_back(o);
  }
  first_seen_ns_.assign(candidates_.size(), kNever);
  for (std::size_t i = 0; i < candidates_.size(); ++i) {
    const Obstacle& o = candidates_[i];
    const double pad = o.radius_m + tolerance_m_;
    for (std::int64_t x = voxel_of(std::min(o.p0_m[0], o.p1_m[0]) - pad); x <= voxel_of(std::max(o.p0_m[0], o.p1_m[0]) + pad); ++x) {
      for (std::int64_t y = voxel_of(std::min(o.p0_m[1], o.p1_m[1]) - pad); y <= voxel_of(std::max(o.p0_m[1], o.p1_m[1]) + pad); ++y) {
        for (std::int64_t z = voxel_of(std::min(o.p0_m[2], o.p1_m[2]) - pad); z <= voxel_of(std::max(o.p0_m[2], o.p1_m[2]) + pad); ++z) {
          voxels_[voxel_key(x, y, z)].push_back(static_cast<std::uint32_t>(i));
        }
      }
    }
  }
}

void ThinObstacleDetector::add_points(std::span<const Vec3> points_m, std::uint64_t t_ns) {
  for (const Vec3& p : points_m) {
    if (!finite3(p)) continue;
    auto it = voxels_.find(voxel_key(voxel_of(p[0]), voxel_of(p[1]), voxel_of(p[2])));
    if (it == voxels_.end()) continue;
    for (std::uint32_t i : it->second) {
      if (t_ns < first_seen_ns_[i] && distance_to_surface(candidates_[i], p).distance_m <= tolerance_m_) first_seen_ns_[i] = t_ns;
    }
  }
}

std::size_t ThinObstacleDetector::detected() const {
  return static_cast<std::size_t>(std::count_if(first_seen_ns_.begin(), first_seen_ns_.end(), [](std::uint64_t t) { return t != kNever; }));
}

StoppingResult ThinObstacleDetector::mapped_before_stopping(std::span<const PoseSample> gt, const SafetyParams& p,
                                                            double min_thickness_m) const {
  StoppingResult r;
  for (std::size_t i = 0; i < candidates_.size(); ++i) {
    const Obstacle& o = candidates_[i];
    if (2.0 * o.radius_m < min_thickness_m) continue;
    if (first_seen_ns_[i] != kNever) {
      const std::optional<PoseSample> at = interpolate(gt, first_seen_ns_[i]);
      if (at && finite3(at->position_m)) {
        const double d = std::max(0.0, distance_to_surface(o, at->position_m).distance_m);
        r.min_detect_distance_m = r.min_detect_distance_m ? std::min(*r.min_detect_distance_m, d) : d;
      }
    }
    std::optional<std::uint64_t> reach_ns;
    for (const PoseSample& g : gt) {
      if (!finite3(g.position_m) || !finite3(g.velocity_m_s)) continue;
      const SurfacePoint sp = distance_to_surface(o, g.position_m);
      bool reached = sp.distance_m <= p.margin_m;
      if (!reached) {
        const Eigen::Vector3d u = (vec(sp.nearest_m) - vec(g.position_m)).normalized();
        reached = vec(g.velocity_m_s).dot(u) > safe_speed_m_s(sp.distance_m, p);
      }
      if (reached) {
        reach_ns = g.t_ns;
        break;
      }
    }
    if (!reach_ns) continue;
    ++r.reached;
    if (first_seen_ns_[i] == kNever || first_seen_ns_[i] >= *reach_ns) continue;
    ++r.mapped_in_time;
    const double lead_s = static_cast<double>(*reach_ns - first_seen_ns_[i]) * kSecondsPerNs;
    r.min_lead_s = r.min_lead_s ? std::min(*r.min_lead_s, lead_s) : lead_s;
  }
  return r;
}

// --- Safety -------------------------------------------------------------------

double safe_speed_m_s(double distance_m, const SafetyParams& p) {
  const double room = distance_m - p.margin_m;
  if (!(room > 0.0)) return 0.0;
  // v^2 / a + t_a v - room = 0, the positive root.
  const double a = p.accel_m_s2;
  return 0.5 * a * (-p.reaction_s + std::sqrt(p.reaction_s * p.reaction_s + 4.0 * room / a));
}

double published_limit_m_s(const LimitSample& l, const Quat& q_world_body, const Vec3& u_world) {
  if (l.fail_safe || !std::isfinite(l.increment_deg) || !std::isfinite(l.angle_offset_deg) ||
      !std::isfinite(l.max_speed_up_m_s) || !std::isfinite(l.max_speed_down_m_s)) {
    return 0.0;
  }
  for (float s : l.max_speed_m_s) {
    if (!std::isfinite(s)) return 0.0;
  }
  const Eigen::Vector3d uw = vec(u_world);
  const double elevation_rad = std::asin(std::clamp(uw.z() / uw.norm(), -1.0, 1.0));  // ENU: z up
  if (std::abs(elevation_rad) > kLimitSectorElevationRad) {
    return elevation_rad > 0.0 ? l.max_speed_up_m_s : l.max_speed_down_m_s;
  }
  const Eigen::Vector3d u = quat(q_world_body).conjugate() * uw;  // FRD
  const double azimuth_deg = std::atan2(u.y(), u.x()) * kDegPerRad;
  std::size_t best = 0;
  double best_diff = kInf;
  for (std::size_t i = 0; i < kLimitSectors; ++i) {
    const double centre = l.angle_offset_deg + static_cast<double>(i) * l.increment_deg;
    const double diff = std::abs(std::remainder(azimuth_deg - centre, 360.0));
    if (diff < best_diff) {
      best_diff = diff;
      best = i;
    }
  }
  return l.max_speed_m_s[best];
}

LimitResult limit_violations(std::span<const PoseSample> gt, std::span<const Obstacle> obstacles,
                             std::span<const LimitSample> limits, const SafetyParams& p) {
  LimitResult r;
  double along_sum = 0.0;
  std::size_t along_n = 0;
  for (const LimitSample& l : limits) {
    const std::optional<PoseSample> s = interpolate(gt, l.t_ns);
    if (!s || !finite3(s->position_m) || !finite3(s->velocity_m_s)) continue;
    ++r.messages;
    const Eigen::Vector3d pos = vec(s->position_m), v = vec(s->velocity_m_s);
    if (v.norm() >= kAlongTrackMinSpeedMS) {
      const Eigen::Vector3d u = v.normalized();
      along_sum += published_limit_m_s(l, s->orientation_q, {u.x(), u.y(), u.z()});
      ++along_n;
    }
    bool violated = false;
    for (const Obstacle& o : obstacles) {
      const SurfacePoint sp = distance_to_surface(o, s->position_m);
      if (!(sp.distance_m > 0.0) || sp.distance_m > p.range_m) continue;
      const Eigen::Vector3d u = (vec(sp.nearest_m) - pos).normalized();
      const double v_toward = v.dot(u);
      if (v_toward <= safe_speed_m_s(sp.distance_m, p)) continue;
      if (published_limit_m_s(l, s->orientation_q, {u.x(), u.y(), u.z()}) >= v_toward) {
        violated = true;
        break;
      }
    }
    r.violations += violated ? 1 : 0;
  }
  if (along_n > 0) r.mean_along_track_m_s = along_sum / static_cast<double>(along_n);
  return r;
}

// --- Readers ------------------------------------------------------------------

namespace {

// A minimal JSON walker: enough to skip any value and read top-level
// strings and numbers.
class JsonWalker {
 public:
  explicit JsonWalker(const std::string& s) : s_(s) {}
  void ws() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\n' || s_[i_] == '\r' || s_[i_] == '\t')) ++i_;
  }
  bool eat(char c) {
    ws();
    if (i_ < s_.size() && s_[i_] == c) {
      ++i_;
      return true;
    }
    return false;
  }
  char peek() {
    ws();
    return i_ < s_.size() ? s_[i_] : '\0';
  }
  std::optional<std::string> string() {
    if (!eat('"')) return std::nullopt;
    std::string out;
    while (i_ < s_.size() && s_[i_] != '"') {
      char c = s_[i_++];
      if (c == '\\') {
        if (i_ >= s_.size()) return std::nullopt;
        const char e = s_[i_++];
        switch (e) {
          case 'n': c = '\n'; break;
          case 't': c = '\t'; break;
          case 'r': c = '\r'; break;
          case 'b': c = '\b'; break;
          case 'f': c = '\f'; break;
          case 'u': {
            constexpr std::size_t kHexDigits = 4;
            if (i_ + kHexDigits > s_.size()) return std::nullopt;
            const long code = std::strtol(s_.substr(i_, kHexDigits).c_str(), nullptr, 16);
            i_ += kHexDigits;
            c = static_cast<char>(code);  // summary.json only escapes control characters
            break;
          }
          default: c = e;
        }
      }
      out.push_back(c);
    }
    if (!eat('"')) return std::nullopt;
    return out;
  }
  // The raw text of a scalar (number, true, false, null).
  std::string scalar() {
    ws();
    const std::size_t start = i_;
    while (i_ < s_.size() && s_[i_] != ',' && s_[i_] != '}' && s_[i_] != ']' && s_[i_] != ' ' && s_[i_] != '\n') ++i_;
    return s_.substr(start, i_ - start);
  }
  bool skip_value() {
    const char c = peek();
    if (c == '"') return string().has_value();
    if (c == '{' || c == '[') {
      const char close = c == '{' ? '}' : ']';
      ++i_;
      if (eat(close)) return true;
      do {
        if (close == '}' && (!string() || !eat(':'))) return false;
        if (!skip_value()) return false;
      } while (eat(','));
      return eat(close);
    }
    return !scalar().empty();
  }

 private:
  const std::string& s_;
  std::size_t i_ = 0;
};

std::vector<std::string> split(const std::string& line, char sep) {
  std::vector<std::string> out;
  std::string cur;
  std::istringstream in(line);
  while (std::getline(in, cur, sep)) {
    while (!cur.empty() && (cur.back() == '\r' || cur.back() == ' ')) cur.pop_back();
    while (!cur.empty() && cur.front() == ' ') cur.erase(cur.begin());
    out.push_back(cur);
  }
  return out;
}

// "nan" (any case) parses to NaN, as strtod does.
std::optional<double> number(const std::string& s) {
  if (s.empty()) return std::nullopt;
  char* end = nullptr;
  const double v = std::strtod(s.c_str(), &end);
  if (end == s.c_str() || *end != '\0') return std::nullopt;
  return v;
}

// Splits a CSV with the expected header into rows of fields.
Result<std::vector<std::vector<std::string>>> read_csv(const std::string& text, const std::string& header) {
  std::istringstream in(text);
  std::string line;
  if (!std::getline(in, line) || split(line, ',') != split(header, ',')) {
    return Status(ErrorCode::kCorrupt, "expected the header '" + header + "'");
  }
  const std::size_t columns = split(header, ',').size();
  std::vector<std::vector<std::string>> rows;
  std::size_t line_no = 1;
  while (std::getline(in, line)) {
    ++line_no;
    if (line.empty() || line == "\r") continue;
    std::vector<std::string> f = split(line, ',');
    if (f.size() != columns) {
      return Status(ErrorCode::kCorrupt, "line " + std::to_string(line_no) + ": expected " + std::to_string(columns) +
                                             " fields");
    }
    rows.push_back(std::move(f));
  }
  return rows;
}

}  // namespace

namespace {

std::optional<std::uint64_t> json_count(const std::string& v) {
  if (v.empty() || v[0] == '-') return std::nullopt;
  char* end = nullptr;
  errno = 0;
  const unsigned long long n = std::strtoull(v.c_str(), &end, 10);
  if (*end != '\0' || errno == ERANGE) return std::nullopt;
  return n;
}

// "modules": [{"name": ..., "memory_used_bytes": N, "memory_budget_bytes": N, ...}, ...]
Status parse_modules(JsonWalker& j, std::vector<ModuleMemory>& out) {
  if (!j.eat('[')) return Status(ErrorCode::kCorrupt, "\"modules\" is not an array");
  if (j.eat(']')) return Status::ok();
  do {
    if (!j.eat('{')) return Status(ErrorCode::kCorrupt, "\"modules\" holds a non-object");
    ModuleMemory m;
    if (!j.eat('}')) {
      do {
        const std::optional<std::string> key = j.string();
        if (!key || !j.eat(':')) return Status(ErrorCode::kCorrupt, "malformed JSON in \"modules\"");
        if (*key == "name") {
          const std::optional<std::string> v = j.string();
          if (!v) return Status(ErrorCode::kCorrupt, "a module \"name\" is not a string");
          m.name = *v;
        } else if (*key == "memory_used_bytes" || *key == "memory_budget_bytes") {
          const std::optional<std::uint64_t> n = json_count(j.scalar());
          if (!n) return Status(ErrorCode::kCorrupt, "a module's \"" + *key + "\" is not a count");
          (*key == "memory_used_bytes" ? m.used_bytes : m.budget_bytes) = *n;
        } else if (!j.skip_value()) {
          return Status(ErrorCode::kCorrupt, "malformed JSON at module key \"" + *key + "\"");
        }
      } while (j.eat(','));
      if (!j.eat('}')) return Status(ErrorCode::kCorrupt, "malformed JSON in \"modules\"");
    }
    out.push_back(std::move(m));
  } while (j.eat(','));
  if (!j.eat(']')) return Status(ErrorCode::kCorrupt, "malformed JSON in \"modules\"");
  return Status::ok();
}

}  // namespace

Result<RunSummary> parse_summary_json(const std::string& text) {
  JsonWalker j(text);
  if (!j.eat('{')) return Status(ErrorCode::kCorrupt, "not a JSON object");
  RunSummary s;
  bool have_input = false, have_misses = false;
  if (!j.eat('}')) {
    do {
      const std::optional<std::string> key = j.string();
      if (!key || !j.eat(':')) return Status(ErrorCode::kCorrupt, "malformed JSON");
      if (*key == "input") {
        const std::optional<std::string> v = j.string();
        if (!v) return Status(ErrorCode::kCorrupt, "\"input\" is not a string");
        s.input = *v;
        have_input = true;
      } else if (*key == "deadline_misses") {
        const std::optional<std::uint64_t> n = json_count(j.scalar());
        if (!n) return Status(ErrorCode::kCorrupt, "\"deadline_misses\" is not a count");
        s.deadline_misses = *n;
        have_misses = true;
      } else if (*key == "modules") {
        if (Status st = parse_modules(j, s.modules); !st) return st;
      } else if (!j.skip_value()) {
        return Status(ErrorCode::kCorrupt, "malformed JSON at key \"" + *key + "\"");
      }
    } while (j.eat(','));
    if (!j.eat('}')) return Status(ErrorCode::kCorrupt, "malformed JSON");
  }
  if (!have_input) return Status(ErrorCode::kCorrupt, "no \"input\" key");
  if (!have_misses) return Status(ErrorCode::kCorrupt, "no \"deadline_misses\" key");
  return s;
}

Result<std::vector<WidthRow>> parse_width_csv(const std::string& text) {
  Result<std::vector<std::vector<std::string>>> rows = read_csv(text, "station_m,width_m,width_sigma_m,east_m,north_m");
  if (!rows) return rows.status();
  std::vector<WidthRow> out;
  for (const std::vector<std::string>& f : *rows) {
    WidthRow r;
    const std::optional<double> station = number(f[0]), sigma = number(f[2]), east = number(f[3]), north = number(f[4]);
    const std::optional<double> width = f[1] == "unobserved" ? std::optional<double>(0.0) : number(f[1]);
    if (!station || !width || !sigma || !east || !north) {
      return Status(ErrorCode::kCorrupt, "row " + std::to_string(out.size() + 1) + ": not a number");
    }
    r.station_m = *station;
    r.width_m = f[1] == "unobserved" ? std::nullopt : width;
    r.width_sigma_m = *sigma;
    r.east_m = *east;
    r.north_m = *north;
    out.push_back(r);
  }
  return out;
}

Result<std::vector<CanopyRow>> parse_canopy_csv(const std::string& text) {
  Result<std::vector<std::vector<std::string>>> rows = read_csv(text, "east_m,north_m,canopy_top_m,clearance_m,corridor_m");
  if (!rows) return rows.status();
  std::vector<CanopyRow> out;
  for (const std::vector<std::string>& f : *rows) {
    const std::optional<double> e = number(f[0]), n = number(f[1]), top = number(f[2]), clear = number(f[3]);
    if (!e || !n || !top || !clear) {
      return Status(ErrorCode::kCorrupt, "row " + std::to_string(out.size() + 1) + ": not a number");
    }
    out.push_back({*e, *n, *top, *clear});
  }
  return out;
}

}  // namespace rivermap::eval
