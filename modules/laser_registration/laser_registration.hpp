// laser_registration: turns each LaserScan of the spinning Hokuyo into a
// deskewed point cloud in the world (paper Sec. III, eq. 1), for the local
// map's ray casting and the safety distance.
//
// Inputs   rt/sensors/laser_scan (40 Hz, 1081 steps over 18.75 ms);
//          the body pose from `pose_source`: ground_truth = rt/gt/pose (the
//          simulator's truth, 200 Hz), estimate = rt/estimation/pose_highrate
//          (the estimator's >= 100 Hz output, issue 6).
// Outputs  rt/perception/registered_cloud, one PointCloud per scan,
//          FRAME_WORLD_ENU: x/y/z [m] in the world, intensity, dt_ns = step
//          time minus timestamp_sample (= time of the scan's first step),
//          sensor_origin_m = laser origin in the world at timestamp_sample,
//          scan_seq. Ray casting uses sensor_origin_m for every point: the true
//          origin moves with the vehicle and the sweep during the scan
//          (v * 18.75 ms: 2-8 cm at 1-4 m/s, < 10 cm), well inside a map voxel.
// Geometry P_world = p(t) + q(t) (T_bb T_w T_m T_s P_r), registration.hpp: T_s the
//          step's mirror angle, T_w the sweep angle linear in time between
//          the scan's start and end encoder angles (unwrapped across 2 pi),
//          T_m the hand-measured mount from config (mount_*), T_bb the sweep
//          base in the body (base_*); the pose (p, q) interpolated (linear
//          position, slerp attitude) at each step's own time.
// Timing   A scan's last steps are newer than the newest pose when it arrives,
//          so it waits in one of `pending_scans` slots until a pose at or
//          after its last step arrives; after `pose_wait_s` of mission time
//          without one it is dropped (warning, counted). A 50 Hz timer runs
//          that check. Poses are kept in a ring of pose_history_s * pose_rate_hz.
// Filters  dropped and counted per kind: closer than max(min_range_m,
//          range_min_m), farther than min(max_range_m, range_max_m). With
//          drop_water, points with world z below water_plane_z_m +
//          water_band_m are water returns: they must not occupy map cells, so
//          with free_rays they go out as POINT_WATER (free ray only), else
//          they are dropped. Beams without echo (+inf) go out as POINT_NO_RETURN at
//          no_return_free_m along the beam (free ray only) with free_rays,
//          else they are dropped. Obstacle returns are POINT_RETURN. A NaN
//          range (an error code: too close, glare) is no measurement: it is
//          counted and dropped, never used as free space.
// Faults   bad scan fields (increments 0, size mismatch, NaN sweep angle) ->
//          error, scan dropped; sweep angle unchanged over stall_scans scans
//          -> error (clouds still go out: they are registered with the angle
//          read); no pose / pose timeout / slots full -> warning, no cloud.
// Config   mount rotation as a quaternion (w, x, y, z), not Euler angles: it
//          is what rt/gt/laser_mount and the calibration carry, exactly, with
//          no angle-order convention to get wrong. Translations in metres.
//          Defaults = tools/sim/laser_model.hpp nominal_laser_mount().
// Thread   kSafety (25 ms laser period).
// Memory   budget 1.5 MiB, counting everything configure() requests: the
//          publisher's CDR buffer for a full PointCloud (43,240 points,
//          allocated by the runtime, most of it), the subscription rings (2
//          scans, 16 poses), the pose ring (500 poses), 4 pending scans and one
//          cloud of 1081 points. Measured with the defaults: 1,282,942 bytes.
//          Per scan: no heap allocation
//          (RegistrationModuleTest.SteadyStateDoesNotAllocateAndStaysInBudget).
// Cost     26 us CPU per 1081-step scan (bench_laser_registration).
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "modules/laser_registration/registration.hpp"
#include "platform/runtime/module.hpp"

namespace rivermap::modules {

class LaserRegistration final : public runtime::Module {
 public:
  static constexpr std::uint16_t kFaultBadScan = 100;        // error
  static constexpr std::uint16_t kFaultSweepStalled = 101;   // error
  static constexpr std::uint16_t kFaultNoPose = 102;         // warning: no pose at all yet
  static constexpr std::uint16_t kFaultPoseTimeout = 103;    // warning: no pose after the scan's last step in time
  static constexpr std::uint16_t kFaultPoseTooOld = 104;     // warning: scan older than the pose ring
  static constexpr std::uint16_t kFaultSlotsFull = 105;      // warning: pending scan overwritten
  static constexpr std::uint16_t kFaultPublish = 106;        // error

  static constexpr std::array<config::ParamSpec, 17> kParams{{
      {.key = "pose_source", .type = config::ParamType::kEnum, .unit = "", .default_value = "ground_truth",
       .choices = "ground_truth|estimate",
       .description = "ground_truth = rt/gt/pose (simulator), estimate = rt/estimation/pose_highrate"},
      {.key = "pose_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "250",
       .min = 10, .max = 2000, .description = "highest pose rate expected (sizes the pose ring)"},
      {.key = "pose_history_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "2",
       .min = 0.1, .max = 10, .description = "poses kept (sizes the pose ring)"},
      {.key = "pose_wait_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0.2",
       .min = 0.01, .max = 5, .description = "a scan waits this long (mission time) for a pose after its last step"},
      {.key = "pending_scans", .type = config::ParamType::kInt, .unit = "1", .default_value = "4", .min = 1,
       .max = 32, .description = "scans that may wait for their poses"},
      {.key = "min_range_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.1", .min = 0,
       .max = 100, .description = "closer returns are dropped (also below the scan's range_min_m)"},
      {.key = "max_range_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "30", .min = 0.1,
       .max = 1000, .description = "farther returns are dropped (also above the scan's range_max_m)"},
      {.key = "drop_water", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "points below water_plane_z_m + water_band_m are water returns, never obstacles"},
      {.key = "free_rays", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "send water returns and no-return beams as free-space-only points (else drop them)"},
      {.key = "no_return_free_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "10", .min = 0.1,
       .max = 100, .description = "free-space length of a beam without echo (a dark surface may not echo beyond it)"},
      {.key = "water_plane_z_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0",
       .min = -10000, .max = 10000, .description = "water surface height in FRAME_WORLD_ENU"},
      {.key = "water_band_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.15", .min = 0,
       .max = 10, .description = "points up to this far above the water plane count as water"},
      {.key = "mount_translation_m", .type = config::ParamType::kDoubleList, .unit = "m",
       .default_value = "[0.02, 0, 0.04]", .min = -5, .max = 5, .min_len = 3, .max_len = 3,
       .description = "T_m: laser origin in FRAME_SWEEP_BASE at sweep 0 (x, y, z)"},
      {.key = "mount_rotation_q", .type = config::ParamType::kDoubleList, .unit = "1",
       .default_value = "[0.9238795325112867, 0, 0.3826834323650898, 0]", .min = -1, .max = 1, .min_len = 4,
       .max_len = 4, .description = "T_m: rotation base <- laser, unit quaternion (w, x, y, z)"},
      {.key = "base_translation_m", .type = config::ParamType::kDoubleList, .unit = "m",
       .default_value = "[0.15, 0, -0.10]", .min = -5, .max = 5, .min_len = 3, .max_len = 3,
       .description = "sweep base origin in FRAME_BODY_FRD (x, y, z)"},
      {.key = "base_rotation_q", .type = config::ParamType::kDoubleList, .unit = "1", .default_value = "[0.7071067811865476, 0, 0.7071067811865476, 0]",
       .min = -1, .max = 1, .min_len = 4, .max_len = 4,
       .description = "rotation body <- sweep base, unit quaternion (w, x, y, z); base x = sweep axis"},
      {.key = "stall_scans", .type = config::ParamType::kInt, .unit = "1", .default_value = "5", .min = 2,
       .max = 10000, .description = "the sweep is stalled after this many scans with start == end angle"},
  }};

  // Totals since configure.
  struct Counters {
    std::uint64_t scans = 0;            // received
    std::uint64_t clouds = 0;           // published
    std::uint64_t bad_scans = 0;
    std::uint64_t pose_timeouts = 0;    // dropped: no pose after the last step within pose_wait_s
    std::uint64_t no_pose_scans = 0;    // dropped: no pose at all / scan older than the pose ring
    std::uint64_t slots_full = 0;       // dropped: pending slots full
    std::uint64_t bad_poses = 0;        // poses ignored: NaN, wrong frame, not newer
    std::uint64_t stalled_scans = 0;    // scans seen with the sweep stalled
    std::uint64_t points = 0;           // registered
    std::uint64_t no_return = 0, errors = 0, too_near = 0, too_far = 0, water = 0, no_pose_points = 0;
  };

  runtime::ModuleSpec spec() const override {
    return {.name = "laser_registration", .thread = runtime::ThreadClass::kSafety,
            .memory_budget_bytes = 1536 * 1024};
  }
  Status configure(runtime::ModuleContext& ctx) override;

  const Counters& counters() const { return counters_; }
  const LaserGeometry& geometry() const { return geometry_; }
  const msg::PointCloud& last_cloud() const { return cloud_; }
  std::size_t pending() const;

 private:
  struct Slot {
    msg::LaserScan scan;
    TimeNs arrival_ns = 0;
    bool used = false;
  };
  void on_scan(const msg::LaserScan& scan);
  void on_pose(const msg::PoseEstimate& pose);
  void check_pending(TimeNs now_ns);
  // Registers and publishes; the scan's poses are known to cover it.
  void register_and_publish(const msg::LaserScan& scan);
  bool covered(const msg::LaserScan& scan) const;
  void fault(runtime::Severity severity, std::uint16_t code, const char* text);

  runtime::ModuleContext* ctx_ = nullptr;
  runtime::Publisher<msg::PointCloud> pub_;
  LaserGeometry geometry_;
  RegistrationFilter filter_;
  PoseRing poses_;
  std::vector<Slot> slots_;
  msg::PointCloud cloud_;
  Counters counters_;
  TimeNs pose_wait_ns_ = 0;
  std::int64_t stall_scans_ = 0;
  std::int64_t same_angle_run_ = 0;   // consecutive scans with start == end
  bool fault_active_ = false;
};

}  // namespace rivermap::modules
