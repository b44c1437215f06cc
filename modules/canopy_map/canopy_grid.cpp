#include "modules/canopy_map/canopy_grid.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

namespace rivermap::canopy {

namespace {
constexpr int kTileShift = 5;  // log2(kTileCells): floor division of a signed cell index
static_assert((1 << kTileShift) == CanopyGrid::kTileCells);
constexpr double kMinRayM = 1e-6;       // a point on the origin has no ray
constexpr double kBinEpsilon = 1e-9;    // a bound exactly on a bin edge belongs to the upper bin
constexpr int kByteMax = 255;
constexpr int kByteMin = 1;             // 0 is "never observed"
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

std::int64_t cell_of(double v, double size) { return static_cast<std::int64_t>(std::floor(v / size)); }
}  // namespace

std::size_t CanopyGrid::bins_for(const GridConfig& c) {
  if (!(c.z_resolution_m > 0)) return 0;
  return static_cast<std::size_t>(std::ceil((c.below_water_m + c.max_height_m) / c.z_resolution_m - kBinEpsilon));
}

std::size_t CanopyGrid::bytes_for(const GridConfig& c) {
  return c.pool_tiles * kColumns * bins_for(c) + c.pool_tiles * sizeof(Tile);
}

bool CanopyGrid::configure(const GridConfig& c) {
  if (!(c.resolution_m > 0) || !(c.z_resolution_m > 0) || !(c.max_height_m > 0) || c.below_water_m < 0 ||
      c.water_margin_m < 0 || !(c.max_ray_m > 0) || c.hit_guard_m < 0 || c.max_ray_m > c.working_half_extent_m ||
      c.pool_tiles == 0 || !(c.hit_log_odds > 0) || !(c.miss_log_odds > 0) || !(c.min_log_odds < 0) ||
      !(c.max_log_odds > 0)) {
    return false;
  }
  const int lo = kZeroLevel + static_cast<int>(std::lround(c.min_log_odds / kLogOddsScale));
  const int hi = kZeroLevel + static_cast<int>(std::lround(c.max_log_odds / kLogOddsScale));
  if (lo < kByteMin || hi > kByteMax) return false;
  cfg_ = c;
  bins_ = bins_for(c);
  v_min_ = lo, v_max_ = hi;
  hit_step_ = std::max(1, static_cast<int>(std::lround(c.hit_log_odds / kLogOddsScale)));
  miss_step_ = std::max(1, static_cast<int>(std::lround(c.miss_log_odds / kLogOddsScale)));
  slab_.assign(c.pool_tiles * kColumns * bins_, 0);
  tiles_.assign(c.pool_tiles, Tile{});
  for (std::size_t i = 0; i < tiles_.size(); ++i) tiles_[i].bins = slab_.data() + i * kColumns * bins_;
  last_ = nullptr;
  return true;
}

std::size_t CanopyGrid::active_tiles() const {
  return static_cast<std::size_t>(std::count_if(tiles_.begin(), tiles_.end(), [](const Tile& t) { return t.active; }));
}

void CanopyGrid::recentre(double east_m, double north_m, const std::function<void(const Tile&)>& on_evict) {
  centre_e_m_ = east_m, centre_n_m_ = north_m;
  const double edge = tile_edge_m(), h = cfg_.working_half_extent_m;
  for (Tile& t : tiles_) {
    if (!t.active) continue;
    const double e0 = t.te * edge, n0 = t.tn * edge;
    const bool outside = e0 + edge <= east_m - h || e0 >= east_m + h || n0 + edge <= north_m - h || n0 >= north_m + h;
    if (!outside) continue;
    if (on_evict) on_evict(t);
    t.active = false;
    t.dirty = false;
    if (last_ == &t) last_ = nullptr;
  }
}

const CanopyGrid::Tile* CanopyGrid::find_tile(std::int32_t te, std::int32_t tn) const {
  for (const Tile& t : tiles_) {
    if (t.active && t.te == te && t.tn == tn) return &t;
  }
  return nullptr;
}

CanopyGrid::Tile* CanopyGrid::tile_for(std::int64_t ix, std::int64_t iy, bool create) {
  const auto te = static_cast<std::int32_t>(ix >> kTileShift), tn = static_cast<std::int32_t>(iy >> kTileShift);
  if (last_ != nullptr && last_->active && last_->te == te && last_->tn == tn) return last_;
  for (Tile& t : tiles_) {
    if (t.active && t.te == te && t.tn == tn) {
      last_ = &t;
      return last_;
    }
  }
  if (!create) return nullptr;
  for (Tile& t : tiles_) {
    if (t.active) continue;
    t.active = true;
    t.te = te, t.tn = tn;
    t.k0 = cell_of(water_level_m_ - cfg_.below_water_m, cfg_.z_resolution_m);
    t.water_level_m = static_cast<float>(water_level_m_);
    t.dirty = false;
    t.t_sample_ns = 0;
    std::memset(t.bins, 0, kColumns * bins_);
    last_ = &t;
    return last_;
  }
  return nullptr;
}

void CanopyGrid::update(std::int64_t ix, std::int64_t iy, std::int64_t iz, bool hit, std::uint64_t t_ns,
                        InsertStats& s) {
  Tile* t = tile_for(ix, iy, true);
  if (t == nullptr) {
    ++s.dropped_voxels;
    return;
  }
  const std::int64_t b = iz - t->k0;
  if (b < 0 || b >= static_cast<std::int64_t>(bins_)) return;
  const std::int64_t cx = ix - (static_cast<std::int64_t>(t->te) << kTileShift);
  const std::int64_t cy = iy - (static_cast<std::int64_t>(t->tn) << kTileShift);
  const std::size_t col = static_cast<std::size_t>(cy * kTileCells + cx);
  std::uint8_t& v = t->bins[col * bins_ + static_cast<std::size_t>(b)];
  const int cur = v == 0 ? kZeroLevel : v;
  v = static_cast<std::uint8_t>(hit ? std::min(cur + hit_step_, v_max_) : std::max(cur - miss_step_, v_min_));
  t->dirty = true;
  t->t_sample_ns = std::max(t->t_sample_ns, t_ns);
  t->water_level_m = static_cast<float>(water_level_m_);
  ++(hit ? s.voxels_hit : s.voxels_missed);
}

void CanopyGrid::cast(const std::array<double, 3>& o, const GridPoint& p, std::uint64_t t_ns, InsertStats& s) {
  const std::array<double, 3> delta{p.x_m - o[0], p.y_m - o[1], p.z_m - o[2]};
  const double len = std::sqrt(delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2]);
  const bool solid = p.kind == PointKind::kReturn;
  const bool hit = solid && len <= cfg_.max_ray_m;
  const double reach = std::min(len, cfg_.max_ray_m);
  const double clear = solid ? std::min(reach, len - cfg_.hit_guard_m) : reach;
  if (clear > 0 && len > kMinRayM) {
    // 3D DDA over the lattice, in metres along the unit direction.
    const std::array<double, 3> size{cfg_.resolution_m, cfg_.resolution_m, cfg_.z_resolution_m};
    std::array<std::int64_t, 3> idx{};
    std::array<int, 3> step{};
    std::array<double, 3> t_max{}, t_delta{};
    for (std::size_t a = 0; a < 3; ++a) {
      const double d = delta[a] / len;
      idx[a] = cell_of(o[a], size[a]);
      if (d > 0) {
        step[a] = 1;
        t_max[a] = (static_cast<double>(idx[a] + 1) * size[a] - o[a]) / d;
        t_delta[a] = size[a] / d;
      } else if (d < 0) {
        step[a] = -1;
        t_max[a] = (static_cast<double>(idx[a]) * size[a] - o[a]) / d;
        t_delta[a] = -size[a] / d;
      } else {
        t_max[a] = t_delta[a] = std::numeric_limits<double>::infinity();
      }
    }
    // Each DDA step moves one voxel along one axis: this bounds the loop.
    const std::int64_t max_steps = static_cast<std::int64_t>(
        std::ceil(2.0 * clear / cfg_.resolution_m + clear / cfg_.z_resolution_m)) + 3;
    for (std::int64_t n = 0; n < max_steps; ++n) {
      update(idx[0], idx[1], idx[2], false, t_ns, s);
      const std::size_t a = t_max[0] < t_max[1] ? (t_max[0] < t_max[2] ? 0 : 2) : (t_max[1] < t_max[2] ? 1 : 2);
      if (t_max[a] > clear) break;
      idx[a] += step[a];
      t_max[a] += t_delta[a];
    }
  }
  if (hit) {
    update(cell_of(p.x_m, cfg_.resolution_m), cell_of(p.y_m, cfg_.resolution_m), cell_of(p.z_m, cfg_.z_resolution_m),
           true, t_ns, s);
  }
}

CanopyGrid::InsertStats CanopyGrid::insert(const std::array<double, 3>& origin_m, std::span<const GridPoint> points,
                                           std::uint64_t t_sample_ns) {
  InsertStats s;
  for (const GridPoint& p : points) cast(origin_m, p, t_sample_ns, s);
  return s;
}

void CanopyGrid::summarize(const Tile& t, std::span<ColumnSummary> out) const {
  const double dz = cfg_.z_resolution_m;
  const double base_z = static_cast<double>(t.k0) * dz;
  const double w = t.water_level_m;
  const auto n = static_cast<std::int64_t>(bins_);
  const std::int64_t kf =
      std::clamp<std::int64_t>(static_cast<std::int64_t>(std::ceil((w + cfg_.water_margin_m - base_z) / dz - kBinEpsilon)), 0, n);
  const auto height = [&](std::int64_t k) { return static_cast<float>(base_z + static_cast<double>(k) * dz - w); };
  for (std::size_t c = 0; c < kColumns && c < out.size(); ++c) {
    const std::uint8_t* b = t.bins + c * bins_;
    std::int64_t lo = -1, hi = -1;
    bool observed = false;
    for (std::int64_t k = kf; k < n; ++k) {
      const std::uint8_t v = b[k];
      if (v == 0) continue;
      observed = true;
      if (v > kZeroLevel) {
        if (lo < 0) lo = k;
        hi = k;
      }
    }
    ColumnSummary& o = out[c];
    if (!observed) {
      o = ColumnSummary{ColumnState::kUnobserved, kNaN, kNaN, kNaN};
      continue;
    }
    std::int64_t run = kf;
    while (run < n && b[run] != 0 && b[run] < kZeroLevel) ++run;
    o.state = lo >= 0 ? ColumnState::kOccupied : ColumnState::kFree;
    o.canopy_top_m = hi >= 0 ? height(hi + 1) : kNaN;
    o.clearance_m = lo >= 0 ? height(lo) : kNaN;
    o.corridor_m = run == kf ? 0.0f : height(run);
  }
}

double CanopyGrid::log_odds_at(double x_m, double y_m, double z_m) const {
  const std::int64_t ix = cell_of(x_m, cfg_.resolution_m), iy = cell_of(y_m, cfg_.resolution_m);
  const Tile* t = find_tile(static_cast<std::int32_t>(ix >> kTileShift), static_cast<std::int32_t>(iy >> kTileShift));
  if (t == nullptr) return std::numeric_limits<double>::quiet_NaN();
  const std::int64_t b = cell_of(z_m, cfg_.z_resolution_m) - t->k0;
  if (b < 0 || b >= static_cast<std::int64_t>(bins_)) return std::numeric_limits<double>::quiet_NaN();
  const std::int64_t cx = ix - (static_cast<std::int64_t>(t->te) << kTileShift);
  const std::int64_t cy = iy - (static_cast<std::int64_t>(t->tn) << kTileShift);
  const std::uint8_t v = t->bins[static_cast<std::size_t>(cy * kTileCells + cx) * bins_ + static_cast<std::size_t>(b)];
  if (v == 0) return std::numeric_limits<double>::quiet_NaN();
  return (v - kZeroLevel) * kLogOddsScale;
}

}  // namespace rivermap::canopy
