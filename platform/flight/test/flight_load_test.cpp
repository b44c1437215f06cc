// The safety path under an artificial mapping load: its own program, run
// alone (RUN_SERIAL), since its mapping thread holds a core at SCHED_FIFO for
// seconds and would starve a test running beside it.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <thread>

#include "platform/flight/test/flight_test_support.hpp"

namespace rivermap::flight {
namespace {

using support::Relay;
using support::shared_participant;
using support::wait_for;

// On the mapping thread: an artificial load. Its timer is due every 100 ms and
// each step spins for kBurnStep of CPU, so the thread is always late and runs
// step after step: its core is busy for the whole run.
constexpr auto kBurnStep = std::chrono::milliseconds(300);

class Burner final : public runtime::Module {
 public:
  runtime::ModuleSpec spec() const override { return {"burner", runtime::ThreadClass::kMapping, 64 * 1024}; }
  Status configure(runtime::ModuleContext& ctx) override {
    return ctx.add_timer(100 * kNsPerMs, [this](TimeNs) {
      const auto end = std::chrono::steady_clock::now() + kBurnStep;
      std::uint64_t x = 1;
      while (std::chrono::steady_clock::now() < end) x = x * 6364136223846793005ull + 1;
      sink.store(x);
      ticks.fetch_add(1);
    });
  }
  std::atomic<std::uint64_t> sink{0};
  std::atomic<int> ticks{0};
};

// Feeds IMU samples at the scan rate (40 Hz) to a relay while the mapping
// thread burns CPU step after step and a normal-priority spinner loads the
// machine; returns the relay's latency from capture to publish, as the
// runtime measured it (ModuleTiming).
struct LoadedRun {
  runtime::LatencyHistogram latency;
  int sent = 0;
  int relayed = 0;
  int burner_ticks = 0;
};

LoadedRun run_loaded(runtime::ThreadClass relay_thread) {
  constexpr int kSamples = 80;                         // 2 s at 40 Hz
  constexpr auto kSamplePeriod = std::chrono::milliseconds(25);
  dds::Participant& p = shared_participant();
  EXPECT_TRUE(p.ensure_writer(msgs::TopicId::imu).is_ok());
  config::Config cfg = config::Config::empty();
  SteadyClock clock(7 * kNsPerSecond);
  FlightRuntime rt(cfg, p, clock, FlightOptions{.realtime = true, .health_period_ns = kNsPerSecond});
  Relay relay(relay_thread);
  Burner burner;
  rt.add_module(relay);
  rt.add_module(burner);
  LoadedRun out;
  if (!rt.configure().is_ok() || !rt.start().is_ok()) {
    ADD_FAILURE() << "flight runtime did not start";
    return out;
  }
  std::atomic<bool> spin{true};
  std::thread spinner([&spin] {
    std::uint64_t x = 1;
    while (spin.load(std::memory_order_relaxed)) x = x * 2862933555777941757ull + 3;
    EXPECT_NE(x, 0u);
  });
  EXPECT_TRUE(wait_for([&] { return burner.ticks.load() >= 1; }));  // the load is on before the first sample
  msg::Imu imu;
  auto next = std::chrono::steady_clock::now();
  for (int i = 0; i < kSamples; ++i) {
    imu.timestamp_sample(clock.now_ns());
    imu.angular_velocity_rad_s({static_cast<double>(i + 1), 0, 0});
    EXPECT_TRUE(p.publish(msgs::TopicId::imu, &imu).is_ok());
    ++out.sent;
    next += kSamplePeriod;
    std::this_thread::sleep_until(next);
  }
  if (relay_thread == runtime::ThreadClass::kSafety) {
    EXPECT_TRUE(wait_for([&] { return relay.relayed.load() >= kSamples; }));
  } else {
    std::this_thread::sleep_for(2 * kBurnStep);  // behind the burner, some samples are dropped: no count to wait for
  }
  spin.store(false);
  spinner.join();
  rt.stop();
  const ModuleTiming t = rt.timing(0);
  EXPECT_EQ(t.output_count, 1u);
  if (t.output_count == 1) {
    EXPECT_EQ(t.outputs[0].topic, msgs::TopicId::velocity_limits);
    EXPECT_EQ(t.outputs[0].unstamped, 0u);
    out.latency = t.outputs[0].latency;
  }
  out.relayed = relay.relayed.load();
  out.burner_ticks = burner.ticks.load();
  return out;
}

// The safety path never waits for a lower-priority module: with the mapping
// thread busy for the whole run (300 ms steps) and a spinner on the other
// core, the safety module's capture-to-publish latency stays far below one
// mapping step. The control puts the same relay on the mapping thread, where
// it must wait for the step in progress: the measurement sees that.
// The bounds are structural (a fraction of a 300 ms step), not a deadline:
// the figures under load are measured in docs/benchmarks.md.
TEST(FlightRuntime, SafetyLatencyHoldsWhileTheMappingThreadIsLoaded) {
  const LoadedRun safety = run_loaded(runtime::ThreadClass::kSafety);
  std::printf("safety relay under load: %d of %d relayed, latency p50 %.3f ms p99 %.3f ms max %.3f ms, %d burner steps\n",
              safety.relayed, safety.sent, static_cast<double>(safety.latency.quantile_ns(0.5)) / 1e6,
              static_cast<double>(safety.latency.quantile_ns(0.99)) / 1e6,
              static_cast<double>(safety.latency.max_ns()) / 1e6, safety.burner_ticks);
  EXPECT_EQ(safety.relayed, safety.sent);
  EXPECT_EQ(safety.latency.count(), static_cast<std::uint64_t>(safety.sent));
  const std::uint64_t step_ns = static_cast<std::uint64_t>(std::chrono::nanoseconds(kBurnStep).count());
  EXPECT_LT(safety.latency.quantile_ns(0.99), step_ns / 6);  // 50 ms
  EXPECT_LT(safety.latency.max_ns(), step_ns / 2);
  EXPECT_GE(safety.burner_ticks, 5);  // the load ran throughout (2 s of 300 ms steps)

  const LoadedRun control = run_loaded(runtime::ThreadClass::kMapping);
  std::printf("control relay on the mapping thread: %d of %d relayed, latency p50 %.3f ms p99 %.3f ms max %.3f ms\n",
              control.relayed, control.sent, static_cast<double>(control.latency.quantile_ns(0.5)) / 1e6,
              static_cast<double>(control.latency.quantile_ns(0.99)) / 1e6,
              static_cast<double>(control.latency.max_ns()) / 1e6);
  ASSERT_GT(control.latency.count(), 0u);
  EXPECT_GT(control.latency.quantile_ns(0.99), step_ns / 2);
}

}  // namespace
}  // namespace rivermap::flight
