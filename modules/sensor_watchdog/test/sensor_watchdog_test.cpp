#include "modules/sensor_watchdog/sensor_watchdog.hpp"

#include <gtest/gtest.h>

#include "platform/runtime/replay_scheduler.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::modules {
namespace {

constexpr TimeNs kMs = kNsPerMs;

class WatchdogTest : public ::testing::Test {
 protected:
  void SetUp() override {
    scheduler_.add_module(watchdog_);
    ASSERT_TRUE(scheduler_.configure().is_ok());
  }
  void imu_at(TimeNs t, TimeNs sample) {
    imu_.timestamp_sample(sample);
    ASSERT_TRUE(scheduler_.inject(msgs::TopicId::imu, &imu_, t).is_ok());
  }
  config::Config cfg_ = config::Config::empty();
  runtime::ReplayScheduler scheduler_{cfg_};
  SensorWatchdog watchdog_;
  msg::Imu imu_;
};

TEST_F(WatchdogTest, ImuSilenceBeyondFivePeriodsIsAnError) {
  // 100 Hz IMU, stale after 5 periods = 50 ms of silence.
  for (int i = 1; i <= 10; ++i) imu_at(i * 10 * kMs, i * 10 * kMs);
  scheduler_.run_until(150 * kMs);  // 50 ms after the last sample: not yet stale
  EXPECT_FALSE(watchdog_.stream(SensorWatchdog::kImu).stale);
  // Checks run at 10 Hz from the first input (10 ms): the one at 210 ms sees 110 ms of silence.
  scheduler_.run_until(209 * kMs);
  EXPECT_FALSE(watchdog_.stream(SensorWatchdog::kImu).stale);
  scheduler_.run_until(210 * kMs);
  EXPECT_TRUE(watchdog_.stream(SensorWatchdog::kImu).stale);
  const runtime::HealthState& h = scheduler_.health(0);
  EXPECT_EQ(h.fault_code, SensorWatchdog::fault_code(SensorWatchdog::kFaultStale, SensorWatchdog::kImu));
  EXPECT_EQ(h.fault_severity, runtime::Severity::kError);
  EXPECT_EQ(h.state, msg::MODULE_STATE_DEGRADED);
  EXPECT_STREQ(h.fault_text, "imu");
  // A new sample clears it.
  imu_at(220 * kMs, 220 * kMs);
  EXPECT_FALSE(watchdog_.stream(SensorWatchdog::kImu).stale);
  EXPECT_EQ(scheduler_.health(0).state, msg::MODULE_STATE_RUNNING);
}

TEST_F(WatchdogTest, UnseenStreamIsNotWatched) {
  imu_at(10 * kMs, 10 * kMs);
  scheduler_.run_until(40 * kMs);
  EXPECT_FALSE(watchdog_.stream(SensorWatchdog::kLaser).stale);
  EXPECT_EQ(watchdog_.stream(SensorWatchdog::kLaser).messages, 0u);
}

TEST_F(WatchdogTest, BackwardsAndFutureStampsAreFaults) {
  imu_at(100 * kMs, 100 * kMs);
  imu_at(110 * kMs, 90 * kMs);  // goes backwards
  EXPECT_EQ(scheduler_.health(0).fault_code, SensorWatchdog::fault_code(SensorWatchdog::kFaultTimeBackwards, SensorWatchdog::kImu));
  imu_at(120 * kMs, 300 * kMs);  // 180 ms ahead of the clock, tolerance 50 ms
  EXPECT_EQ(scheduler_.health(0).fault_code, SensorWatchdog::fault_code(SensorWatchdog::kFaultTimeFuture, SensorWatchdog::kImu));
  EXPECT_EQ(watchdog_.stream(SensorWatchdog::kImu).bad_stamps, 2u);
  EXPECT_EQ(watchdog_.stream(SensorWatchdog::kImu).messages, 3u);
}

TEST_F(WatchdogTest, SteadyStateStepDoesNotAllocate) {
  msg::LaserScan scan;
  scan.ranges_m().assign(msg::LASER_SCAN_MAX_STEPS, 1.0f);
  imu_at(10 * kMs, 10 * kMs);
  ASSERT_TRUE(scheduler_.inject(msgs::TopicId::laser_scan, &scan, 10 * kMs).is_ok());
  scheduler_.run_until(20 * kMs);
  test::AllocationScope scope;
  for (int i = 2; i < 200; ++i) {
    imu_at(i * 10 * kMs, i * 10 * kMs);
    scan.timestamp_sample(i * 10 * kMs);
    ASSERT_TRUE(scheduler_.inject(msgs::TopicId::laser_scan, &scan, i * 10 * kMs).is_ok());
  }
  scheduler_.run_until(2100 * kMs);  // timers and health messages included
  EXPECT_EQ(scope.allocations(), 0u);
  EXPECT_EQ(watchdog_.stream(SensorWatchdog::kLaser).messages, 199u);
}

TEST(WatchdogConfig, OutOfRangeRateNamesTheKey) {
  Result<config::Config> cfg = config::Config::load_string("sensor_watchdog:\n  imu_rate_hz: 0\n", "test.yaml");
  ASSERT_TRUE(cfg.is_ok());
  runtime::ReplayScheduler scheduler(*cfg);
  SensorWatchdog watchdog;
  scheduler.add_module(watchdog);
  const Status st = scheduler.configure();
  ASSERT_FALSE(st.is_ok());
  EXPECT_EQ(st.code(), ErrorCode::kConfig);
  EXPECT_NE(st.message().find("sensor_watchdog.imu_rate_hz"), std::string::npos) << st.message();
  EXPECT_NE(st.message().find("[1, 2000]"), std::string::npos) << st.message();
}

}  // namespace
}  // namespace rivermap::modules
