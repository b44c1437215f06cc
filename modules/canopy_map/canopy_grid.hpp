// The 2.5D canopy grid behind the canopy_map module (and usable offline):
// a horizontal grid of columns, each with a vertical occupancy profile, kept
// in a fixed pool of square tiles around the vehicle.
//
// Lattice  One global voxel lattice in FRAME_WORLD_ENU: cells of resolution_m
//          along east and north, bins of z_resolution_m along up, voxel
//          (i, j, k) = [i r, (i+1) r) x [j r, (j+1) r) x [k dz, (k+1) dz).
//          A tile holds kTileCells x kTileCells columns; tile (te, tn) starts
//          at cell (te kTileCells, tn kTileCells). Each tile stores bins
//          k0 .. k0 + bins - 1 of its columns, k0 fixed when the tile is
//          taken: floor((water level - below_water_m) / dz), bins =
//          ceil((below_water_m + max_height_m) / dz). Anchoring each tile at the
//          water level of its time follows a river that descends along its
//          course; bins outside a tile's range are ignored.
// Bins     one byte of quantized log-odds of "occupied": 0 = never observed,
//          else L = (v - 128) * kLogOddsScale, clamped to [min_log_odds,
//          max_log_odds]. Occupied: L > 0; free: L < 0 (observed, v != 0).
//          A hit adds hit_log_odds, a miss subtracts miss_log_odds (OctoMap's
//          sensor model): one spurious return (+0.85) is cancelled by three
//          rays through it (3 x -0.4), while a surface hit on every sweep stays.
// Rays     per point, from the cloud's sensor origin: every voxel the segment
//          crosses (3D DDA, Amanatides & Woo) gets a miss, up to min(range,
//          max_ray_m) and, for a solid return, stopping hit_guard_m short of
//          the point (a grazing ray must not erase the surface it ends on,
//          nor the neighbouring columns' hits of that surface); a solid return
//          within max_ray_m gets a hit in its voxel. Water and no-return points
//          only clear. Fixed cost per point: the DDA visits at most
//          2 max_ray_m / resolution_m + max_ray_m / z_resolution_m + 1 voxels
//          (241 with the defaults), whatever the scene, and each visit is O(1)
//          (the last tile is cached; a tile change searches the pool, linear in
//          pool_tiles).
// Window   recentre(e, n) keeps the tiles whose square meets [e +- H] x
//          [n +- H] (H = working_half_extent_m); the others are handed to the
//          eviction callback and their slots reused. max_ray_m <= H keeps every
//          ray inside the window. A voxel whose tile is not in the pool and no
//          slot is free is dropped and counted (pool exhausted).
// Columns  summarize(): with w = the tile's water level, the first bin kf is
//          the lowest whose bottom is at or above w + water_margin_m (the bins
//          at the surface carry waves, spray and water returns: never an
//          obstacle). Over bins kf and up:
//            canopy_top_m  top of the highest occupied bin - w
//            clearance_m   bottom of the lowest occupied bin - w
//            corridor_m    the flyable height: free (observed, L < 0) in every
//                          bin from w + water_margin_m up to corridor_m; it ends
//                          at the first bin that is not known free (occupied ->
//                          = clearance_m; unknown -> the bottom of that bin);
//                          0 when bin kf itself is not known free
//          state: unobserved (every bin kf.. untouched: all NaN), free (no
//          occupied bin: canopy and clearance NaN), occupied.
// Memory   configure() allocates pool_tiles x kTileCells^2 x bins bytes in one
//          block (64 x 1024 x 132 = 8.6 MB with the defaults: bytes_for()).
//          Nothing allocates afterwards.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <span>
#include <vector>

namespace rivermap::canopy {

// Mirrors msg::PointKind (idl/msg/point_cloud.idl).
enum class PointKind : std::uint8_t { kReturn = 0, kWater = 1, kNoReturn = 2 };
// Mirrors msg::CanopyCellState (idl/msg/canopy.idl).
enum class ColumnState : std::uint8_t { kUnobserved = 0, kFree = 1, kOccupied = 2 };

struct GridPoint {
  float x_m = 0;  // FRAME_WORLD_ENU
  float y_m = 0;
  float z_m = 0;
  PointKind kind = PointKind::kReturn;
};

struct GridConfig {
  double resolution_m = 0.5;            // cell edge (east, north)
  double z_resolution_m = 0.25;         // bin height
  double max_height_m = 32.0;           // profile top above the water level
  double below_water_m = 1.0;           // profile bottom below the water level
  double water_margin_m = 0.5;          // bins below water + this are the surface
  double max_ray_m = 30.0;              // rays are cast this far at most (the laser's range)
  double hit_guard_m = 0.5;             // a return's ray stops clearing this short of it
  double hit_log_odds = 0.85;           // [1] added by a hit
  double miss_log_odds = 0.4;           // [1] subtracted by a miss
  double min_log_odds = -2.0;           // [1] clamp
  double max_log_odds = 3.5;            // [1] clamp
  double working_half_extent_m = 40.0;  // tiles meeting this square around the vehicle stay
  std::size_t pool_tiles = 64;
};

struct ColumnSummary {
  ColumnState state = ColumnState::kUnobserved;
  float canopy_top_m = 0;  // NaN = none
  float clearance_m = 0;   // NaN = none
  float corridor_m = 0;    // NaN = unobserved
};

class CanopyGrid {
 public:
  static constexpr int kTileCells = 32;
  static constexpr std::size_t kColumns = static_cast<std::size_t>(kTileCells) * kTileCells;
  static constexpr double kLogOddsScale = 0.05;  // [1] per quantization step
  static constexpr int kZeroLevel = 128;         // byte value of log-odds 0

  struct Tile {
    std::int32_t te = 0, tn = 0;      // tile index
    std::int64_t k0 = 0;              // global bin index of bin 0
    float water_level_m = 0;          // [m] world z of the water for the heights
    bool active = false;
    bool dirty = false;               // changed since last published
    std::uint64_t t_sample_ns = 0;    // latest cloud that touched it
    std::uint8_t* bins = nullptr;     // kColumns x bins, column-major: column c at c * bins
  };

  struct InsertStats {
    std::uint64_t voxels_missed = 0;   // miss updates
    std::uint64_t voxels_hit = 0;      // hit updates
    std::uint64_t dropped_voxels = 0;  // no tile slot (pool exhausted)
  };

  // Bytes configure() allocates for a config (the module's budget check).
  static std::size_t bytes_for(const GridConfig& c);
  static std::size_t bins_for(const GridConfig& c);

  // Allocates the pool. False when the config is unusable (sizes <= 0,
  // max_ray_m > working_half_extent_m, log-odds out of the byte's range).
  bool configure(const GridConfig& c);
  const GridConfig& config() const { return cfg_; }
  std::size_t bins() const { return bins_; }

  // Water level [m, world z] new tiles are anchored at and touched tiles refer to.
  void set_water_level(double z_m) { water_level_m_ = z_m; }
  double water_level() const { return water_level_m_; }

  // Moves the working area; each tile leaving it goes to on_evict (while
  // still intact), then its slot is freed.
  void recentre(double east_m, double north_m, const std::function<void(const Tile&)>& on_evict);

  // Casts every point from origin (see the header). t_sample_ns stamps the
  // touched tiles. Points must be finite (the module filters them).
  InsertStats insert(const std::array<double, 3>& origin_m, std::span<const GridPoint> points,
                     std::uint64_t t_sample_ns);

  std::span<Tile> tiles() { return tiles_; }
  std::span<const Tile> tiles() const { return tiles_; }
  std::size_t active_tiles() const;

  // Column summaries of one tile, kColumns entries row-major from the south row.
  void summarize(const Tile& t, std::span<ColumnSummary> out) const;
  // Log-odds of a voxel at a world point; NaN = unknown or outside the pool.
  double log_odds_at(double x_m, double y_m, double z_m) const;
  double tile_edge_m() const { return cfg_.resolution_m * kTileCells; }

 private:
  Tile* tile_for(std::int64_t ix, std::int64_t iy, bool create);
  const Tile* find_tile(std::int32_t te, std::int32_t tn) const;
  void update(std::int64_t ix, std::int64_t iy, std::int64_t iz, bool hit, std::uint64_t t_ns, InsertStats& s);
  void cast(const std::array<double, 3>& o, const GridPoint& p, std::uint64_t t_ns, InsertStats& s);

  GridConfig cfg_;
  std::size_t bins_ = 0;
  int hit_step_ = 0, miss_step_ = 0, v_min_ = 0, v_max_ = 0;
  double water_level_m_ = 0.0;
  double centre_e_m_ = 0.0, centre_n_m_ = 0.0;
  std::vector<std::uint8_t> slab_;
  std::vector<Tile> tiles_;
  Tile* last_ = nullptr;  // cache for tile_for
};

}  // namespace rivermap::canopy
