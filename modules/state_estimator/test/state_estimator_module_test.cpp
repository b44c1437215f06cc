// The state_estimator module in the replay scheduler, fed a synthetic flight
// (exact IMU from the trajectory, VO at 15 Hz, GPS at 2 Hz, altimeter at
// 20 Hz): it tracks the truth with no start pose, publishes the pose at the
// camera rate and the propagated pose at the IMU rate, and every bad input
// (NaN, out of order, VO failure, a 50 m GPS jump, an IMU gap) becomes a
// health event while the state stays finite and right; a GPS offset that
// lasts re-anchors the window (a gate lock-out) and is reported; fixes that
// wait for a node at 2 Hz are moved to it along their velocity. No allocation
// per message after configure.
#include "modules/state_estimator/state_estimator.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include "modules/state_estimator/se3.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::modules {
namespace {

namespace se = state_estimator;

constexpr TimeNs kT0 = 1'000'000'000;
constexpr TimeNs kImuPeriodNs = 10'000'000;     // 100 Hz
constexpr TimeNs kVoPeriodNs = 66'666'667;      // 15 Hz
constexpr TimeNs kGpsPeriodNs = 500'000'000;    // 2 Hz
constexpr TimeNs kAltPeriodNs = 50'000'000;     // 20 Hz
constexpr TimeNs kLatencyNs = 30'000'000;       // VO published 30 ms after the pair
constexpr double kGravity = 9.80665;
constexpr double kLat0Deg = 40.4433, kLon0Deg = -79.9436, kAlt0M = 220.0;
constexpr double kEarthRadiusM = 6378137.0;
constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;
constexpr double kVoSigmaM = 0.02, kVoSigmaRad = 0.002;

// Truth: 3 m/s along a gentle S, yaw along the course, small roll/pitch.
se::Se3 truth(TimeNs t_ns) {
  const double t = static_cast<double>(t_ns - kT0) * 1e-9;
  const double yaw = 0.8 + 0.15 * std::sin(0.25 * t);
  const double roll = 0.03 * std::sin(0.6 * t);
  const double pitch = 0.02 * std::cos(0.4 * t);
  se::Se3 x;
  // world (ENU) <- body (FRD): heading, pitch, roll of a level FLU frame,
  // then the FLU <- FRD flip (body z down).
  x.q = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) * Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
        Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()) * Eigen::AngleAxisd(kPi, Eigen::Vector3d::UnitX());
  x.t_m = Eigen::Vector3d(50.0 + 2.0 * t, -20.0 + 2.2 * t + 3.0 * std::sin(0.2 * t), 4.0 + 0.3 * std::sin(0.3 * t));
  return x;
}

class StateEstimatorModule : public ::testing::Test {
 protected:
  void SetUp() override { configure(""); }
  void configure(const std::string& yaml) {
    Result<config::Config> c = config::Config::load_string(yaml, "test.yaml");
    ASSERT_TRUE(c.is_ok());
    cfg_ = *c;
    scheduler_ = std::make_unique<runtime::ReplayScheduler>(cfg_);
    module_ = std::make_unique<StateEstimator>();
    scheduler_->add_module(*module_);
    const Status st = scheduler_->configure();
    ASSERT_TRUE(st.is_ok()) << st.to_string();
  }

  void imu(TimeNs t) {
    const double dt = 1e-3;
    const auto dt_ns = static_cast<TimeNs>(dt * 1e9);
    const se::Se3 a = truth(t);
    const se::Se3 b = truth(t + dt_ns);
    const Eigen::Vector3d w = se::so3_log(a.q.conjugate() * b.q) / dt;
    // Specific force f = R^T (a - g), a by central differences (at rest,
    // level: (0, 0, -9.81) in FRD).
    const Eigen::Vector3d acc = (truth(t + dt_ns).t_m - 2.0 * a.t_m + truth(t - dt_ns).t_m) / (dt * dt);
    const Eigen::Vector3d f = a.q.conjugate() * (acc - Eigen::Vector3d(0, 0, -kGravity));
    imu_.timestamp_sample(static_cast<std::uint64_t>(t));
    imu_.angular_velocity_rad_s({w.x(), w.y(), w.z()});
    imu_.linear_acceleration_m_s2({f.x(), f.y(), f.z()});
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::imu, &imu_, t + 1'000'000).is_ok());
  }
  void vo(TimeNs prev, TimeNs t, msg::VoStatus status = msg::VO_STATUS_OK) {
    const se::Se3 rel = truth(prev).inverse() * truth(t);
    vo_.timestamp_sample(static_cast<std::uint64_t>(t));
    vo_.timestamp_sample_prev_ns(static_cast<std::uint64_t>(prev));
    vo_.status(status);
    vo_.translation_m({rel.t_m.x(), rel.t_m.y(), rel.t_m.z()});
    vo_.rotation_q({rel.q.w(), rel.q.x(), rel.q.y(), rel.q.z()});
    vo_.covariance().fill(0.0);
    for (int i = 0; i < 6; ++i) {
      const double s = i < 3 ? kVoSigmaM : kVoSigmaRad;
      vo_.covariance()[static_cast<std::size_t>(i * 7)] = s * s;
    }
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::visual_odometry, &vo_, t + kLatencyNs).is_ok());
  }
  void gps(TimeNs t, const Eigen::Vector3d& offset = Eigen::Vector3d::Zero()) {
    const Eigen::Vector3d e = truth(t).t_m + offset;
    // The receiver's velocity (a forward difference over 1 ms: TimeNs is
    // unsigned, truth() takes no time before kT0), or NaN.
    const TimeNs h_ns = 1'000'000;
    const Eigen::Vector3d v = (truth(t + h_ns).t_m - truth(t).t_m) / (1e-9 * static_cast<double>(h_ns));
    if (gps_velocity_) {
      gps_.velocity_enu_m_s({static_cast<float>(v.x()), static_cast<float>(v.y()), static_cast<float>(v.z())});
    } else {
      gps_.velocity_enu_m_s({NAN, NAN, NAN});
    }
    gps_.timestamp_sample(static_cast<std::uint64_t>(t));
    gps_.fix_type(msg::GPS_FIX_3D);
    gps_.latitude_deg(kLat0Deg + e.y() / kEarthRadiusM / kDeg);
    gps_.longitude_deg(kLon0Deg + e.x() / (kEarthRadiusM * std::cos(kLat0Deg * kDeg)) / kDeg);
    gps_.altitude_m(kAlt0M + e.z());
    const double var = 2.5 * 2.5;
    gps_.position_covariance_m2({var, 0, 0, 0, var, 0, 0, 0, var});
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::gps, &gps_, t + 2'000'000).is_ok());
  }
  void altimeter(TimeNs t) {
    alt_.timestamp_sample(static_cast<std::uint64_t>(t));
    alt_.height_above_water_m(static_cast<float>(truth(t).t_m.z()));
    alt_.variance_m2(0.01f);
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::altimeter, &alt_, t + 1'000'000).is_ok());
  }

  // Runs the flight from `from` to `to` (IMU, VO, GPS, altimeter in time
  // order, VO delivered with its latency). hook(t_vo) may replace a VO.
  template <typename Hook>
  void fly(TimeNs from, TimeNs to, Hook&& hook) {
    TimeNs next_vo = from + vo_period_ns_;
    for (TimeNs t = from; t <= to; t += kImuPeriodNs) {
      if (t >= kT0 + gps_phase_ns_ && (t - kT0 - gps_phase_ns_) % kGpsPeriodNs == 0) {
        gps(t, jumped(t) ? jump_ : Eigen::Vector3d::Zero());
      }
      if ((t - kT0) % kAltPeriodNs == 0) altimeter(t);
      imu(t);
      // The VO of a pair arrives kLatencyNs after it.
      while (next_vo + kLatencyNs <= t) {
        if (!hook(next_vo)) vo(last_vo_, next_vo);
        last_vo_ = next_vo;
        next_vo += vo_period_ns_;
      }
    }
  }
  void fly(TimeNs from, TimeNs to) {
    fly(from, to, [](TimeNs) { return false; });
  }

  double position_error() const {
    const msg::PoseEstimate& p = module_->last_pose();
    const Eigen::Vector3d est(p.position_m()[0], p.position_m()[1], p.position_m()[2]);
    return (est - truth(static_cast<TimeNs>(p.timestamp_sample())).t_m).norm();
  }
  double rotation_error() const {
    const msg::PoseEstimate& p = module_->last_pose();
    const Eigen::Quaterniond q(p.orientation_q()[0], p.orientation_q()[1], p.orientation_q()[2], p.orientation_q()[3]);
    return se::so3_log(truth(static_cast<TimeNs>(p.timestamp_sample())).q.conjugate() * q).norm();
  }
  const runtime::HealthState& health() const { return scheduler_->health(0); }

  config::Config cfg_ = config::Config::empty();
  std::unique_ptr<runtime::ReplayScheduler> scheduler_;
  std::unique_ptr<StateEstimator> module_;
  msg::Imu imu_;
  msg::VisualOdometry vo_;
  msg::GpsFix gps_;
  msg::Altimeter alt_;
  TimeNs last_vo_ = kT0;
  TimeNs vo_period_ns_ = kVoPeriodNs;  // one node per VO message
  TimeNs gps_phase_ns_ = 0;            // fixes at kT0 + this + k * kGpsPeriodNs
  bool gps_velocity_ = true;           // the fixes carry the receiver's velocity
  TimeNs jump_at_ = -1;     // the fix at this time is moved by jump_
  TimeNs jump_until_ = 0;   // and every fix up to this time, when later
  Eigen::Vector3d jump_ = Eigen::Vector3d::Zero();
  bool jumped(TimeNs t) const { return t == jump_at_ || (t >= jump_at_ && t <= jump_until_); }
};

TEST_F(StateEstimatorModule, TracksTheTruthWithoutAStartPoseAtBothRates) {
  // The first node is at the first VO's reference; no start pose is given.
  fly(kT0, kT0 + 20 * kNsPerSecond);
  const auto& c = module_->counters();
  EXPECT_GE(c.nodes, 290u);
  EXPECT_EQ(c.vo_ok, c.nodes);
  EXPECT_GE(c.gyro_edges + 1, c.nodes);
  EXPECT_GE(c.gps_used, 35u);
  EXPECT_EQ(c.gps_gated, 0u);
  EXPECT_GE(c.highrate, 1900u);  // every IMU sample after the first node: 100 Hz
  EXPECT_LT(position_error(), 0.5);
  EXPECT_LT(rotation_error(), 0.02);
  // The covariance is a covariance.
  const msg::PoseEstimate& p = module_->last_pose();
  for (int i = 0; i < 6; ++i) EXPECT_GT(p.pose_covariance()[static_cast<std::size_t>(i * 7)], 0.0);
  EXPECT_EQ(p.source(), msg::POSE_SOURCE_ESTIMATOR);
  std::printf("after 20 s: position error %.3f m, rotation error %.4f rad, %llu nodes, %llu fixes used\n",
              position_error(), rotation_error(), static_cast<unsigned long long>(c.nodes),
              static_cast<unsigned long long>(c.gps_used));
}

TEST_F(StateEstimatorModule, VoFailureIsFlaggedAndTheImuCarriesOn) {
  fly(kT0, kT0 + 10 * kNsPerSecond);
  const double before = position_error();
  const TimeNs fail_from = last_vo_;
  // A second of failed VO (the stereo_vo module keeps its reference).
  fly(kT0 + 10 * kNsPerSecond + kImuPeriodNs, kT0 + 11 * kNsPerSecond, [&](TimeNs t) {
    vo(fail_from, t, msg::VO_STATUS_FAILED_FEW_FEATURES);
    return true;
  });
  EXPECT_EQ(health().fault_code, StateEstimator::kFaultVoFailed);
  EXPECT_GE(module_->counters().vo_failed, 13u);
  EXPECT_LT(rotation_error(), 0.03);
  // VO back, its first message spanning the failed frames from the kept reference.
  bool first = true;
  fly(kT0 + 11 * kNsPerSecond + kImuPeriodNs, kT0 + 15 * kNsPerSecond, [&](TimeNs t) {
    if (!first) return false;
    first = false;
    vo(fail_from, t);
    return true;
  });
  EXPECT_GE(module_->counters().vo_bridged, 1u);
  EXPECT_LT(position_error(), before + 1.0);
}

TEST_F(StateEstimatorModule, AFiftyMetreGpsJumpIsRejectedAndReported) {
  jump_at_ = kT0 + 15 * kNsPerSecond + kGpsPeriodNs;
  jump_ = Eigen::Vector3d(50.0, 0.0, 0.0);
  fly(kT0, kT0 + 15 * kNsPerSecond + kGpsPeriodNs + 100'000'000);
  EXPECT_EQ(module_->counters().gps_gated, 1u);
  EXPECT_EQ(health().fault_code, StateEstimator::kFaultGpsRejected);
  EXPECT_LT(position_error(), 1.0);
  fly(kT0 + 15 * kNsPerSecond + kGpsPeriodNs + 110'000'000, kT0 + 20 * kNsPerSecond);
  EXPECT_EQ(module_->counters().gps_gated, 1u);  // the honest fixes after it are taken
  EXPECT_LT(position_error(), 1.0);
}

// Every fix from 15 s on is 50 m off (to the window, the same as the
// estimate being 50 m off after a long outage). The gate rejects the first
// ones; the fifth, 2 s after the first (gps_relock_fixes 5, span 1.5 s),
// re-anchors the window on the fixes, which is reported, and the estimate
// follows them. With gps_relock_fixes 0 every one of them is rejected.
TEST_F(StateEstimatorModule, ALastingGpsOffsetReAnchorsTheWindowAndIsReported) {
  const TimeNs from = kT0 + 15 * kNsPerSecond;
  const TimeNs to = kT0 + 25 * kNsPerSecond;
  const Eigen::Vector3d offset(50.0, 0.0, 0.0);
  const auto error_from_offset_truth = [&] {
    const msg::PoseEstimate& p = module_->last_pose();
    const Eigen::Vector3d est(p.position_m()[0], p.position_m()[1], p.position_m()[2]);
    return (est - truth(static_cast<TimeNs>(p.timestamp_sample())).t_m - offset).norm();
  };
  jump_at_ = from;
  jump_until_ = to;
  jump_ = offset;
  // Up to the fourth offset fix (16.5 s): gated, not re-anchored.
  fly(kT0, from + 3 * kGpsPeriodNs + 100'000'000);
  EXPECT_EQ(module_->counters().gps_gated, 4u);
  EXPECT_EQ(module_->counters().gps_relocked, 0u);
  EXPECT_EQ(health().fault_code, StateEstimator::kFaultGpsRejected);
  EXPECT_LT(position_error(), 1.0);
  // The fifth (17 s) re-anchors.
  fly(from + 3 * kGpsPeriodNs + 110'000'000, from + 4 * kGpsPeriodNs + 100'000'000);
  EXPECT_EQ(module_->counters().gps_relocked, 1u);
  EXPECT_EQ(module_->counters().gps_gated, 4u);
  EXPECT_EQ(health().fault_code, StateEstimator::kFaultGpsRelocked);
  EXPECT_EQ(health().fault_severity, runtime::Severity::kWarning);
  EXPECT_LT(error_from_offset_truth(), 2.0);
  // Later offset fixes agree with the window: used, no second re-anchoring.
  fly(from + 4 * kGpsPeriodNs + 110'000'000, to);
  EXPECT_EQ(module_->counters().gps_relocked, 1u);
  EXPECT_EQ(module_->counters().gps_gated, 4u);
  EXPECT_LT(error_from_offset_truth(), 1.0);
  std::printf("re-anchored after %llu gated fixes; error from the offset truth at 25 s %.3f m\n",
              static_cast<unsigned long long>(module_->counters().gps_gated), error_from_offset_truth());

  // The same flight with the re-anchoring off: every offset fix is gated
  // (15.0 to 24.5 s: the one at 25 s has no node yet).
  configure("state_estimator:\n  gps_relock_fixes: 0\n");
  last_vo_ = kT0;
  fly(kT0, to);
  EXPECT_EQ(module_->counters().gps_relocked, 0u);
  EXPECT_EQ(module_->counters().gps_gated, 20u);
  EXPECT_LT(position_error(), 1.0);
}

// Nodes at 2 Hz (the VO at the rate the river2km recording used) and the
// fixes 0.2 s after each node: every fix waits 0.3 s for the next node. It is
// moved there along its velocity (0.9 m at 3 m/s). Without a velocity it
// cannot be moved and is too old for the unmoved limit (0.2 s); with that
// limit raised it is used where it was taken, 0.9 m behind. With the old
// limit of 0.2 s for every fix, none was used: on river2km at 2 Hz the window
// ran on the IMU and the altimeter alone (docs/benchmarks.md).
TEST_F(StateEstimatorModule, AFixBetweenSlowNodesIsMovedToTheNodeAlongItsVelocity) {
  const TimeNs to = kT0 + 20 * kNsPerSecond;
  const auto run = [&](const std::string& yaml, bool velocity) {
    configure(yaml);
    last_vo_ = kT0;
    vo_period_ns_ = 500'000'000;
    gps_phase_ns_ = 200'000'000;
    gps_velocity_ = velocity;
    fly(kT0, to);
    return module_->counters();
  };
  const StateEstimator::Counters moved = run("", true);
  const double moved_error_m = position_error();
  EXPECT_GE(moved.nodes, 39u);
  EXPECT_GE(moved.gps_used, 38u);
  EXPECT_EQ(moved.gps_moved, moved.gps_used + moved.gps_gated);
  EXPECT_EQ(moved.gps_too_old, 0u);
  EXPECT_LT(moved_error_m, 0.3);

  const StateEstimator::Counters no_velocity = run("", false);
  EXPECT_EQ(no_velocity.gps_used, 0u);
  EXPECT_EQ(no_velocity.gps_moved, 0u);
  EXPECT_GE(no_velocity.gps_too_old, 38u);

  const StateEstimator::Counters unmoved = run("state_estimator:\n  gps_max_age_unmoved_s: 1\n", false);
  const double unmoved_error_m = position_error();
  EXPECT_GE(unmoved.gps_used, 38u);
  EXPECT_EQ(unmoved.gps_moved, 0u);
  EXPECT_GT(unmoved_error_m, 2.0 * moved_error_m);

  const StateEstimator::Counters old_rule = run("state_estimator:\n  gps_max_age_s: 0.2\n", true);
  EXPECT_EQ(old_rule.gps_used, 0u);
  EXPECT_GE(old_rule.gps_too_old, 38u);
  std::printf("fixes 0.3 s before their node: moved %llu, error %.3f m; unmoved %llu, error %.3f m; "
              "0.2 s age limit: %llu used, %llu too old\n",
              static_cast<unsigned long long>(moved.gps_moved), moved_error_m,
              static_cast<unsigned long long>(unmoved.gps_used), unmoved_error_m,
              static_cast<unsigned long long>(old_rule.gps_used), static_cast<unsigned long long>(old_rule.gps_too_old));
}

TEST_F(StateEstimatorModule, NanAndOutOfOrderInputsAreDroppedWithAHealthEvent) {
  fly(kT0, kT0 + 5 * kNsPerSecond);
  const TimeNs t = kT0 + 5 * kNsPerSecond + 5'000'000;
  imu_.timestamp_sample(static_cast<std::uint64_t>(t));
  imu_.angular_velocity_rad_s({NAN, 0.0, 0.0});
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::imu, &imu_, t).is_ok());
  EXPECT_EQ(module_->counters().imu_bad, 1u);
  EXPECT_EQ(health().fault_code, StateEstimator::kFaultBadInput);
  // An IMU sample from the past.
  imu_.timestamp_sample(static_cast<std::uint64_t>(kT0));
  imu_.angular_velocity_rad_s({0.0, 0.0, 0.0});
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::imu, &imu_, t + 1).is_ok());
  EXPECT_EQ(module_->counters().imu_out_of_order, 1u);
  EXPECT_EQ(health().fault_code, StateEstimator::kFaultTime);
  // A VO message with Inf, and one older than the newest node.
  vo_.translation_m({INFINITY, 0.0, 0.0});
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::visual_odometry, &vo_, t + 2).is_ok());
  vo_.translation_m({0.0, 0.0, 0.0});
  vo_.timestamp_sample(static_cast<std::uint64_t>(kT0 + kVoPeriodNs));
  vo_.timestamp_sample_prev_ns(static_cast<std::uint64_t>(kT0));
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::visual_odometry, &vo_, t + 3).is_ok());
  EXPECT_EQ(module_->counters().vo_dropped, 2u);
  // A NaN fix.
  gps_.latitude_deg(NAN);
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::gps, &gps_, t + 4).is_ok());
  EXPECT_EQ(module_->counters().gps_bad, 1u);
  // An infinite echo is a fault; NaN is "no echo" (altimeter.idl), not one.
  alt_.timestamp_sample(static_cast<std::uint64_t>(t));
  alt_.height_above_water_m(INFINITY);
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::altimeter, &alt_, t + 5).is_ok());
  EXPECT_EQ(module_->counters().altimeter_bad, 1u);
  alt_.timestamp_sample(static_cast<std::uint64_t>(t + 1));
  alt_.height_above_water_m(NAN);
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::altimeter, &alt_, t + 6).is_ok());
  EXPECT_EQ(module_->counters().altimeter_bad, 1u);
  // An IMU gap of 0.3 s: that node has no gyro edge, the rest carry on.
  const std::uint64_t gaps = module_->counters().imu_gaps;
  fly(kT0 + 5 * kNsPerSecond + 300'000'000, kT0 + 8 * kNsPerSecond);
  EXPECT_GE(module_->counters().imu_gaps, gaps + 1);
  EXPECT_TRUE(std::isfinite(position_error()));
  EXPECT_LT(position_error(), 1.0);
  EXPECT_LT(rotation_error(), 0.03);
}

TEST_F(StateEstimatorModule, SteadyStateDoesNotAllocateAndStaysInBudget) {
  std::printf("state_estimator configure: %llu bytes of budget %llu\n",
              static_cast<unsigned long long>(health().memory_used_bytes),
              static_cast<unsigned long long>(health().memory_budget_bytes));
  EXPECT_LE(health().memory_used_bytes, health().memory_budget_bytes);
  fly(kT0, kT0 + 3 * kNsPerSecond);
  std::uint64_t allocations = 0;
  {
    test::AllocationScope scope;
    fly(kT0 + 3 * kNsPerSecond + kImuPeriodNs, kT0 + 6 * kNsPerSecond);
    allocations = scope.allocations();
  }
  EXPECT_EQ(allocations, 0u);
  EXPECT_GE(module_->counters().nodes, 80u);
}

}  // namespace
}  // namespace rivermap::modules
