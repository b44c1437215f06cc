// river_map: the global 2D river evidence grid (Chambers et al., "Perception
// for a River Mapping Robot", Section VI, Figs. 5b and 11a).
//
// Inputs
//   rt/perception/river_probability  RiverProbabilityImage at the camera's full resolution,
//                                    byte = 254 * P(river), 255 = not evaluated (no evidence)
//   rt/sensors/stereo/left/camera_info  CameraInfo: K of the raw image, distortion (radtan or
//                                    equidistant, applied when projecting), mounting
//                                    t_body_camera_m / q_body_camera (body FRD <- optical)
//   rt/gt/pose | rt/estimation/pose  PoseEstimate (world ENU <- body FRD), per `pose_source`;
//                                    a ring of kPoseRing poses, slerp at the image's timestamp_sample;
//                                    an image newer than the newest pose (by at most pose_max_gap_s)
//                                    waits in one reserved slot for the next pose (the estimator
//                                    publishes a node after the segmentation published its image)
//   rt/sensors/altimeter (optional)  Altimeter: water plane z = body z - height_above_water_m
//                                    when `use_altimeter`, the sample is at most altimeter_max_age_s
//                                    old and within altimeter_gate_m of `water_level_m`
//                                    (an echo off a bank or a branch is rejected); else water_level_m.
//                                    The sensor is taken at the body origin.
// Output
//   rt/maps/river_tile               RiverMapTile, FRAME_WORLD_ENU: tile_cells^2 cells of
//                                    resolution_m, quantized log-odds of "river" (value 1..255 =
//                                    128 + round(l / log_odds_scale), log_odds_scale =
//                                    log_odds_max / 127; 0 = never observed); timestamp_sample =
//                                    the latest evidence in the tile. Published when the tile leaves
//                                    the working area and every publish_period_s while dirty, so the
//                                    log (outputs.mcap) holds the latest version of every tile.
// Rate: `rate_hz` (default 2 Hz) of the incoming probability images, the rest skipped.
//
// Per processed image (fixed cost, no allocation):
//   The cells whose centres lie within max_range_m (horizontal) of the camera
//   are back-projected onto the water plane and into the raw image (K with the
//   distortion). A cell whose centre projects inside the image onto a pixel
//   p != 255 gets l += clamp(logit(p), +-log_odds_update_max) (p first clamped
//   to [prob_floor, 1 - prob_floor]); a cell outside the frustum, behind the
//   camera or on a 255 pixel gets nothing (stays unobserved). Back-projection
//   gives every cell at most one vote per image at a cost bounded by
//   (2 max_range_m / resolution_m)^2, where ray-casting pixels would leave far
//   cells unsampled and vote near cells many times. The cell value is clamped
//   to +-log_odds_max so that the map can change its mind.
//
// Tiles: a fixed pool of `tile_pool` slots allocated in configure. The
// working area is the set of tiles intersecting the square of half-side
// max_range_m + working_margin_m about the camera; a tile that leaves it is
// published once (if dirty) and its slot becomes reusable (least recently
// used first). A tile that comes back before its slot was reused continues
// with its evidence; one whose slot was reused starts again from unobserved
// (counted in tiles_restarted: the products read the latest version, so size
// the pool for the mission: 32 slots of 128 m hold 0.5 km^2). configure
// refuses a pool smaller than the tiles one image can touch
// ((ceil(2 max_range_m / tile edge) + 1)^2); a pool smaller than the working
// area may run out of slots (kFaultPoolExhausted).
//
// Pose jumps (an estimator reset or a GPS re-anchoring): consecutive poses
// that move faster than max_speed_m_s (or turn faster than max_turn_rate_rad_s)
// clear the pose ring, report kFaultPoseJump, and no image is integrated for
// jump_holdoff_s. Evidence already in the map is kept as it was registered:
// images whose pose would be interpolated across the jump, or taken while the
// estimator settles, are dropped rather than smeared into the map.
//
// Faults (report_fault; cleared by the next integrated image):
//   kFaultNoCalibration  error    no valid camera info
//   kFaultNoPose         warning  no pose at the image time (or inside the jump hold-off)
//   kFaultBadImage       error    probability size != width * height, or width/height differ from
//                                 the camera info
//   kFaultPoolExhausted  error    a tile needed and every slot is in the working area: its cells
//                                 get no evidence from this image
//   kFaultNanInput       warning  non-finite pose, camera info or altimeter sample (ignored)
//   kFaultPoseJump       warning  see above
//   kFaultPublish        error    a tile publish failed (the tile stays dirty)
//
// Memory budget: 16 MiB, counted in configure: tile_pool * tile_cells^2 int16 cells
// (32 * 128 KiB = 4 MiB by default, 64 slots at most), the probability subscription
// ring (kImageDepth messages of 768 KiB reserved) and the waiting image (768 KiB), the
// pose ring and the output tile message (64 KiB). configure also checks its own figure against the budget.
#pragma once

#include <array>
#include <cstdint>
#include <limits>
#include <optional>
#include <utility>
#include <vector>

#include "modules/river_map/water_projection.hpp"
#include "platform/geometry/pose_history.hpp"
#include "platform/runtime/module.hpp"
#include "platform/runtime/rate_gate.hpp"

namespace rivermap::modules {

class RiverMap final : public runtime::Module {
 public:
  static constexpr std::uint16_t kFaultNoCalibration = 800;
  static constexpr std::uint16_t kFaultNoPose = 801;
  static constexpr std::uint16_t kFaultBadImage = 802;
  static constexpr std::uint16_t kFaultPoolExhausted = 803;
  static constexpr std::uint16_t kFaultNanInput = 804;
  static constexpr std::uint16_t kFaultPoseJump = 805;
  static constexpr std::uint16_t kFaultPublish = 806;
  static constexpr std::size_t kPoseRing = 256;         // 1.28 s of 200 Hz poses
  static constexpr std::size_t kImageDepth = 2;         // probability images waiting (768 KiB each)
  static constexpr std::size_t kMemoryBudgetBytes = 16u * 1024u * 1024u;
  static constexpr std::uint8_t kNotEvaluated = 255;
  static constexpr std::uint8_t kCellUnobserved = 0;
  static constexpr int kCellOffset = 128;               // quantized value of log-odds 0
  static constexpr int kCellSteps = 127;                // quantization steps either side of 0
  static constexpr double kFixedScale = 1024.0;         // int16 cell units per log-odds unit
  static constexpr std::int16_t kCellEmpty = std::numeric_limits<std::int16_t>::min();  // never observed
  static constexpr std::size_t kSeenCapacity = 4096;    // tile indices remembered (restart count)

  static constexpr std::array<config::ParamSpec, 20> kParams{{
      {.key = "pose_source", .type = config::ParamType::kEnum, .unit = "", .default_value = "ground_truth",
       .choices = "ground_truth|estimate", .description = "ground_truth = rt/gt/pose, estimate = rt/estimation/pose"},
      {.key = "pose_max_gap_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0.25",
       .min = 0.001, .max = 2, .description = "image time may lie this far outside the ring; poses bracketing it at most twice this apart"},
      {.key = "rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "2", .min = 0.1,
       .max = 15, .description = "probability images integrated per second; the others are skipped"},
      {.key = "resolution_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.5", .min = 0.05,
       .max = 10, .description = "cell edge"},
      {.key = "tile_cells", .type = config::ParamType::kInt, .unit = "1", .default_value = "256", .min = 8,
       .max = 256, .description = "cells per tile edge (256^2 = RIVER_TILE_MAX_CELLS)"},
      {.key = "tile_pool", .type = config::ParamType::kInt, .unit = "1", .default_value = "32", .min = 1, .max = 64,
       .description = "tile slots allocated in configure"},
      {.key = "max_range_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "30", .min = 1,
       .max = 200, .description = "cells farther from the camera (horizontally) get no evidence (paper: reliable range)"},
      {.key = "working_margin_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "20", .min = 0,
       .max = 1000, .description = "tiles within max_range_m + this of the camera stay in the working area"},
      {.key = "log_odds_max", .type = config::ParamType::kDouble, .unit = "1", .default_value = "4", .min = 0.1,
       .max = 20, .description = "cell log-odds clamp (either sign)"},
      {.key = "log_odds_update_max", .type = config::ParamType::kDouble, .unit = "1", .default_value = "1",
       .min = 0.01, .max = 20, .description = "largest change of a cell by one image"},
      {.key = "prob_floor", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.02", .min = 1e-4,
       .max = 0.49, .description = "P(river) is clamped to [floor, 1 - floor] before the logit"},
      {.key = "publish_period_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "5", .min = 0.1,
       .max = 3600, .description = "dirty tiles are republished this often"},
      {.key = "water_level_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0",
       .min = -10000, .max = 10000, .description = "water surface z in FRAME_WORLD_ENU when the altimeter is not used"},
      {.key = "use_altimeter", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "water z = body z - altimeter height when fresh and within the gate"},
      {.key = "altimeter_max_age_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0.5",
       .min = 0.01, .max = 10, .description = "an older altimeter sample is not used"},
      {.key = "altimeter_gate_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "2", .min = 0,
       .max = 1000, .description = "altimeter water z further than this from water_level_m is rejected"},
      {.key = "min_height_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.3", .min = 0.01,
       .max = 100, .description = "camera lower than this above the water: image not integrated"},
      {.key = "max_speed_m_s", .type = config::ParamType::kDouble, .unit = "m/s", .default_value = "20", .min = 0.1,
       .max = 1000, .description = "faster pose-to-pose motion is a pose jump"},
      {.key = "max_turn_rate_rad_s", .type = config::ParamType::kDouble, .unit = "rad/s", .default_value = "6",
       .min = 0.1, .max = 1000, .description = "faster pose-to-pose rotation is a pose jump"},
      {.key = "jump_holdoff_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "2", .min = 0,
       .max = 60, .description = "no image integrated this long after a pose jump"},
  }};

  struct Counters {
    std::uint64_t images = 0, processed = 0, skipped = 0, integrated = 0;
    std::uint64_t no_pose = 0, no_calibration = 0, bad_image = 0, pool_exhausted = 0, nan_inputs = 0;
    std::uint64_t pose_jumps = 0, bad_poses = 0, altimeter_used = 0, altimeter_rejected = 0;
    std::uint64_t cells_updated = 0, tiles_published = 0, tiles_evicted = 0, tiles_restarted = 0, slots_reused = 0;
    std::uint64_t publish_failures = 0, too_low = 0, deferred = 0;
  };

  // One working tile (a slot of the pool).
  struct Tile {
    bool in_use = false, working = false, dirty = false, ever_published = false;
    std::int32_t tile_east = 0, tile_north = 0;
    std::uint64_t last_used = 0;  // image sequence of the last update (LRU)
    TimeNs latest_evidence_ns = 0;
    std::int16_t* cells = nullptr;  // tile_cells^2, row-major from the south row; kCellEmpty = unobserved
  };

  runtime::ModuleSpec spec() const override {
    return {.name = "river_map", .thread = runtime::ThreadClass::kMapping, .memory_budget_bytes = kMemoryBudgetBytes};
  }
  Status configure(runtime::ModuleContext& ctx) override;
  // Publishes the dirty tiles a last time (the log then ends with every tile's latest version).
  void stop() override;

  const Counters& counters() const { return counters_; }
  double resolution_m() const { return resolution_m_; }
  int tile_cells() const { return tile_cells_; }
  double log_odds_scale() const { return log_odds_scale_; }
  // Log-odds of the cell containing (east, north); nullopt when it is not in a
  // slot or never observed (tests, tools).
  std::optional<double> log_odds_at(double east_m, double north_m) const;
  const std::vector<Tile>& tiles() const { return tiles_; }
  // Publishes every dirty tile now (the periodic timer does the same).
  void publish_dirty();

 private:
  using Pose = geometry::TimedPose;
  void on_probability(const msg::RiverProbabilityImage& m);
  void integrate(const msg::RiverProbabilityImage& m);
  void on_pose(const msg::PoseEstimate& m);
  void on_info(const msg::CameraInfo& m);
  void on_altimeter(const msg::Altimeter& m);
  bool pose_at(TimeNs t, Pose& out) const { return poses_.at(t, pose_max_gap_ns_, out); }
  double water_z_at(TimeNs t, const Pose& body);
  void update_working_area(const Eigen::Vector3d& cam_m);
  Tile* acquire(std::int32_t te, std::int32_t tn);
  Tile* find(std::int32_t te, std::int32_t tn);
  const Tile* find(std::int32_t te, std::int32_t tn) const;
  bool publish_tile(Tile& t);
  void fault(runtime::Severity s, std::uint16_t code, const char* text);

  runtime::ModuleContext* ctx_ = nullptr;
  runtime::Publisher<msg::RiverMapTile> pub_;
  Counters counters_;
  msg::RiverMapTile out_;
  msg::RiverProbabilityImage pending_;  // an image waiting for the pose of its time
  bool have_pending_ = false;
  // Parameters.
  double resolution_m_ = 0.5, max_range_m_ = 30, working_margin_m_ = 20, log_odds_max_ = 4, update_max_ = 1;
  double prob_floor_ = 0.02, water_level_m_ = 0, altimeter_gate_m_ = 2, min_height_m_ = 0.3;
  double max_speed_m_s_ = 20, max_turn_rate_rad_s_ = 6, log_odds_scale_ = 0;
  bool use_altimeter_ = true;
  int tile_cells_ = 256;
  TimeNs pose_max_gap_ns_ = 0, altimeter_max_age_ns_ = 0, holdoff_ns_ = 0;
  runtime::RateGate rate_;
  // Pose ring and jump hold-off.
  geometry::PoseHistory<kPoseRing> poses_;
  TimeNs holdoff_until_ns_ = 0;
  // Altimeter: latest accepted-finite sample.
  TimeNs alt_t_ns_ = 0;
  double alt_height_m_ = 0;
  bool have_alt_ = false;
  // Calibration.
  bool have_info_ = false;
  river_map::CameraModel cam_;
  Eigen::Vector3d t_body_cam_ = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q_body_cam_ = Eigen::Quaterniond::Identity();
  // Tiles.
  std::vector<std::int16_t> cell_store_;
  std::vector<Tile> tiles_;
  std::uint64_t sequence_ = 0;
  std::vector<std::pair<std::int32_t, std::int32_t>> seen_;  // tiles ever acquired (reserved)
  std::array<std::int16_t, 256> increment_{};  // per probability byte, fixed point
  std::int16_t cell_max_ = 0;                    // log_odds_max in fixed point
  bool fault_active_ = false;
};

}  // namespace rivermap::modules
