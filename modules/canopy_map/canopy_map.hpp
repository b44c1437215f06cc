// canopy_map: canopy height, clearance under it and the free flight corridor
// over the river, from the laser's registered 3D points (Chambers et al.,
// Sec. VI-B "3D Map", Fig. 11b), as a global 2.5D grid published in tiles.
//
// Input    rt/perception/registered_cloud: PointCloud in FRAME_WORLD_ENU (one
//          per laser scan, 40 Hz, <= 1081 points), sensor_origin_m = the laser
//          origin. POINT_RETURN: occupied at the point, free along the ray;
//          POINT_WATER and POINT_NO_RETURN: free along the ray only.
// Output   rt/maps/canopy_tile: CanopyMapTile (idl/msg/canopy.idl), one tile
//          of 32 x 32 cells of resolution_m (16 m at 0.5 m), FRAME_WORLD_ENU,
//          heights above the tile's water_level_m [m], NaN where unknown;
//          timestamp_sample = the latest cloud that touched the tile.
//            - every publish_period_s, each tile changed since it was last
//              published (evicted = 0);
//            - a tile leaving the working area, once, with evicted = 1, then
//              its slot is reused.
//          So the log holds the latest version of every tile; a tile met
//          again on a later pass starts empty, and the products merge the
//          versions cell by cell (tools/products/canopy).
// Grid     canopy_grid.hpp: per column a vertical log-odds profile of
//          z_resolution_m bins from below_water_m under the water up to
//          max_height_m above it; rays carve misses (3D DDA from the sensor
//          origin, at most max_ray_m), returns add hits; fixed cost per point
//          (<= 2 max_ray_m / resolution_m + max_ray_m / z_resolution_m + 1
//          voxels). Per column (definitions in canopy_grid.hpp):
//            canopy_top_m  top of the highest occupied bin above the water margin
//            clearance_m   bottom of the lowest occupied bin above the water margin
//            corridor_m    flyable height: every bin from the water margin up to it
//                          is observed free (so corridor_m <= clearance_m)
// Water    the water surface is tracked as the water_quantile of the world z
//          of the last water_window POINT_WATER points (a running median by
//          default: robust to spray and mixed pixels); until water_min_samples
//          water points have been seen it is water_level_m (config, default 0,
//          the simulator's and laser_registration's water plane).
// Window   tiles meeting the square of +- working_half_extent_m around the
//          latest sensor origin (max_ray_m <= it: rays never leave the window).
// Rate     every cloud is inserted on arrival (mapping thread, 500 ms period).
// Faults   kFaultNanPoints     warning  non-finite points dropped (or a
//                                       non-finite origin: cloud dropped)
//          kFaultWrongFrame    error    cloud not in FRAME_WORLD_ENU: dropped
//          kFaultPoolExhausted warning  no free tile slot: voxel updates dropped
//                                       (pool_tiles < the tiles the window meets)
//          kFaultPublish       error    a tile could not be published
//          A clean cloud clears an active fault.
// Memory   budget 24 MiB, counted in configure: the tile pool (pool_tiles x
//          1024 columns x bins bytes: 8.65 MB with the defaults), the
//          subscription ring (kCloudDepth clouds reserved to 43,240 points,
//          ~1 MB each), the publisher's buffer, one output tile, the point
//          scratch and the water ring. configure refuses a config whose pool
//          does not fit. Measured with the defaults: 14,698,216 bytes. No
//          heap allocation per cloud or per tick
//          (CanopyMapTest.SteadyStateDoesNotAllocateAndStaysInBudget).
// Cost     ~1.1 ms per 1081-point cloud of the test scene (rays to 30 m) on
//          the x86 build machine, i.e. ~4 % of a core at 40 Hz (printed by
//          CanopyMapTest.PublishesTheCanopyAndClearanceOfTheSceneOnThePeriod).
// Log      on the smoke mission (101 s): 1016 tiles of 13.3 kB, ~135 kB/s
//          before compression (the registered clouds: ~1 MB/s).
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "modules/canopy_map/canopy_grid.hpp"
#include "platform/runtime/module.hpp"

namespace rivermap::modules {

// The message of one tile (scratch: CanopyGrid::kColumns summaries); also
// used offline (tools/products/canopy) to read tiles out of a grid.
void fill_canopy_tile(const canopy::CanopyGrid& grid, const canopy::CanopyGrid::Tile& t,
                      std::span<canopy::ColumnSummary> scratch, bool evicted, msg::CanopyMapTile& out);

class CanopyMap final : public runtime::Module {
 public:
  static constexpr std::uint16_t kFaultNanPoints = 900;
  static constexpr std::uint16_t kFaultWrongFrame = 901;
  static constexpr std::uint16_t kFaultPoolExhausted = 902;
  static constexpr std::uint16_t kFaultPublish = 903;
  static constexpr std::size_t kBudgetBytes = 24u * 1024u * 1024u;

  static constexpr std::array<config::ParamSpec, 18> kParams{{
      {.key = "resolution_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.5", .min = 0.05,
       .max = 10, .description = "cell edge of the grid (east, north)"},
      {.key = "z_resolution_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.25",
       .min = 0.02, .max = 5, .description = "vertical bin of the column profiles"},
      {.key = "max_height_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "32", .min = 1,
       .max = 200, .description = "profiles reach this far above the water"},
      {.key = "below_water_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "1", .min = 0,
       .max = 50, .description = "profiles start this far below the water level (a tile's level when it is taken)"},
      {.key = "water_margin_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.5", .min = 0,
       .max = 10, .description = "bins below water + this are the surface: never canopy, clearance or obstacle"},
      {.key = "water_level_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0", .min = -10000,
       .max = 10000, .description = "world z of the water until water_min_samples water returns are seen"},
      {.key = "water_min_samples", .type = config::ParamType::kInt, .unit = "1", .default_value = "200", .min = 1,
       .max = 1000000, .description = "water returns needed before the tracked level replaces water_level_m"},
      {.key = "water_window", .type = config::ParamType::kInt, .unit = "1", .default_value = "1024", .min = 1,
       .max = 65536, .description = "latest water returns the level is taken from"},
      {.key = "water_quantile", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.5", .min = 0,
       .max = 1, .description = "quantile of their z that is the water level (0.5 = running median)"},
      {.key = "max_ray_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "30", .min = 0.5,
       .max = 200, .description = "rays are cast this far at most (the laser's range); <= working_half_extent_m"},
      {.key = "hit_guard_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.5", .min = 0,
       .max = 5, .description = "a return's ray stops clearing this short of the return"},
      {.key = "hit_log_odds", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.85", .min = 0.05,
       .max = 6, .description = "log-odds added by a return"},
      {.key = "miss_log_odds", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.4", .min = 0.05,
       .max = 6, .description = "log-odds removed by a ray crossing a bin"},
      {.key = "min_log_odds", .type = config::ParamType::kDouble, .unit = "1", .default_value = "-2", .min = -6.3,
       .max = -0.05, .description = "clamp (how fast a free bin becomes occupied)"},
      {.key = "max_log_odds", .type = config::ParamType::kDouble, .unit = "1", .default_value = "3.5", .min = 0.05,
       .max = 6.3, .description = "clamp (how fast an occupied bin becomes free)"},
      {.key = "working_half_extent_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "40",
       .min = 1, .max = 1000, .description = "tiles meeting this square around the vehicle stay in the pool"},
      {.key = "pool_tiles", .type = config::ParamType::kInt, .unit = "1", .default_value = "64", .min = 1, .max = 4096,
       .description = "working tiles (7 x 7 = 49 meet the default window)"},
      {.key = "publish_period_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "2", .min = 0.05,
       .max = 3600, .description = "changed tiles are published this often"},
  }};

  struct Counters {
    std::uint64_t clouds = 0, points = 0, nan_points = 0, wrong_frame = 0, bad_origin = 0;
    std::uint64_t water_points = 0, dropped_voxels = 0, tiles_published = 0, tiles_evicted = 0, publish_errors = 0;
  };

  runtime::ModuleSpec spec() const override {
    return {.name = "canopy_map", .thread = runtime::ThreadClass::kMapping, .memory_budget_bytes = kBudgetBytes};
  }
  Status configure(runtime::ModuleContext& ctx) override;
  // Publishes every changed tile, so the log ends with the latest version of each.
  void stop() override { on_tick(); }

  const Counters& counters() const { return counters_; }
  const canopy::CanopyGrid& grid() const { return grid_; }
  double water_level_m() const { return grid_.water_level(); }
  const msg::CanopyMapTile& last_tile() const { return out_; }

 private:
  void on_cloud(const msg::PointCloud& m);
  void on_tick();
  bool publish(const canopy::CanopyGrid::Tile& t, bool evicted);  // false: not published (counted, fault)
  void track_water();

  runtime::ModuleContext* ctx_ = nullptr;
  runtime::Publisher<msg::CanopyMapTile> pub_;
  canopy::CanopyGrid grid_;
  std::function<void(const canopy::CanopyGrid::Tile&)> evict_;
  msg::CanopyMapTile out_;
  std::vector<canopy::ColumnSummary> summary_;
  std::vector<canopy::GridPoint> points_;
  std::vector<float> water_ring_, water_scratch_;
  std::size_t water_head_ = 0, water_count_ = 0;
  std::uint64_t water_seen_ = 0;
  std::uint64_t water_min_samples_ = 0;
  double water_quantile_ = 0.5;
  Counters counters_;
  bool fault_active_ = false;
};

}  // namespace rivermap::modules
