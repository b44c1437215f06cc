// state_estimator: the paper's Section V graph estimator as a module: an
// incremental sliding window (sliding_window.hpp) over the camera frames,
// fusing stereo VO, the gyro (preintegrated), the accelerometer as an
// inclinometer, GPS and the altimeter; the oldest state is marginalized into
// a prior. Between solutions the gyro propagates the newest state at the IMU
// rate for the laser's deskew.
//
// Inputs
//   rt/estimation/visual_odometry  VisualOdometry: one node per message, at timestamp_sample.
//                                  OK: the VO edge from the node at timestamp_sample_prev_ns
//                                  (the previous node; an older node of the window when
//                                  failed frames kept the reference: the edge to the newest
//                                  node is derived through the window's estimate). Not OK,
//                                  or the reference left the window: the edge is the
//                                  constant-velocity prediction (its covariance grows).
//                                  The covariance (left perturbation in body_prev) is
//                                  rotated into the residual's frame: C_r = diag(R^T, R^T) C
//                                  diag(R, R).
//   rt/sensors/imu                 Imu (FRAME_IMU = FRAME_BODY_FRD): kept in a ring of
//                                  imu_ring samples; the gyro between two nodes is
//                                  preintegrated (samples split at the node times), the
//                                  mean specific force of the interval is the inclinometer
//                                  when its norm is within accel_tolerance_m_s2 of g.
//   rt/sensors/gps                 GpsFix (fix_type >= 2D, finite): converted to the world
//                                  ENU about origin_{latitude,longitude,altitude} (local
//                                  equirectangular: < 1 mm error within 3 km), attached to
//                                  the first node at or after it (at most gps_max_age_s
//                                  later), moved to the node's time along the fix's velocity
//                                  (its covariance grown by (gps_velocity_sigma_m_s * age)^2);
//                                  a fix without a velocity is used unmoved, and only up to
//                                  gps_max_age_unmoved_s. Nodes come at the VO rate, so at
//                                  2 Hz a fix waits up to 0.5 s plus its latency for one.
//                                  At most one fix per gps_period_s is used (0: all;
//                                  5: the paper's 0.2 Hz variant).
//   rt/sensors/altimeter           Altimeter: the newest echo within altimeter_max_age_s of
//                                  the node, over the water surface at water_level_z_m.
// Outputs
//   rt/estimation/pose             PoseEstimate (POSE_SOURCE_ESTIMATOR) per node: the newest
//                                  state, its velocity (last edge), the gyro rate less the
//                                  bias, and the 6x6 covariance over (position [m] world,
//                                  rotation tangent [rad] world).
//   rt/estimation/pose_highrate    PoseEstimate (POSE_SOURCE_IMU_PROPAGATED) per IMU sample
//                                  newer than the newest node: the node's attitude rotated
//                                  by the gyro (less the bias) and its position moved at its
//                                  velocity; the covariance is the node's (not grown).
// Rate: a node per VO message (15 Hz); pose_highrate at the IMU rate (100-200 Hz);
// thread kEstimation.
//
// Faults (report_fault; the window carries on, each bad input is dropped):
//   kFaultBadInput     warning  NaN / Inf in an IMU sample, a fix or a VO message; an infinite
//                               or negative echo (NaN is "no echo", not a fault)
//   kFaultTime         warning  a message older than the newest one of its stream (out of
//                               order), or an IMU gap over max_imu_gap_s (no gyro edge)
//   kFaultVoFailed     warning  VO not OK for this node: IMU / GPS carry on (cleared on OK)
//   kFaultGpsRejected  info     a fix failed the innovation gate or was down-weighted
//   kFaultVoRejected   info     the VO edge into the newest node was down-weighted by its loss
//   kFaultGpsRelocked  warning  gps_relock_fixes consecutive gated fixes: the window was
//                               re-anchored on the last (a gate lock-out; sliding_window.hpp)
//   kFaultSolver       error    the window could not be solved: it restarts empty
//   kFaultPublish      error
//
// Memory budget: 8 MiB, counted in configure (the window's 20 prepared levels, the rings).
// After configure nothing allocates (test).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <vector>

#include "modules/state_estimator/gyro_preintegration.hpp"
#include "modules/state_estimator/sliding_window.hpp"
#include "platform/runtime/module.hpp"

namespace rivermap::modules {

class StateEstimator final : public runtime::Module {
 public:
  static constexpr std::uint16_t kFaultBadInput = 700;
  static constexpr std::uint16_t kFaultTime = 701;
  static constexpr std::uint16_t kFaultVoFailed = 702;
  static constexpr std::uint16_t kFaultGpsRejected = 703;
  static constexpr std::uint16_t kFaultSolver = 704;
  static constexpr std::uint16_t kFaultPublish = 705;
  static constexpr std::uint16_t kFaultVoRejected = 706;
  static constexpr std::uint16_t kFaultGpsRelocked = 707;

  static constexpr std::array<config::ParamSpec, 31> kParams{{
      {.key = "vo_loss", .type = config::ParamType::kEnum, .unit = "", .default_value = "cauchy",
       .choices = "none|huber|cauchy", .description = "robust loss of the VO edges"},
      {.key = "vo_loss_scale", .type = config::ParamType::kDouble, .unit = "sigma", .default_value = "3", .min = 0.1,
       .max = 1000, .description = "where the VO loss leaves the quadratic (whitened units)"},
      {.key = "gps_loss_scale", .type = config::ParamType::kDouble, .unit = "sigma", .default_value = "3", .min = 0.1,
       .max = 1000, .description = "Cauchy scale of the GPS edges (whitened units)"},
      {.key = "window_nodes", .type = config::ParamType::kInt, .unit = "1", .default_value = "20", .min = 2,
       .max = 200, .description = "states in the sliding window"},
      {.key = "max_iterations", .type = config::ParamType::kInt, .unit = "1", .default_value = "10", .min = 1,
       .max = 100, .description = "LM iterations per node"},
      {.key = "use_imu", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "gyro edges and the inclinometer (false: Fig. 9 variant a)"},
      {.key = "use_gps", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "GPS fixes"},
      {.key = "use_altimeter", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "altimeter echoes"},
      {.key = "gps_period_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0", .min = 0,
       .max = 3600, .description = "use at most one fix per period (0: every fix)"},
      {.key = "gps_max_age_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "1", .min = 0,
       .max = 10, .description = "a fix older than this at the next node is not used"},
      {.key = "gps_max_age_unmoved_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0.2",
       .min = 0, .max = 10, .description = "the same for a fix without a velocity (it cannot be moved to the node)"},
      {.key = "gps_velocity_sigma_m_s", .type = config::ParamType::kDouble, .unit = "m/s", .default_value = "0.2",
       .min = 0, .max = 100, .description = "error of the fix's velocity per axis, 1 sigma (moving it to the node)"},
      {.key = "origin_latitude_deg", .type = config::ParamType::kDouble, .unit = "deg", .default_value = "40.4433",
       .min = -89, .max = 89, .description = "world ENU origin (the map's; the simulator's anchor)"},
      {.key = "origin_longitude_deg", .type = config::ParamType::kDouble, .unit = "deg", .default_value = "-79.9436",
       .min = -180, .max = 180, .description = "world ENU origin"},
      {.key = "origin_altitude_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "220", .min = -1000,
       .max = 10000, .description = "world ENU origin, above the WGS84 ellipsoid"},
      {.key = "gps_lever_arm_m", .type = config::ParamType::kDoubleList, .unit = "m", .default_value = "[0, 0, 0]",
       .min = -5, .max = 5, .min_len = 3, .max_len = 3, .description = "antenna in the body (FRD)"},
      {.key = "gps_relock_fixes", .type = config::ParamType::kInt, .unit = "1", .default_value = "5", .min = 0,
       .max = 1000, .description = "consecutive gated fixes that re-anchor the window on the last (0: never)"},
      {.key = "gps_relock_span_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "1.5", .min = 0,
       .max = 3600, .description = "the re-anchoring fixes span at least this"},
      {.key = "gps_sigma_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "2.5", .min = 0.01,
       .max = 1000, .description = "when the fix has no covariance"},
      {.key = "water_level_z_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0", .min = -1000,
       .max = 10000, .description = "world z of the water surface (altimeter)"},
      {.key = "altimeter_sigma_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0.1", .min = 1e-3,
       .max = 100, .description = "when the echo has no variance"},
      {.key = "altimeter_max_age_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0.1",
       .min = 0, .max = 10, .description = "newest echo this close to the node"},
      {.key = "gyro_noise_density_rad_s_sqrt_hz", .type = config::ParamType::kDouble, .unit = "rad/s/sqrt(Hz)",
       .default_value = "5.2e-4", .min = 1e-7, .max = 1, .description = "white rate noise (3DM-GX3-35: 0.03 deg/s/sqrt(Hz))"},
      {.key = "gyro_bias_walk_rad_s2_sqrt_hz", .type = config::ParamType::kDouble, .unit = "rad/s^2/sqrt(Hz)",
       .default_value = "3.5e-5", .min = 1e-9, .max = 1, .description = "bias random walk"},
      {.key = "gyro_bias_sigma_rad_s", .type = config::ParamType::kDouble, .unit = "rad/s", .default_value = "0.005",
       .min = 1e-6, .max = 1, .description = "start prior on the bias"},
      {.key = "inclinometer_sigma_rad", .type = config::ParamType::kDouble, .unit = "rad", .default_value = "0.03",
       .min = 1e-4, .max = 1, .description = "roll / pitch from the mean specific force"},
      {.key = "accel_tolerance_m_s2", .type = config::ParamType::kDouble, .unit = "m/s^2", .default_value = "0.5",
       .min = 0, .max = 10, .description = "| |f| - g | above: accelerated, no inclinometer"},
      {.key = "max_imu_gap_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0.05", .min = 1e-3,
       .max = 1, .description = "a longer gap between IMU samples breaks the gyro edge"},
      {.key = "imu_ring", .type = config::ParamType::kInt, .unit = "1", .default_value = "512", .min = 16,
       .max = 65536, .description = "IMU samples kept (covers the VO latency)"},
      {.key = "start_yaw_sigma_rad", .type = config::ParamType::kDouble, .unit = "rad", .default_value = "3.2",
       .min = 1e-4, .max = 10, .description = "start prior on yaw (about the first VO frame's; GPS aligns it)"},
      {.key = "start_position_sigma_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "100",
       .min = 1e-3, .max = 1e6, .description = "start prior about the origin (the first fix re-anchors)"},
  }};

  struct Counters {
    std::uint64_t nodes = 0, vo_ok = 0, vo_failed = 0, vo_bridged = 0, vo_dropped = 0, vo_downweighted = 0;
    std::uint64_t imu = 0, imu_bad = 0, imu_out_of_order = 0, imu_gaps = 0, gyro_edges = 0, inclinometer = 0;
    std::uint64_t gps = 0, gps_bad = 0, gps_used = 0, gps_gated = 0, gps_downweighted = 0, gps_relocked = 0;
    std::uint64_t gps_moved = 0;     // fixes moved to their node's time along their velocity
    std::uint64_t gps_too_old = 0;   // fixes never attached: no node came within the max age
    std::uint64_t altimeter = 0, altimeter_bad = 0, altimeter_used = 0;
    std::uint64_t solver_failures = 0, poses = 0, highrate = 0;
  };

  runtime::ModuleSpec spec() const override {
    return {.name = "state_estimator", .thread = runtime::ThreadClass::kEstimation,
            .memory_budget_bytes = 8u * 1024u * 1024u};
  }
  Status configure(runtime::ModuleContext& ctx) override;

  const Counters& counters() const { return counters_; }
  const state_estimator::SlidingWindow& window() const { return window_; }
  const msg::PoseEstimate& last_pose() const { return pose_; }

 private:
  struct ImuSample {
    std::int64_t t_ns = 0;
    Eigen::Vector3d gyro = Eigen::Vector3d::Zero();
    Eigen::Vector3d accel = Eigen::Vector3d::Zero();
  };
  struct Fix {
    std::int64_t t_ns = 0;
    Eigen::Vector3d p_world = Eigen::Vector3d::Zero();
    Eigen::Matrix3d cov = Eigen::Matrix3d::Identity();
    Eigen::Vector3d v_world = Eigen::Vector3d::Zero();  // [m/s] ENU
    bool has_velocity = false;
    bool consumed = false;  // used, or counted as too old
  };
  static constexpr std::size_t kFixRing = 16;

  void on_vo(const msg::VisualOdometry& m);
  void on_imu(const msg::Imu& m);
  void on_gps(const msg::GpsFix& m);
  void on_altimeter(const msg::Altimeter& m);
  const ImuSample& imu_at(std::size_t i) const;  // 0 = oldest
  // Preintegrates the gyro over (t0, t1]; false when the ring does not
  // cover it or it has a gap. Also the mean specific force.
  bool integrate_imu(std::int64_t t0_ns, std::int64_t t1_ns, Eigen::Vector3d& mean_accel);
  void fill_vo(const msg::VisualOdometry& m, state_estimator::NodeInput& in);
  void attach_gps(std::int64_t t_ns, state_estimator::NodeInput& in);
  void attach_altimeter(std::int64_t t_ns, state_estimator::NodeInput& in);
  void publish_pose(std::int64_t t_ns);
  void restart_highrate();
  void publish_highrate(const ImuSample& s);
  void fault(runtime::Severity s, std::uint16_t code, const char* text);

  runtime::ModuleContext* ctx_ = nullptr;
  runtime::Publisher<msg::PoseEstimate> pose_pub_;
  runtime::Publisher<msg::PoseEstimate> highrate_pub_;
  state_estimator::SlidingWindow window_;
  state_estimator::GyroPreintegrator preint_;
  Counters counters_;

  bool use_imu_ = true, use_gps_ = true, use_altimeter_ = true;
  double gps_period_s_ = 0, gps_max_age_s_ = 0, gps_sigma_m_ = 0, water_level_z_m_ = 0, altimeter_sigma_m_ = 0;
  double gps_max_age_unmoved_s_ = 0, gps_velocity_sigma_m_s_ = 0;
  double altimeter_max_age_s_ = 0, inclinometer_sigma_rad_ = 0, accel_tolerance_m_s2_ = 0, max_imu_gap_s_ = 0;
  double origin_lat_rad_ = 0, origin_lon_rad_ = 0, origin_alt_m_ = 0;
  Eigen::Vector3d gps_lever_m_ = Eigen::Vector3d::Zero();

  std::vector<ImuSample> imu_ring_;
  std::size_t imu_head_ = 0, imu_count_ = 0;
  std::array<Fix, kFixRing> fixes_{};
  std::size_t fix_head_ = 0, fix_count_ = 0;
  std::int64_t last_fix_used_ns_ = -1, last_fix_ns_ = -1;
  std::int64_t alt_t_ns_ = -1;
  double alt_height_m_ = 0, alt_var_m2_ = 0;

  // High-rate propagation from the newest node.
  bool have_state_ = false;
  std::int64_t hr_t_ns_ = 0;
  Eigen::Quaterniond hr_q_ = Eigen::Quaterniond::Identity();
  Eigen::Vector3d hr_p_m_ = Eigen::Vector3d::Zero();
  Eigen::Vector3d velocity_m_s_ = Eigen::Vector3d::Zero();
  Eigen::Vector3d last_rate_rad_s_ = Eigen::Vector3d::Zero();
  bool vo_fault_active_ = false;
  double wc_rejected_weight_ = 0.0;  // the window's rejected_weight
  msg::PoseEstimate pose_;
  msg::PoseEstimate highrate_;
};

}  // namespace rivermap::modules
