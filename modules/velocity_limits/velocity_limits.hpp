// velocity_limits: the safety module of paper Sec. III. It keeps a rolling
// local OctoMap of the registered laser points and, after every scan, the
// speed the vehicle may fly in each direction so that it can stop before any
// mapped obstacle, before any unseen space, and within the laser's
// detection confidence for the thinnest obstacle assumed (eq. 2-6); it also
// answers collision queries against the same map (unknown = occupied).
//
// Inputs   rt/perception/registered_cloud (FRAME_WORLD_ENU, one per scan,
//          40 Hz; POINT_RETURN occupies its cell, POINT_WATER and
//          POINT_NO_RETURN only clear the ray from sensor_origin_m);
//          the pose from `pose_source`: ground_truth = rt/gt/pose, estimate =
//          rt/estimation/pose_highrate (newest one is used);
//          rt/sensors/laser_scan and rt/sensors/sweep_encoder (freshness and
//          sweep stall only); rt/safety/collision_query.
// Outputs  rt/safety/velocity_limits (FRAME_BODY_FRD): 72 sectors of 5 deg,
//          sector j centred at j * 5 deg clockwise from body +x seen from
//          above (angle_offset_deg 0), plus up (body -z) and down; [m/s].
//          rt/safety/obstacle_distance: the same sectors in PX4's layout [cm]:
//          nearest occupied, UINT16_MAX where the vehicle's own place is
//          unobserved, max_distance_cm + 1 when nothing is within the range.
//          rt/safety/collision_answer: one per query, query_id echoed.
//          timestamp_sample of limits/distances = capture time of the newest
//          laser point in the map.
// Rate     after every cloud, and a timer at publish_rate_hz (>= 10 Hz) that
//          publishes when no cloud did in the last period (stale checks run
//          on that timer and before every publish).
// Limits   per direction, the smallest of (D from the body origin):
//          1. obstacle: largest v with D_occ - L_C >= (t_a + age) v + v^2 / a,
//             age = now - capture time of the newest laser point used;
//          2. unknown: the same with D = the nearest unknown point (unseen
//             space is a possible obstacle at its boundary; FCL's octree
//             would call it free);
//          3. detection: DetectionModel::safe_velocity(D_0) of eq. 2-6 with
//             D_0 = min(laser range, D_occ) for min_obstacle_length_m;
//          capped at max_speed_m_s. Horizontal sectors: LocalMap's world
//          sectors (volume |dz| <= 0.5 m + 8.6 deg) mapped to the body with
//          the yaw only (the limits are horizontal directions); a body sector
//          takes the min of the 1-2 world sectors it overlaps. Up / down: a
//          cone about the vertical reaching down (up) to the sectors' 8.6 deg
//          (kVerticalConeHalfAngleRad), so that every obstacle limits the
//          directions it lies in (velocity_limits.idl); down also stops at
//          the water plane (water_plane_z_m: never an obstacle, never unknown)
//          and is clamped by the height above it: D_down <= z - water_plane.
//          Behind / around an unobserved vehicle position the unknown distance
//          is ~0, so the limit there is 0 until the sweep has seen it.
//          reason: of the forward sector (0): OBSTACLE when term 1 binds,
//          DETECTION when 2 or 3 does, NONE at the cap.
//          detection_confidence = confidence, obstacle_length_m = the length.
// Fail-safe all limits 0, fail_safe = true, reason STALE_INPUT (distances all
//          UINT16_MAX) when the laser, encoder, pose or cloud stream has been
//          silent for stale_s - 1/publish_rate_hz (so that the zeros are out
//          within stale_s of the last message whatever the timer phase), or
//          the sweep is stalled (encoder angle unchanged over
//          sweep_stall_count readings, or that many scans with start == end),
//          or before the first cloud. Health: report_fault(kError, code of
//          the cause); cleared when every cause is gone. Map events: window
//          shrunk / budget full -> warning, pool overflow -> error; the limits
//          stay conservative (skipped updates leave space unknown).
// Collision sphere / capsule in FRAME_WORLD_ENU or FRAME_BODY_FRD (the newest
//          pose), CollisionChecker with unknown = occupied; min_distance_m =
//          distance to occupied-or-unknown space when below
//          collision_max_distance_m, else NaN (none within it); with
//          unknown_is_occupied = false a shape that touches only unknown space
//          is COLLISION_RESULT_UNKNOWN. Boxes, NaN or radius <= 0: INVALID.
//          nearest_point_m and unknown_fraction: NaN (not computed).
// Thread   kSafety.
// Memory   budget 80 MiB. The LocalMap pool dominates: map_budget_mib
//          (default 64 MiB) sliced per local_map.hpp: the coarse free grid
//          (1 bit per 0.4 m cell: ~120 KB) and the near-origin dedup cube
//          (1 bit per voxel of 62^3: 30 KB) first, then 0.95 * rest / 41.6 B per
//          node (16-B node + 0.4 x 64-B children array) = ~1.53 M nodes; 5 %
//          scratch for FCL. Then the subscription rings (2 clouds of 43,240
//          points reserved, ~2.8 MB, plus CDR decode buffers), one MapPoint
//          buffer of 43,240 points (0.7 MB), the detection table (1.5k
//          doubles) and the map's key set. Measured: 75,780,202 bytes in
//          configure (VelocityLimits.SteadyStateDoesNotAllocateAndStaysInBudget).
//          Per scan: zero heap allocations over 400 scans after warm-up (same test).
// Order    on each cloud the limits go out first: distances from the map so
//          far plus the cloud's returns (LocalMap::add_pending_returns: the
//          occupied distances equal those after the insert; the unknown ones
//          get the cloud's free rays one publication later, so they can only
//          be nearer), then the cloud is inserted. Timer publications reuse
//          the last distances.
// Cost     thread CPU per scan, deterministic replay of the bundled smoke
//          mission (4059 scans, idle 2-core machine, 2026-12-24; timers in
//          a scratch build): distances + publish p50 1.872 / p99 2.755 / max
//          3.393 ms (the scan-to-limits path); then recentre p99 1.949 / max
//          2.866 ms (evictions in 8192-node steps; one-shot they reached 47 ms)
//          and insert_scan p50 5.608 / p99 11.158 / max 15.734 ms. The next
//          scan comes 25 ms later: in flight (docs/benchmarks.md "Timing on
//          recorded data") the waits once put on the insert were the replay
//          player's. bench_velocity_limits: to_limits p50 1.55 / p99 2.36 ms,
//          whole step p50 5.634 / p99 10.767 ms. These predate the
//          path-resuming leaf updates (local_map.hpp "Cost": 0.9147 of the
//          CPU of that replay after them). The occupied pass of the sector
//          distances, seeded with the last query's nearest leaves
//          (2026-12-25), took 0.7727 of its unseeded CPU over the same replay
//          (0.5892 against 0.7626 ms per query, both run on every query in a
//          scratch build, results identical).
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <vector>

#include <Eigen/Geometry>

#include "modules/velocity_limits/collision.hpp"
#include "modules/velocity_limits/limits.hpp"
#include "modules/velocity_limits/local_map.hpp"
#include "platform/runtime/module.hpp"

namespace rivermap::modules {

class VelocityLimitsModule final : public runtime::Module {
 public:
  // Fail-safe causes (errors) and map events.
  enum Cause : std::uint8_t { kLaser, kEncoder, kPose, kCloud, kSweepStall, kCauses };
  static constexpr std::uint16_t kFaultStaleBase = 100;  // + Cause: 100 laser .. 103 cloud, 104 sweep stalled
  static constexpr std::uint16_t kFaultMapWindowShrunk = 110;  // warning
  static constexpr std::uint16_t kFaultMapBudgetFull = 111;    // warning
  static constexpr std::uint16_t kFaultMapPoolOverflow = 112;  // error
  static constexpr std::uint16_t kFaultBadCloud = 113;         // warning: wrong frame, cloud ignored
  static constexpr std::uint16_t kFaultPublish = 120;          // error
  static constexpr std::uint16_t fault_code(Cause c) { return static_cast<std::uint16_t>(kFaultStaleBase + c); }

  static constexpr std::array<config::ParamSpec, 19> kParams{{
      {.key = "pose_source", .type = config::ParamType::kEnum, .unit = "", .default_value = "ground_truth",
       .choices = "ground_truth|estimate",
       .description = "ground_truth = rt/gt/pose (simulator), estimate = rt/estimation/pose_highrate"},
      {.key = "cspace_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.5", .min = 0.05,
       .max = 5, .description = "L_C: C-space expansion (vehicle radius + margin)"},
      {.key = "reaction_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0.1", .min = 0,
       .max = 2, .description = "t_a: reaction time"},
      {.key = "accel_m_s2", .type = config::ParamType::kDouble, .unit = "m/s^2", .default_value = "5", .min = 0.1,
       .max = 30, .description = "a: maximum deceleration (eq. 6 braking term v^2 / a as printed)"},
      {.key = "confidence", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.95", .min = 0.5,
       .max = 0.9999, .description = "required detection probability P_k (eq. 4)"},
      {.key = "min_obstacle_length_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.05",
       .min = 0.005, .max = 5, .description = "l of eq. 3: the smallest obstacle assumed in unseen space"},
      {.key = "max_speed_m_s", .type = config::ParamType::kDouble, .unit = "m/s", .default_value = "5", .min = 0.1,
       .max = 30, .description = "cap on every limit"},
      {.key = "laser_max_range_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "30",
       .min = 1, .max = 100, .description = "D_0 of eq. 4-6 in free space; sector search range"},
      {.key = "scan_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "40", .min = 1,
       .max = 200, .description = "lambda_s: laser line scans per second"},
      {.key = "sweep_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "1", .min = 0.05,
       .max = 20, .description = "lambda_w: sweep revolutions per second"},
      {.key = "detection_table_step_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.02",
       .min = 0.005, .max = 1, .description = "grid of the precomputed eq. 2-6 safe velocity over range"},
      {.key = "stale_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0.5", .min = 0.1,
       .max = 10, .description = "limits are zero within this long of laser, encoder, pose or cloud silence"},
      {.key = "sweep_stall_count", .type = config::ParamType::kInt, .unit = "1", .default_value = "5", .min = 2,
       .max = 10000, .description = "encoder readings (or scans) with an unchanged sweep angle = stalled"},
      {.key = "publish_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "20", .min = 10,
       .max = 200, .description = "timer rate: limits go out at least this often, and stale checks run"},
      {.key = "water_plane_z_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0",
       .min = -10000, .max = 10000, .description = "water surface height in FRAME_WORLD_ENU (down limit)"},
      {.key = "map_resolution_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.1",
       .min = 0.02, .max = 1, .description = "LocalMap leaf size"},
      {.key = "map_half_extent_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "30",
       .min = 10, .max = 100, .description = "LocalMap horizontal window half width"},
      {.key = "map_budget_mib", .type = config::ParamType::kDouble, .unit = "MiB", .default_value = "64", .min = 4,
       .max = 64, .description = "LocalMap node pool (must fit the module budget of 80 MiB)"},
      {.key = "collision_max_distance_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "2",
       .min = 0.1, .max = 10, .description = "collision answers report distances up to this"},
  }};

  static constexpr std::size_t kBudgetBytes = std::size_t{80} << 20;

  struct Counters {
    std::uint64_t clouds = 0, published = 0, timer_published = 0, fail_safe_published = 0;
    std::uint64_t queries = 0, bad_clouds = 0, window_shrunk = 0, budget_full = 0, pool_overflows = 0;
  };

  runtime::ModuleSpec spec() const override {
    return {.name = "velocity_limits", .thread = runtime::ThreadClass::kSafety, .memory_budget_bytes = kBudgetBytes};
  }
  Status configure(runtime::ModuleContext& ctx) override;

  const Counters& counters() const { return counters_; }
  const velocity_limits::LocalMap& map() const { return *map_; }
  const msg::VelocityLimits& last_limits() const { return limits_; }
  const msg::ObstacleDistance& last_distances() const { return distances_; }
  bool cause_active(Cause c) const { return active_[c]; }
  // What the last limits were computed from (diagnostics and tests).
  const Eigen::Vector3d& position_m() const { return position_m_; }
  double yaw_rad() const { return yaw_rad_; }
  const Eigen::Quaterniond& orientation() const { return q_world_body_; }
  const velocity_limits::SectorDistances& sector_distances() const { return sectors_; }

 private:
  void on_cloud(const msg::PointCloud& cloud);
  void on_pose(const msg::PoseEstimate& pose);
  void on_scan(const msg::LaserScan& scan);
  void on_encoder(const msg::EncoderAngle& enc);
  void on_query(const msg::CollisionQuery& q);
  void on_timer(TimeNs now_ns);
  // Updates the fail-safe causes at now_ns; reports new ones, clears when none.
  bool update_causes(TimeNs now_ns);
  // From the map at the newest pose, plus the returns of the scan in points_
  // (not yet inserted) taken at scan_origin_m.
  void compute_distances(const Eigen::Vector3d& scan_origin_m);
  void publish(TimeNs now_ns);
  void fail_safe_limits();

  runtime::ModuleContext* ctx_ = nullptr;
  runtime::Publisher<msg::VelocityLimits> limits_pub_;
  runtime::Publisher<msg::ObstacleDistance> distance_pub_;
  runtime::Publisher<msg::CollisionAnswer> answer_pub_;
  std::unique_ptr<velocity_limits::LocalMap> map_;
  std::unique_ptr<velocity_limits::CollisionChecker> checker_;
  std::optional<velocity_limits::DetectionEnvelope> detection_;
  std::vector<velocity_limits::MapPoint> points_;
  velocity_limits::SectorDistances sectors_;   // world sectors, at the pose below
  velocity_limits::VerticalDistances vertical_;
  msg::VelocityLimits limits_;
  msg::ObstacleDistance distances_;
  msg::CollisionAnswer answer_;
  Counters counters_;

  // Config.
  double cspace_m_ = 0, reaction_s_ = 0, accel_ = 0, max_speed_ = 0, range_m_ = 0, water_z_ = 0;
  double obstacle_length_m_ = 0;
  TimeNs stale_after_ns_ = 0, period_ns_ = 0;
  std::int64_t stall_count_ = 0;

  // Newest pose.
  bool have_pose_ = false;
  Eigen::Vector3d position_m_ = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q_world_body_ = Eigen::Quaterniond::Identity();
  double yaw_rad_ = 0;
  // Freshness: mission clock at the newest arrival per stream (0 = never).
  std::array<TimeNs, kCauses> last_arrival_ns_{};
  std::array<bool, kCauses> active_{};
  bool any_active_ = false;
  bool have_distances_ = false;
  TimeNs newest_laser_sample_ns_ = 0;  // capture time of the newest point in the map
  TimeNs last_publish_ns_ = 0;
  float last_encoder_angle_ = 0;
  bool have_encoder_angle_ = false;
  std::int64_t encoder_same_run_ = 0;
  std::int64_t scan_same_run_ = 0;
  TimeNs start_ns_ = 0;  // first event seen: streams never seen count from here
  velocity_limits::InsertStatus last_insert_status_ = velocity_limits::InsertStatus::kOk;
};

}  // namespace rivermap::modules
