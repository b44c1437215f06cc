#include "platform/flight/flight_runtime.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <thread>

#include "platform/flight/test/flight_test_support.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::flight {
namespace {

using support::Relay;
using support::shared_participant;
using support::wait_for;

// On the mapping thread (500 ms period): a timer step that takes 600 ms.
class Slow final : public runtime::Module {
 public:
  runtime::ModuleSpec spec() const override { return {"slow", runtime::ThreadClass::kMapping, 64 * 1024}; }
  Status configure(runtime::ModuleContext& ctx) override {
    return ctx.add_timer(100 * kNsPerMs, [this](TimeNs) {
      std::this_thread::sleep_for(std::chrono::milliseconds(600));
      ticks.fetch_add(1);
    });
  }
  std::atomic<int> ticks{0};
};



TEST(FlightRuntime, ModuleOnItsThreadReceivesAndPublishesOverDds) {
  dds::Participant& p = shared_participant();
  std::atomic<int> received{0};
  std::atomic<float> last_value{0.0f};
  std::uint32_t reader = 0;
  ASSERT_TRUE(p.subscribe(msgs::TopicId::velocity_limits, [&](const void* m) {
                 last_value.store(static_cast<const msg::VelocityLimits*>(m)->max_speed_up_m_s());
                 received.fetch_add(1);
               }, &reader).is_ok());
  ASSERT_TRUE(p.ensure_writer(msgs::TopicId::imu).is_ok());

  config::Config cfg = config::Config::empty();
  SteadyClock clock(5 * kNsPerSecond);
  FlightRuntime rt(cfg, p, clock, FlightOptions{.realtime = true, .health_period_ns = 200 * kNsPerMs});
  Relay relay;
  rt.add_module(relay);
  ASSERT_TRUE(rt.configure().is_ok());
  ASSERT_TRUE(rt.start().is_ok());
  msg::Imu imu;
  int sent = 0;
  EXPECT_TRUE(wait_for([&] {
    imu.timestamp_sample(clock.now_ns());
    imu.angular_velocity_rad_s({static_cast<double>(++sent), 0, 0});
    EXPECT_TRUE(p.publish(msgs::TopicId::imu, &imu).is_ok());
    return received.load() >= 5;
  }));
  rt.stop();
  EXPECT_TRUE(relay.thread_ok.load());
  EXPECT_GE(relay.relayed.load(), 5);
  EXPECT_GT(last_value.load(), 0.0f);
  const runtime::HealthState h = rt.health(0);
  EXPECT_EQ(h.state, msg::MODULE_STATE_STOPPED);
  EXPECT_GE(h.steps, 5u);
  // No assertion on deadline misses here: whether a 25 ms deadline holds is a
  // timing question (sanitizers, a loaded CI machine), measured, not tested.
  EXPECT_GT(h.memory_used_bytes, 0u);
  // The real-time setup either took effect or said once, per kind, why not.
  for (const std::string& n : rt.notes()) EXPECT_FALSE(n.empty());
  EXPECT_LE(rt.notes().size(), 3u);
  ASSERT_TRUE(p.unsubscribe(reader).is_ok());
}

TEST(FlightRuntime, OverlongStepIsADeadlineMissAndHealthIsPublished) {
  dds::Participant& p = shared_participant();
  std::atomic<std::uint64_t> published_misses{0};
  std::uint32_t reader = 0;
  ASSERT_TRUE(p.subscribe(msgs::TopicId::health, [&](const void* m) {
                 const auto* h = static_cast<const msg::ModuleHealth*>(m);
                 if (std::string_view(h->module_name().data()) == "slow") published_misses.store(h->deadline_misses());
               }, &reader).is_ok());
  config::Config cfg = config::Config::empty();
  SteadyClock clock;
  FlightRuntime rt(cfg, p, clock, FlightOptions{.realtime = false, .health_period_ns = 100 * kNsPerMs});
  Slow slow;
  rt.add_module(slow);
  ASSERT_TRUE(rt.configure().is_ok());
  ASSERT_TRUE(rt.start().is_ok());
  EXPECT_TRUE(wait_for([&] { return published_misses.load() >= 2; }));
  rt.stop();
  const runtime::HealthState h = rt.health(0);
  EXPECT_GE(h.deadline_misses, 2u);
  EXPECT_EQ(h.deadline_misses, h.steps);  // every 600 ms step overran the 500 ms period
  EXPECT_TRUE(rt.notes().empty());  // realtime off: nothing attempted, nothing to report
  ASSERT_TRUE(p.unsubscribe(reader).is_ok());
}

// What a write costs the publishing thread inside Fast DDS 2.9, after
// warm-up, for a best-effort sensor topic and a reliable safety topic (the
// in-process reader's take runs on this thread too). Measured 1 and 11 per
// write; the flight path is therefore NOT allocation-free inside Fast DDS.
// This pins the figures so that a regression (or an improvement to record)
// shows up.
constexpr double kBestEffortAllocsPerWrite = 1.0;
constexpr double kReliableAllocsPerWrite = 11.0;

TEST(FlightRuntime, DdsWriteAllocationsOnThePublishingThread) {
  dds::Participant& p = shared_participant();
  std::atomic<int> got_imu{0}, got_limits{0};
  std::uint32_t r1 = 0, r2 = 0;
  ASSERT_TRUE(p.subscribe(msgs::TopicId::imu, [&](const void*) { got_imu.fetch_add(1); }, &r1).is_ok());
  ASSERT_TRUE(p.subscribe(msgs::TopicId::velocity_limits, [&](const void*) { got_limits.fetch_add(1); }, &r2).is_ok());
  msg::Imu imu;
  msg::VelocityLimits limits;
  ASSERT_TRUE(wait_for([&] {
    EXPECT_TRUE(p.publish(msgs::TopicId::imu, &imu).is_ok());
    EXPECT_TRUE(p.publish(msgs::TopicId::velocity_limits, &limits).is_ok());
    return got_imu.load() > 50 && got_limits.load() > 50;
  }));
  constexpr int kWrites = 200;
  test::AllocationScope imu_scope;
  for (int i = 0; i < kWrites; ++i) ASSERT_TRUE(p.publish(msgs::TopicId::imu, &imu).is_ok());
  const std::uint64_t imu_allocs = imu_scope.allocations();
  test::AllocationScope limits_scope;
  for (int i = 0; i < kWrites; ++i) ASSERT_TRUE(p.publish(msgs::TopicId::velocity_limits, &limits).is_ok());
  const std::uint64_t limits_allocs = limits_scope.allocations();
  std::printf("DDS write allocations per message on the publishing thread: imu %.2f, velocity_limits %.2f\n",
              static_cast<double>(imu_allocs) / kWrites, static_cast<double>(limits_allocs) / kWrites);
  EXPECT_LE(static_cast<double>(imu_allocs) / kWrites, kBestEffortAllocsPerWrite);
  EXPECT_LE(static_cast<double>(limits_allocs) / kWrites, kReliableAllocsPerWrite);
  RecordProperty("imu_allocs_per_write", std::to_string(static_cast<double>(imu_allocs) / kWrites));
  RecordProperty("limits_allocs_per_write", std::to_string(static_cast<double>(limits_allocs) / kWrites));
  ASSERT_TRUE(p.unsubscribe(r1).is_ok());
  ASSERT_TRUE(p.unsubscribe(r2).is_ok());
}


TEST(FlightRuntime, ThreadTableOrdersPrioritiesSafetyFirst) {
  EXPECT_GT(thread_entry(runtime::ThreadClass::kSafety).fifo_priority,
            thread_entry(runtime::ThreadClass::kEstimation).fifo_priority);
  EXPECT_GT(thread_entry(runtime::ThreadClass::kEstimation).fifo_priority,
            thread_entry(runtime::ThreadClass::kSystem).fifo_priority);
  // Health is published above the two classes that may overrun.
  EXPECT_GT(thread_entry(runtime::ThreadClass::kSystem).fifo_priority,
            thread_entry(runtime::ThreadClass::kPerception).fifo_priority);
  EXPECT_GT(thread_entry(runtime::ThreadClass::kPerception).fifo_priority,
            thread_entry(runtime::ThreadClass::kMapping).fifo_priority);
}

}  // namespace
}  // namespace rivermap::flight
