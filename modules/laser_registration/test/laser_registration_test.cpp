// The module through the replay scheduler: waiting for poses, faults, memory.
#include "modules/laser_registration/laser_registration.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <numbers>

#include "platform/runtime/replay_scheduler.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::modules {
namespace {

constexpr TimeNs kMs = kNsPerMs;
constexpr TimeNs kScanPeriod = 25 * kMs;
constexpr TimeNs kPosePeriod = 5 * kMs;      // 200 Hz, as rt/gt/pose
constexpr std::uint32_t kStepNs = 17361;
constexpr std::size_t kSteps = msg::LASER_SCAN_MAX_STEPS;
constexpr TimeNs kLastStep = (kSteps - 1) * kStepNs;  // 18.75 ms after the first
constexpr TimeNs kLatency = 2 * kMs;                  // scan published after its last step
constexpr double kPi = std::numbers::pi;

class RegistrationModuleTest : public ::testing::Test {
 protected:
  void SetUp() override { configure(""); }
  void configure(const std::string& yaml) {
    Result<config::Config> c = config::Config::load_string(yaml, "test.yaml");
    ASSERT_TRUE(c.is_ok());
    cfg_ = *c;
    scheduler_ = std::make_unique<runtime::ReplayScheduler>(cfg_);
    module_ = std::make_unique<LaserRegistration>();
    scheduler_->add_module(*module_);
    const Status st = scheduler_->configure();
    ASSERT_TRUE(st.is_ok()) << st.to_string();
    scan_.ranges_m().assign(kSteps, 5.0f);
    scan_.intensities().assign(kSteps, 1000.0f);
    scan_.angle_min_rad(static_cast<float>(-0.75 * kPi));
    scan_.angle_increment_rad(static_cast<float>(0.25 * kPi / 180));
    scan_.time_increment_ns(kStepNs);
    scan_.range_min_m(0.1f);
    scan_.range_max_m(30.0f);
    pose_.frame(msg::FRAME_WORLD_ENU);
    pose_.orientation_q({1, 0, 0, 0});
  }
  void pose_at(TimeNs t) {
    pose_.timestamp_sample(t);
    pose_.position_m({1.0 * static_cast<double>(t) / 1e9, 0.0, 4.0});  // 1 m/s east, 4 m up
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::gt_pose, &pose_, t).is_ok());
  }
  // A scan starting at t0 arrives after its last step, with the sweep turning at 1 Hz.
  void scan_at(TimeNs t0, std::uint32_t seq) {
    scan_.timestamp_sample(t0);
    scan_.scan_seq(seq);
    const double a = std::fmod(2 * kPi * static_cast<double>(t0) / 1e9, 2 * kPi);
    scan_.sweep_angle_start_rad(static_cast<float>(a));
    scan_.sweep_angle_end_rad(static_cast<float>(std::fmod(a + 2 * kPi * 0.01875, 2 * kPi)));
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::laser_scan, &scan_, t0 + kLastStep + kLatency).is_ok());
  }
  const runtime::HealthState& health() const { return scheduler_->health(0); }

  config::Config cfg_ = config::Config::empty();
  std::unique_ptr<runtime::ReplayScheduler> scheduler_;
  std::unique_ptr<LaserRegistration> module_;
  msg::LaserScan scan_;
  msg::PoseEstimate pose_;
};

TEST_F(RegistrationModuleTest, ScanWaitsForThePoseAfterItsLastStep) {
  const TimeNs t0 = kNsPerSecond;
  for (TimeNs t = t0 - 50 * kMs; t <= t0 + 15 * kMs; t += kPosePeriod) pose_at(t);
  scan_at(t0, 3);  // arrives at t0 + 20.75 ms: poses reach only t0 + 15 ms
  EXPECT_EQ(module_->pending(), 1u);
  EXPECT_EQ(module_->counters().clouds, 0u);
  pose_at(t0 + 20 * kMs);  // covers the last step (t0 + 18.75 ms)
  EXPECT_EQ(module_->pending(), 0u);
  ASSERT_EQ(module_->counters().clouds, 1u);
  const msg::PointCloud& c = module_->last_cloud();
  EXPECT_EQ(c.scan_seq(), 3u);
  EXPECT_EQ(c.timestamp_sample(), t0);
  EXPECT_EQ(c.frame(), msg::FRAME_WORLD_ENU);
  EXPECT_EQ(module_->counters().points + module_->counters().water + module_->counters().no_return, kSteps);
  EXPECT_GT(module_->counters().points, 0u);
  EXPECT_EQ(health().state, msg::MODULE_STATE_RUNNING);
}

TEST_F(RegistrationModuleTest, ScanWhosePosesNeverComeIsDroppedAfterPoseWait) {
  const TimeNs t0 = kNsPerSecond;
  for (TimeNs t = t0 - 50 * kMs; t <= t0 + 10 * kMs; t += kPosePeriod) pose_at(t);
  scan_at(t0, 1);
  const TimeNs arrival = t0 + kLastStep + kLatency;
  scheduler_->run_until(arrival + 180 * kMs);  // within pose_wait_s = 0.2 s
  EXPECT_EQ(module_->pending(), 1u);
  scheduler_->run_until(arrival + 230 * kMs);  // the 50 Hz check after 0.2 s
  EXPECT_EQ(module_->pending(), 0u);
  EXPECT_EQ(module_->counters().pose_timeouts, 1u);
  EXPECT_EQ(module_->counters().clouds, 0u);
  EXPECT_EQ(health().fault_code, LaserRegistration::kFaultPoseTimeout);
  EXPECT_EQ(health().fault_severity, runtime::Severity::kWarning);
  EXPECT_TRUE(health().fault_active);
}

TEST_F(RegistrationModuleTest, NoPoseYetIsAWarningAndNoOutput) {
  scan_at(kNsPerSecond, 1);
  scheduler_->run_until(kNsPerSecond + 300 * kMs);
  EXPECT_EQ(module_->counters().no_pose_scans, 1u);
  EXPECT_EQ(module_->counters().clouds, 0u);
  EXPECT_EQ(health().fault_code, LaserRegistration::kFaultNoPose);
  EXPECT_EQ(health().fault_severity, runtime::Severity::kWarning);
}

TEST_F(RegistrationModuleTest, MalformedScanIsAnErrorAndDropped) {
  const TimeNs t0 = kNsPerSecond;
  for (TimeNs t = t0 - 50 * kMs; t <= t0 + 15 * kMs; t += kPosePeriod) pose_at(t);
  scan_.angle_increment_rad(0.0f);
  scan_at(t0, 1);
  EXPECT_EQ(module_->counters().bad_scans, 1u);
  EXPECT_EQ(health().fault_code, LaserRegistration::kFaultBadScan);
  EXPECT_EQ(health().fault_severity, runtime::Severity::kError);
  scan_.angle_increment_rad(0.004f);
  scan_.time_increment_ns(0);
  scan_at(t0 + 1 * kMs, 2);
  scan_.time_increment_ns(kStepNs);
  scan_.intensities().resize(10);
  scan_at(t0 + 2 * kMs, 3);
  scan_.intensities().assign(kSteps, 1.0f);
  scan_.timestamp_sample(t0 + 3 * kMs);
  scan_.sweep_angle_start_rad(NAN);
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::laser_scan, &scan_, t0 + 25 * kMs).is_ok());
  EXPECT_EQ(module_->counters().bad_scans, 4u);
  EXPECT_EQ(module_->counters().clouds, 0u);
  EXPECT_EQ(module_->pending(), 0u);
}

TEST_F(RegistrationModuleTest, StalledSweepIsReported) {
  const TimeNs t0 = kNsPerSecond;
  TimeNs next_pose = t0 - 50 * kMs;
  for (std::uint32_t k = 0; k < 5; ++k) {
    for (; next_pose <= t0 + k * kScanPeriod + 20 * kMs; next_pose += kPosePeriod) pose_at(next_pose);
    scan_.timestamp_sample(t0 + k * kScanPeriod);
    scan_.sweep_angle_start_rad(1.0f);
    scan_.sweep_angle_end_rad(1.0f);
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::laser_scan, &scan_, t0 + k * kScanPeriod + 20 * kMs).is_ok());
    if (k < 4) {
      EXPECT_NE(health().fault_code, LaserRegistration::kFaultSweepStalled);
    }
  }
  EXPECT_EQ(health().fault_code, LaserRegistration::kFaultSweepStalled);
  EXPECT_EQ(health().fault_severity, runtime::Severity::kError);
  EXPECT_EQ(health().state, msg::MODULE_STATE_DEGRADED);  // stays while stalled, though clouds go out
  EXPECT_EQ(module_->counters().clouds, 5u);
}

TEST_F(RegistrationModuleTest, ConfigSetsTheMountAndRejectsANonUnitQuaternion) {
  configure("laser_registration:\n  mount_translation_m: [0.03, 0.01, 0.05]\n  mount_rotation_q: [1, 0, 0, 0]\n");
  EXPECT_NEAR(module_->geometry().t_base_laser_m.y(), 0.01, 1e-12);
  EXPECT_NEAR(module_->geometry().q_base_laser.w(), 1.0, 1e-12);
  Result<config::Config> c = config::Config::load_string("laser_registration:\n  mount_rotation_q: [1, 1, 0, 0]\n", "t.yaml");
  ASSERT_TRUE(c.is_ok());
  runtime::ReplayScheduler s(*c);
  LaserRegistration m;
  s.add_module(m);
  const Status st = s.configure();
  ASSERT_FALSE(st.is_ok());
  EXPECT_EQ(st.code(), ErrorCode::kConfig);
  EXPECT_NE(st.message().find("laser_registration.mount_rotation_q"), std::string::npos) << st.message();
}

TEST_F(RegistrationModuleTest, SteadyStateDoesNotAllocateAndStaysInBudget) {
  std::printf("laser_registration configure: %llu bytes of budget %llu\n",
              static_cast<unsigned long long>(health().memory_used_bytes),
              static_cast<unsigned long long>(health().memory_budget_bytes));
  EXPECT_LE(health().memory_used_bytes, health().memory_budget_bytes);
  EXPECT_GT(health().memory_used_bytes, 0u);
  // Warm up: poses and scans interleaved as the simulator publishes them.
  const TimeNs start = kNsPerSecond;
  TimeNs next_pose = start - 50 * kMs;
  std::uint32_t seq = 0;
  const auto run_scans = [&](int n) {
    for (int k = 0; k < n; ++k) {
      const TimeNs t0 = start + static_cast<TimeNs>(seq) * kScanPeriod;
      const TimeNs arrival = t0 + kLastStep + kLatency;
      while (next_pose <= arrival) {
        pose_at(next_pose);
        next_pose += kPosePeriod;
      }
      scan_at(t0, seq++);
    }
  };
  run_scans(10);
  const std::uint64_t clouds_before = module_->counters().clouds;
  test::AllocationScope scope;
  run_scans(200);
  scheduler_->run_until(start + 211 * kScanPeriod + 100 * kMs);  // timers and health included
  EXPECT_EQ(scope.allocations(), 0u);
  EXPECT_GE(module_->counters().clouds - clouds_before, 199u);
  EXPECT_EQ(module_->counters().pose_timeouts, 0u);
  EXPECT_EQ(module_->counters().slots_full, 0u);
}

}  // namespace
}  // namespace rivermap::modules
