#include "platform/flight/flight_runtime.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <thread>

#include "tests/support/alloc_counter.hpp"

namespace rivermap::flight {
namespace {

constexpr auto kWaitLimit = std::chrono::seconds(10);
constexpr auto kPoll = std::chrono::milliseconds(10);

template <typename F>
bool wait_for(F&& done) {
  const auto end = std::chrono::steady_clock::now() + kWaitLimit;
  while (std::chrono::steady_clock::now() < end) {
    if (done()) return true;
    std::this_thread::sleep_for(kPoll);
  }
  return done();
}

// On the safety thread (or another, for a control): turns each IMU sample
// into a VelocityLimits stamped with the sample's capture time, and records
// the thread it ran on.
class Relay final : public runtime::Module {
 public:
  explicit Relay(runtime::ThreadClass thread = runtime::ThreadClass::kSafety) : thread_(thread) {}
  runtime::ModuleSpec spec() const override { return {"relay", thread_, 256 * 1024}; }
  Status configure(runtime::ModuleContext& ctx) override {
    Result<runtime::Publisher<msg::VelocityLimits>> pub = ctx.advertise(msgs::topics::velocity_limits);
    if (!pub) return pub.status();
    pub_ = *pub;
    return ctx.subscribe(msgs::topics::imu, 8, [this](const msg::Imu& m) {
      out_.timestamp_sample(m.timestamp_sample());
      out_.max_speed_up_m_s(static_cast<float>(m.angular_velocity_rad_s()[0]));
      char name[32] = {};
      pthread_getname_np(pthread_self(), name, sizeof(name));
      thread_ok.store(std::string_view(name) == "rm_safety");
      Status st = pub_.publish(out_);
      if (st) relayed.fetch_add(1);
    });
  }
  std::atomic<int> relayed{0};
  std::atomic<bool> thread_ok{false};

 private:
  runtime::ThreadClass thread_;
  runtime::Publisher<msg::VelocityLimits> pub_;
  msg::VelocityLimits out_;
};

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

dds::Participant& shared_participant() {
  // One participant per test process (Fast DDS does not reuse participant ids).
  static std::unique_ptr<dds::Participant> p = [] {
    dds::DdsOptions o;
    o.domain_id = static_cast<std::uint32_t>(getpid() % 200 + 10);
    o.participant_name = "flight_test";
    Result<std::unique_ptr<dds::Participant>> r = dds::Participant::create(o);
    EXPECT_TRUE(r.is_ok()) << r.status().to_string();
    return r.is_ok() ? std::move(*r) : nullptr;
  }();
  return *p;
}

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
