// Canopy products of a run (issue 8; paper Sec. VI-B, Fig. 11b), made
// offline from its outputs.mcap:
//
//   canopy_height.csv  east_m,north_m,canopy_top_m,clearance_m,corridor_m: one
//                      row per cell of every canopy tile of the run, at the
//                      cell centre [m, FRAME_WORLD_ENU]; heights [m] above the
//                      water (canopy_map's definitions, idl/msg/canopy.idl);
//                      "nan" where unknown. South row first, west to east.
//   canopy_height.png  canopy_top_m, one pixel per cell, north up: viridis over
//   clearance.png      [0, color_max_height_m]; grey = observed, nothing there;
//                      black = unobserved (clearance.png: clearance_m likewise).
//   cloud.ply          the POINT_RETURN points of rt/perception/registered_cloud
//                      after a voxel filter (the first point per cloud_voxel_m
//                      cube is kept), binary little-endian PLY: float x y z [m,
//                      FRAME_WORLD_ENU], uchar red green blue = viridis of the
//                      height above the water. Size: 15 B per point; with the
//                      default 0.2 m voxel the smoke mission keeps 5.3 k points
//                      per second of flight (80 kB/s), so a 2 km mission of
//                      ~1000-1500 s is ~100-120 MB; max_cloud_points (default
//                      2e7, 300 MB) caps it (the rest are counted, not written).
//   map.bt             an octomap::OcTree of octree_resolution_m built from the
//                      same clouds, ray cast from each cloud's sensor_origin_m
//                      (returns occupied at the point; water / no-return points
//                      clear their ray only; rays cut at octree_max_range_m),
//                      pruned, written with writeBinary (octovis opens it).
//
// Canopy source: the run's rt/maps/canopy_tile messages, merged cell by cell
// (a later version of a tile wins for every cell it observed: a channel flown
// up and down keeps what either pass saw). A run without canopy tiles (the
// graph did not include canopy_map) gets them recomputed from its registered
// clouds by the canopy_map module itself, replayed offline.
//
// Measured on the smoke mission (101 s, laser_registration + canopy_map on
// the simulator's pose; measured with the former canopy_products tool, now `rivermap products`): 107 tiles,
// 68,426 cells observed; cloud.ply 538,876 points (8.1 MB) from 1.85 M
// returns; map.bt 4.1 M leaves (441 k occupied, 2.0 MB); 60 s and 0.9 GB
// peak, almost all of it the octree (without it: 1.1 s, 0.27 GB). Against
// rt/gt/canopy_grid: clearance MAE 0.64 m over 9,848 water cells; canopy
// height MAE 12.4 m (bias -12.3 m): the crowns' tops are not visible from
// under them. `rivermap eval` grades these products (tools/eval, canopy_error).
//
// Every file is written atomically: to ".<name>.tmp-<pid>" in the output
// directory, then renamed; an error (unwritable directory, full disk) removes
// the temporary and leaves no file of that name.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <ostream>
#include <span>
#include <string>
#include <unordered_set>
#include <utility>
#include <vector>

#include "idl/topics.hpp"
#include "platform/core/status.hpp"

namespace rivermap::products {

// The merged canopy grid, row-major from the south row.
struct CanopyRaster {
  static constexpr std::uint8_t kNoTile = 255;  // state of a cell no tile covers
  double origin_east_m = 0.0;                   // [m] south-west corner of cell (0, 0)
  double origin_north_m = 0.0;
  double resolution_m = 0.0;
  std::uint32_t width_cells = 0, height_cells = 0;
  std::vector<std::uint8_t> state;              // msg::CanopyCellState, or kNoTile
  std::vector<float> canopy_top_m, clearance_m, corridor_m;  // NaN = unknown
  std::size_t cells_observed() const;
};

// Merges tile versions in log order.
class CanopyMosaic {
 public:
  void add(const msg::CanopyMapTile& tile);
  std::size_t tiles() const { return tiles_.size(); }
  std::size_t versions() const { return versions_; }
  // Rasters beyond this are refused: 13 B a cell, so 1 GiB of raster (the
  // 2 km mission needs about 1e7).
  static constexpr std::uint64_t kMaxRasterCells = 80'000'000;
  // Cells of the bounding raster of every tile.
  std::uint64_t raster_cells() const;
  // The bounding raster of every tile (empty when there is none, or beyond
  // kMaxRasterCells). Tiles of another resolution than the first are ignored
  // (counted in skipped()).
  CanopyRaster raster() const;
  std::size_t skipped() const { return skipped_; }
  // Median water level [m, world z] of the versions added; 0 without any.
  double water_level_m() const;

 private:
  struct Cells {
    std::array<std::uint8_t, msg::CANOPY_TILE_CELLS> state{};
    std::array<float, msg::CANOPY_TILE_CELLS> top{}, clearance{}, corridor{};
  };
  std::map<std::pair<std::int32_t, std::int32_t>, Cells> tiles_;
  double resolution_m_ = 0.0;
  std::size_t versions_ = 0, skipped_ = 0;
  std::vector<float> water_levels_;
};

enum class CanopyField : std::uint8_t { kCanopyTop, kClearance, kCorridor };

Status write_canopy_csv(const CanopyRaster& r, const std::string& path);
Status write_canopy_png(const CanopyRaster& r, CanopyField field, double color_max_height_m, const std::string& path);

// Keeps the first point of each voxel_m cube, up to max_points.
class VoxelFilter {
 public:
  VoxelFilter(double voxel_m, std::size_t max_points) : voxel_m_(voxel_m), max_points_(max_points) {}
  // true when the point was kept.
  bool add(float x_m, float y_m, float z_m);
  const std::vector<std::array<float, 3>>& points() const { return points_; }
  std::size_t capped() const { return capped_; }

 private:
  double voxel_m_;
  std::size_t max_points_;
  std::unordered_set<std::uint64_t> seen_;
  std::vector<std::array<float, 3>> points_;
  std::size_t capped_ = 0;
};

// Binary little-endian PLY: x y z float, red green blue uchar (viridis of
// z - water_level_m over [0, color_max_height_m]).
Status write_ply(std::span<const std::array<float, 3>> points, double water_level_m, double color_max_height_m,
                 const std::string& path);

// The OctoMap of a run's clouds (octomap hidden behind the interface).
class OctreeBuilder {
 public:
  OctreeBuilder(double resolution_m, double max_range_m);
  ~OctreeBuilder();
  OctreeBuilder(const OctreeBuilder&) = delete;
  OctreeBuilder& operator=(const OctreeBuilder&) = delete;
  // Clouds outside FRAME_WORLD_ENU or with a non-finite origin are skipped
  // (false); non-finite points are skipped.
  bool add(const msg::PointCloud& cloud);
  // Updates the inner nodes, prunes, writes (atomically). Counts after it.
  Status write(const std::string& path);
  std::size_t occupied_leaves() const;
  std::size_t leaves() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

struct CanopyProductOptions {
  double cloud_voxel_m = 0.2;               // [m] voxel filter of cloud.ply
  std::size_t max_cloud_points = 20000000;  // [1] cloud.ply cap
  double octree_resolution_m = 0.2;         // [m] map.bt leaf size
  double octree_max_range_m = 30.0;         // [m] rays cut here (the laser's range)
  std::size_t octree_cloud_stride = 1;      // [1] every n-th cloud goes into map.bt (1 = all)
  double color_max_height_m = 32.0;         // [m] top of the colour scales
  bool write_cloud = true;
  bool write_octree = true;
  std::string canopy_config_yaml;           // config of the offline canopy_map (recompute only)
};

struct CanopyProductReport {
  std::size_t tile_messages = 0, tiles = 0, cells_observed = 0;
  bool recomputed = false;                  // tiles made offline from the clouds
  std::size_t clouds = 0, return_points = 0, ply_points = 0, ply_capped = 0;
  std::size_t octree_clouds = 0, octree_leaves = 0, octree_occupied_leaves = 0;
  double water_level_m = 0.0;               // [m] median water level of the tiles (PLY colours)
  std::vector<std::string> files;           // written, in order
  CanopyRaster raster;
};

// All products of outputs_mcap into out_dir (created if missing).
Result<CanopyProductReport> write_canopy_products(const std::string& outputs_mcap, const std::string& out_dir,
                                                  const CanopyProductOptions& options = {});

}  // namespace rivermap::products
