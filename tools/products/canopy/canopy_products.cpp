#include "tools/products/canopy/canopy_products.hpp"

#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <octomap/OcTree.h>

#include "modules/canopy_map/canopy_map.hpp"
#include "platform/core/atomic_file.hpp"
#include "platform/record/recording.hpp"
#include "platform/runtime/replay_scheduler.hpp"

namespace rivermap::products {

namespace {
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
constexpr int kColorLevels = 256;
constexpr std::uint8_t kFreeGrey = 160;        // observed, nothing there
constexpr std::uint8_t kUnobservedGrey = 0;    // never observed / no tile
constexpr int kKeyBits = 21;                   // per axis in a voxel key: +-2^20 voxels
constexpr std::int64_t kKeyOffset = std::int64_t{1} << (kKeyBits - 1);
constexpr std::uint64_t kKeyMask = (std::uint64_t{1} << kKeyBits) - 1;
constexpr std::size_t kPlyRecordBytes = 3 * sizeof(float) + 3;
// Lazy updates leave the tree unpruned: pruning every few seconds of clouds
// keeps the free space carved by thousands of rays from piling up as leaves.
constexpr std::size_t kPruneEveryClouds = 200;

namespace fs = std::filesystem;

// Viridis, from OpenCV's table, as RGB.
const std::array<std::array<std::uint8_t, 3>, kColorLevels>& viridis() {
  static const std::array<std::array<std::uint8_t, 3>, kColorLevels> lut = [] {
    cv::Mat ramp(1, kColorLevels, CV_8UC1);
    for (int i = 0; i < kColorLevels; ++i) ramp.at<std::uint8_t>(0, i) = static_cast<std::uint8_t>(i);
    cv::Mat bgr;
    cv::applyColorMap(ramp, bgr, cv::COLORMAP_VIRIDIS);
    std::array<std::array<std::uint8_t, 3>, kColorLevels> out{};
    for (int i = 0; i < kColorLevels; ++i) {
      const cv::Vec3b c = bgr.at<cv::Vec3b>(0, i);
      out[static_cast<std::size_t>(i)] = {c[2], c[1], c[0]};
    }
    return out;
  }();
  return lut;
}

std::size_t level_of(double h_m, double max_m) {
  const double f = std::clamp(h_m / max_m, 0.0, 1.0);
  return static_cast<std::size_t>(std::lround(f * (kColorLevels - 1)));
}

std::string number(float v) {
  if (!std::isfinite(v)) return "nan";
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3f", static_cast<double>(v));
  return buf;
}

const std::vector<float>& field_of(const CanopyRaster& r, CanopyField f) {
  switch (f) {
    case CanopyField::kCanopyTop: return r.canopy_top_m;
    case CanopyField::kClearance: return r.clearance_m;
    case CanopyField::kCorridor: return r.corridor_m;
  }
  return r.canopy_top_m;
}
}  // namespace

std::size_t CanopyRaster::cells_observed() const {
  return static_cast<std::size_t>(std::count_if(state.begin(), state.end(), [](std::uint8_t s) {
    return s != msg::CANOPY_CELL_UNOBSERVED && s != kNoTile;
  }));
}

void CanopyMosaic::add(const msg::CanopyMapTile& t) {
  ++versions_;
  if (t.size_cells() != msg::CANOPY_TILE_SIZE_CELLS || !(t.resolution_m() > 0) ||
      (resolution_m_ > 0 && t.resolution_m() != resolution_m_)) {
    ++skipped_;
    return;
  }
  resolution_m_ = t.resolution_m();
  if (std::isfinite(t.water_level_m())) water_levels_.push_back(t.water_level_m());
  auto [it, fresh] = tiles_.try_emplace({static_cast<std::int32_t>(t.tile_east()), static_cast<std::int32_t>(t.tile_north())});
  Cells& c = it->second;
  if (fresh) {
    c.state.fill(msg::CANOPY_CELL_UNOBSERVED);
    c.top.fill(kNaN), c.clearance.fill(kNaN), c.corridor.fill(kNaN);
  }
  for (std::size_t i = 0; i < msg::CANOPY_TILE_CELLS; ++i) {
    if (t.state()[i] == msg::CANOPY_CELL_UNOBSERVED) continue;  // keep what an earlier pass saw
    c.state[i] = t.state()[i];
    c.top[i] = t.canopy_top_m()[i];
    c.clearance[i] = t.clearance_m()[i];
    c.corridor[i] = t.corridor_m()[i];
  }
}

double CanopyMosaic::water_level_m() const {
  if (water_levels_.empty()) return 0.0;
  std::vector<float> v = water_levels_;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

std::uint64_t CanopyMosaic::raster_cells() const {
  if (tiles_.empty()) return 0;
  std::int64_t e0 = std::numeric_limits<std::int64_t>::max(), n0 = e0;
  std::int64_t e1 = std::numeric_limits<std::int64_t>::min(), n1 = e1;
  for (const auto& [key, cells] : tiles_) {
    e0 = std::min<std::int64_t>(e0, key.first), e1 = std::max<std::int64_t>(e1, key.first);
    n0 = std::min<std::int64_t>(n0, key.second), n1 = std::max<std::int64_t>(n1, key.second);
  }
  const auto side = [](std::int64_t lo, std::int64_t hi) {
    return static_cast<std::uint64_t>(hi - lo + 1) * msg::CANOPY_TILE_SIZE_CELLS;
  };
  return side(e0, e1) * side(n0, n1);
}

CanopyRaster CanopyMosaic::raster() const {
  CanopyRaster r;
  if (tiles_.empty() || raster_cells() > kMaxRasterCells) return r;
  std::int32_t e0 = std::numeric_limits<std::int32_t>::max(), n0 = e0;
  std::int32_t e1 = std::numeric_limits<std::int32_t>::min(), n1 = e1;
  for (const auto& [key, cells] : tiles_) {
    e0 = std::min(e0, key.first), e1 = std::max(e1, key.first);
    n0 = std::min(n0, key.second), n1 = std::max(n1, key.second);
  }
  constexpr std::uint32_t kSize = msg::CANOPY_TILE_SIZE_CELLS;
  const double edge = resolution_m_ * kSize;
  r.resolution_m = resolution_m_;
  r.origin_east_m = e0 * edge;
  r.origin_north_m = n0 * edge;
  r.width_cells = static_cast<std::uint32_t>(e1 - e0 + 1) * kSize;
  r.height_cells = static_cast<std::uint32_t>(n1 - n0 + 1) * kSize;
  const std::size_t n = static_cast<std::size_t>(r.width_cells) * r.height_cells;
  r.state.assign(n, CanopyRaster::kNoTile);
  r.canopy_top_m.assign(n, kNaN), r.clearance_m.assign(n, kNaN), r.corridor_m.assign(n, kNaN);
  for (const auto& [key, cells] : tiles_) {
    const std::size_t x0 = static_cast<std::size_t>(key.first - e0) * kSize;
    const std::size_t y0 = static_cast<std::size_t>(key.second - n0) * kSize;
    for (std::size_t j = 0; j < kSize; ++j) {
      for (std::size_t i = 0; i < kSize; ++i) {
        const std::size_t src = j * kSize + i, dst = (y0 + j) * r.width_cells + x0 + i;
        r.state[dst] = cells.state[src];
        r.canopy_top_m[dst] = cells.top[src];
        r.clearance_m[dst] = cells.clearance[src];
        r.corridor_m[dst] = cells.corridor[src];
      }
    }
  }
  return r;
}

Status write_canopy_csv(const CanopyRaster& r, const std::string& path) {
  return write_file_atomic(path, [&](std::ostream& out) {
    out << "east_m,north_m,canopy_top_m,clearance_m,corridor_m\n";
    for (std::uint32_t y = 0; y < r.height_cells; ++y) {
      for (std::uint32_t x = 0; x < r.width_cells; ++x) {
        const std::size_t i = static_cast<std::size_t>(y) * r.width_cells + x;
        if (r.state[i] == CanopyRaster::kNoTile) continue;
        const double e = r.origin_east_m + (x + 0.5) * r.resolution_m;
        const double n = r.origin_north_m + (y + 0.5) * r.resolution_m;
        out << number(static_cast<float>(e)) << ',' << number(static_cast<float>(n)) << ',' << number(r.canopy_top_m[i])
            << ',' << number(r.clearance_m[i]) << ',' << number(r.corridor_m[i]) << '\n';
      }
    }
    return true;
  });
}

Status write_canopy_png(const CanopyRaster& r, CanopyField field, double color_max_height_m, const std::string& path) {
  if (r.width_cells == 0 || r.height_cells == 0) return Status(ErrorCode::kInvalidArgument, path + ": empty canopy map");
  const std::vector<float>& v = field_of(r, field);
  const auto& lut = viridis();
  cv::Mat img(static_cast<int>(r.height_cells), static_cast<int>(r.width_cells), CV_8UC3);
  for (std::uint32_t y = 0; y < r.height_cells; ++y) {
    const int row = static_cast<int>(r.height_cells - 1 - y);  // north up
    for (std::uint32_t x = 0; x < r.width_cells; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * r.width_cells + x;
      cv::Vec3b& px = img.at<cv::Vec3b>(row, static_cast<int>(x));
      const bool observed = r.state[i] != CanopyRaster::kNoTile && r.state[i] != msg::CANOPY_CELL_UNOBSERVED;
      if (std::isfinite(v[i])) {
        const auto& c = lut[level_of(v[i], color_max_height_m)];
        px = cv::Vec3b(c[2], c[1], c[0]);
      } else {
        const std::uint8_t g = observed ? kFreeGrey : kUnobservedGrey;
        px = cv::Vec3b(g, g, g);
      }
    }
  }
  std::vector<std::uint8_t> png;
  if (!cv::imencode(".png", img, png)) return Status(ErrorCode::kInternal, path + ": PNG encoding failed");
  return write_file_atomic(path, [&](std::ostream& out) {
    out.write(reinterpret_cast<const char*>(png.data()), static_cast<std::streamsize>(png.size()));
    return true;
  });
}

bool VoxelFilter::add(float x_m, float y_m, float z_m) {
  const auto key_of = [&](float v) {
    const auto k = static_cast<std::int64_t>(std::floor(static_cast<double>(v) / voxel_m_)) + kKeyOffset;
    return static_cast<std::uint64_t>(std::clamp<std::int64_t>(k, 0, static_cast<std::int64_t>(kKeyMask)));
  };
  const std::uint64_t key = key_of(x_m) | (key_of(y_m) << kKeyBits) | (key_of(z_m) << (2 * kKeyBits));
  if (seen_.contains(key)) return false;
  if (points_.size() >= max_points_) {
    ++capped_;
    return false;
  }
  seen_.insert(key);
  points_.push_back({x_m, y_m, z_m});
  return true;
}

Status write_ply(std::span<const std::array<float, 3>> points, double water_level_m, double color_max_height_m,
                 const std::string& path) {
  static_assert(std::endian::native == std::endian::little, "PLY records are written in the host's byte order");
  const auto& lut = viridis();
  return write_file_atomic(path, [&](std::ostream& out) {
    out << "ply\nformat binary_little_endian 1.0\ncomment rivermap registered laser returns, FRAME_WORLD_ENU [m]\n"
        << "element vertex " << points.size()
        << "\nproperty float x\nproperty float y\nproperty float z\n"
           "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
    std::array<char, kPlyRecordBytes> rec{};
    for (const std::array<float, 3>& p : points) {
      std::memcpy(rec.data(), p.data(), 3 * sizeof(float));
      const auto& c = lut[level_of(p[2] - water_level_m, color_max_height_m)];
      std::memcpy(rec.data() + 3 * sizeof(float), c.data(), 3);
      out.write(rec.data(), static_cast<std::streamsize>(rec.size()));
    }
    return true;
  });
}

struct OctreeBuilder::Impl {
  Impl(double res, double range) : tree(res), max_range_m(range) {}
  octomap::OcTree tree;
  double max_range_m;
  octomap::KeySet free, occupied, free_ends;
  octomap::KeyRay ray;
  std::size_t clouds = 0;
};

OctreeBuilder::OctreeBuilder(double resolution_m, double max_range_m)
    : impl_(std::make_unique<Impl>(resolution_m, max_range_m)) {}
OctreeBuilder::~OctreeBuilder() = default;

bool OctreeBuilder::add(const msg::PointCloud& c) {
  const auto& so = c.sensor_origin_m();
  if (c.frame() != msg::FRAME_WORLD_ENU || !std::isfinite(so[0]) || !std::isfinite(so[1]) || !std::isfinite(so[2])) {
    return false;
  }
  Impl& im = *impl_;
  const octomap::point3d o(static_cast<float>(so[0]), static_cast<float>(so[1]), static_cast<float>(so[2]));
  im.free.clear();
  im.occupied.clear();
  im.free_ends.clear();
  // The end voxel of every ray first: returns make it occupied, rays cut at
  // the range (or without a return) end in free space.
  for (const msg::CloudPoint& p : c.points()) {
    if (!std::isfinite(p.x_m()) || !std::isfinite(p.y_m()) || !std::isfinite(p.z_m())) continue;
    octomap::point3d e(p.x_m(), p.y_m(), p.z_m());
    bool solid = p.kind() == msg::POINT_RETURN;
    const octomap::point3d d = e - o;
    const double len = d.norm();
    if (len > im.max_range_m) {
      e = o + d * static_cast<float>(im.max_range_m / len);
      solid = false;
    }
    octomap::OcTreeKey k;
    if (!im.tree.coordToKeyChecked(e, k)) continue;
    (solid ? im.occupied : im.free_ends).insert(k);
  }
  // Then one ray per distinct end voxel, to its centre (OctoMap's
  // "discretize"): the many beams of a sweep that end in one voxel cross
  // the same voxels, and casting each was most of the time of `products`.
  for (const octomap::KeySet* ends : {&im.occupied, &im.free_ends}) {
    for (const octomap::OcTreeKey& k : *ends) {
      if (im.tree.computeRayKeys(o, im.tree.keyToCoord(k), im.ray)) im.free.insert(im.ray.begin(), im.ray.end());
    }
  }
  im.free.insert(im.free_ends.begin(), im.free_ends.end());
  // A voxel that ends a return in this cloud is occupied, whatever else crossed it.
  for (const octomap::OcTreeKey& k : im.free) {
    if (im.occupied.count(k) == 0) im.tree.updateNode(k, false, true);
  }
  for (const octomap::OcTreeKey& k : im.occupied) im.tree.updateNode(k, true, true);
  if (++im.clouds % kPruneEveryClouds == 0) {
    im.tree.updateInnerOccupancy();
    im.tree.prune();
  }
  return true;
}

Status OctreeBuilder::write(const std::string& path) {
  Impl& im = *impl_;
  im.tree.updateInnerOccupancy();
  im.tree.prune();
  return write_file_atomic(path, [&](std::ostream& out) { return im.tree.writeBinary(out); });
}

std::size_t OctreeBuilder::leaves() const { return impl_->tree.getNumLeafNodes(); }

std::size_t OctreeBuilder::occupied_leaves() const {
  std::size_t n = 0;
  for (auto it = impl_->tree.begin_leafs(), end = impl_->tree.end_leafs(); it != end; ++it) {
    if (impl_->tree.isNodeOccupied(*it)) ++n;
  }
  return n;
}

namespace {
// Collects the tiles an offline canopy_map publishes.
class MosaicSink final : public runtime::OutputSink {
 public:
  explicit MosaicSink(CanopyMosaic& m) : mosaic_(m) {}
  void on_output(const msgs::TopicInfo& topic, const void* m, std::span<const std::byte>) override {
    if (topic.id == msgs::TopicId::canopy_map_tile) mosaic_.add(*static_cast<const msg::CanopyMapTile*>(m));
  }

 private:
  CanopyMosaic& mosaic_;
};

// Runs canopy_map over the recording's registered clouds.
Status recompute_tiles(const std::string& outputs_mcap, const std::string& yaml, CanopyMosaic& mosaic) {
  Result<config::Config> cfg = config::Config::load_string(yaml, "canopy products config");
  if (!cfg) return cfg.status();
  record::McapInput in;
  if (Status st = in.open(outputs_mcap); !st) return Status(st.code(), outputs_mcap + ": " + st.message());
  modules::CanopyMap module;
  MosaicSink sink(mosaic);
  runtime::ReplayScheduler s(*cfg);
  s.add_module(module);
  s.add_sink(sink);
  if (Status st = s.configure(); !st) return st;
  Status st = s.run(in);
  s.stop();
  if (!st) return Status(st.code(), outputs_mcap + ": " + st.message());
  // The module publishes on its timer: what changed after the last tick is
  // still only in its grid, so every active tile is read out once more.
  std::vector<canopy::ColumnSummary> scratch(canopy::CanopyGrid::kColumns);
  msg::CanopyMapTile tile;
  for (const canopy::CanopyGrid::Tile& t : module.grid().tiles()) {
    if (!t.active) continue;
    modules::fill_canopy_tile(module.grid(), t, scratch, false, tile);
    mosaic.add(tile);
  }
  return Status::ok();
}
}  // namespace

Result<CanopyProductReport> write_canopy_products(const std::string& outputs_mcap, const std::string& out_dir,
                                                  const CanopyProductOptions& o) {
  if (!(o.cloud_voxel_m > 0) || !(o.octree_resolution_m > 0) || !(o.octree_max_range_m > 0) ||
      o.octree_cloud_stride == 0 || !(o.color_max_height_m > 0)) {
    return Status(ErrorCode::kInvalidArgument, "canopy products: sizes and ranges must be positive");
  }
  std::error_code ec;
  fs::create_directories(out_dir, ec);
  if (ec || !fs::is_directory(out_dir)) {
    return Status(ErrorCode::kIo, "cannot create the products directory " + out_dir + (ec ? ": " + ec.message() : ""));
  }
  CanopyProductReport rep;
  CanopyMosaic mosaic;
  VoxelFilter voxels(o.cloud_voxel_m, o.max_cloud_points);
  OctreeBuilder octree(o.octree_resolution_m, o.octree_max_range_m);
  {
    record::McapInput in;
    if (Status st = in.open(outputs_mcap); !st) return Status(st.code(), outputs_mcap + ": " + st.message());
    msg::PointCloud cloud;
    cloud.points().reserve(msg::POINT_CLOUD_MAX_POINTS);
    msg::CanopyMapTile tile;
    runtime::InputSource::Item item{};
    while (in.next(item)) {
      const msgs::TopicInfo& info = msgs::topic_info(item.topic);
      void* target = item.topic == msgs::TopicId::registered_cloud  ? static_cast<void*>(&cloud)
                     : item.topic == msgs::TopicId::canopy_map_tile ? static_cast<void*>(&tile)
                                                                     : nullptr;
      if (target == nullptr) continue;
      if (Status st = info.codec->deserialize(item.cdr, target); !st) {
        return Status(st.code(), outputs_mcap + ": " + std::string(info.name) + ": " + st.message());
      }
      if (item.topic == msgs::TopicId::canopy_map_tile) {
        mosaic.add(tile);
        continue;
      }
      if (cloud.frame() != msg::FRAME_WORLD_ENU) continue;
      ++rep.clouds;
      if (o.write_cloud) {
        for (const msg::CloudPoint& p : cloud.points()) {
          if (p.kind() != msg::POINT_RETURN || !std::isfinite(p.x_m()) || !std::isfinite(p.y_m()) ||
              !std::isfinite(p.z_m())) {
            continue;
          }
          ++rep.return_points;
          voxels.add(p.x_m(), p.y_m(), p.z_m());
        }
      }
      if (o.write_octree && (rep.clouds - 1) % o.octree_cloud_stride == 0 && octree.add(cloud)) ++rep.octree_clouds;
    }
    if (Status st = in.status(); !st) return Status(st.code(), outputs_mcap + ": " + st.message());
  }
  rep.tile_messages = mosaic.versions();
  if (mosaic.tiles() == 0 && rep.clouds > 0) {
    if (Status st = recompute_tiles(outputs_mcap, o.canopy_config_yaml, mosaic); !st) return st;
    rep.recomputed = true;
  }
  rep.tiles = mosaic.tiles();
  if (mosaic.raster_cells() > CanopyMosaic::kMaxRasterCells) {
    return Status(ErrorCode::kInvalidArgument, "the canopy map spans " + std::to_string(mosaic.raster_cells()) +
                                                   " cells, more than " + std::to_string(CanopyMosaic::kMaxRasterCells) +
                                                   " (tiles far apart: a diverged pose?)");
  }
  rep.raster = mosaic.raster();
  rep.cells_observed = rep.raster.cells_observed();

  const fs::path dir(out_dir);
  const auto emit = [&](const std::string& name, const Status& st) -> Status {
    if (st) rep.files.push_back((dir / name).string());
    return st;
  };
  if (rep.tiles > 0) {
    if (Status st = emit("canopy_height.csv", write_canopy_csv(rep.raster, (dir / "canopy_height.csv").string())); !st) return st;
    if (Status st = emit("canopy_height.png", write_canopy_png(rep.raster, CanopyField::kCanopyTop, o.color_max_height_m,
                                                                (dir / "canopy_height.png").string()));
        !st) {
      return st;
    }
    if (Status st = emit("clearance.png", write_canopy_png(rep.raster, CanopyField::kClearance, o.color_max_height_m,
                                                            (dir / "clearance.png").string()));
        !st) {
      return st;
    }
  }
  // The PLY colours refer to the water level the tiles used (0 without tiles).
  rep.water_level_m = mosaic.water_level_m();
  // A run without clouds gets no empty cloud.ply / map.bt.
  if (o.write_cloud && rep.clouds > 0) {
    rep.ply_points = voxels.points().size();
    rep.ply_capped = voxels.capped();
    if (Status st = emit("cloud.ply", write_ply(voxels.points(), rep.water_level_m, o.color_max_height_m,
                                                (dir / "cloud.ply").string()));
        !st) {
      return st;
    }
  }
  if (o.write_octree && rep.clouds > 0) {
    if (Status st = emit("map.bt", octree.write((dir / "map.bt").string())); !st) return st;
    rep.octree_leaves = octree.leaves();
    rep.octree_occupied_leaves = octree.occupied_leaves();
  }
  return rep;
}

}  // namespace rivermap::products
