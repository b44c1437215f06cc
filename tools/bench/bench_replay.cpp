// Overhead of the deterministic replay scheduler per delivered message.
//
// A trivial module subscribes to rt/sensors/imu (depth 8); the loop calls
// ReplayScheduler::inject() with one Imu per iteration, 10 ms of mission time
// apart (a 100 Hz IMU), so one iteration = one message delivered to the
// module (checked: counter delivered_per_iter must be 1). The time per
// iteration is therefore the scheduler's cost per message: ring copy, event
// heap push/pop, dispatch through std::function, health bookkeeping, plus the
// runtime's own health message once per mission second (every 100 inputs).
//
//   BM_ReplayInject/sink:0           the module only counts
//   BM_ReplayInject/sink:1           same, with an OutputSink attached. Inputs
//                                    are not serialized for sinks (only what
//                                    the graph publishes is), so the sink sees
//                                    just the health messages
//   BM_ReplayInjectRepublish/sink:0  the module also publishes a PoseEstimate
//                                    on rt/estimation/pose_highrate per Imu
//   BM_ReplayInjectRepublish/sink:1  same, with a sink: every published pose is
//                                    serialized to CDR and handed to the sink,
//                                    so the difference to sink:0 is the
//                                    serialization (+ sink call) cost
#include <benchmark/benchmark.h>

#include <cstddef>
#include <cstdint>
#include <span>

#include "platform/runtime/replay_scheduler.hpp"

namespace {

using namespace rivermap;

class ImuModule final : public runtime::Module {
 public:
  explicit ImuModule(bool republish) : republish_(republish) {}
  runtime::ModuleSpec spec() const override {
    return {.name = "bench_imu", .thread = runtime::ThreadClass::kEstimation, .memory_budget_bytes = 1u << 20};
  }
  Status configure(runtime::ModuleContext& ctx) override {
    if (republish_) {
      Result<runtime::Publisher<msg::PoseEstimate>> pub = ctx.advertise(msgs::topics::pose_highrate);
      if (!pub) return pub.status();
      pose_pub_ = *pub;
    }
    return ctx.subscribe(msgs::topics::imu, 8, [this](const msg::Imu& m) {
      ++count_;
      if (republish_) {
        pose_.timestamp_sample(m.timestamp_sample());
        pose_.angular_velocity_rad_s()[0] = m.angular_velocity_rad_s()[0];
        const Status st = pose_pub_.publish(pose_);
        benchmark::DoNotOptimize(st.is_ok());
      }
    });
  }
  std::uint64_t count() const { return count_; }

 private:
  bool republish_;
  std::uint64_t count_ = 0;
  runtime::Publisher<msg::PoseEstimate> pose_pub_;
  msg::PoseEstimate pose_;
};

class ByteSink final : public runtime::OutputSink {
 public:
  void on_output(const msgs::TopicInfo&, const void*, std::span<const std::byte> cdr) override {
    bytes_ += cdr.size();
    ++messages_;
    benchmark::DoNotOptimize(cdr.data());
  }
  std::uint64_t bytes() const { return bytes_; }
  std::uint64_t messages() const { return messages_; }

 private:
  std::uint64_t bytes_ = 0;
  std::uint64_t messages_ = 0;
};

void run(benchmark::State& state, bool republish) {
  const bool with_sink = state.range(0) != 0;
  const config::Config cfg = config::Config::empty();
  runtime::ReplayScheduler scheduler(cfg);
  ImuModule module(republish);
  ByteSink sink;
  scheduler.add_module(module);
  if (with_sink) scheduler.add_sink(sink);
  if (const Status st = scheduler.configure(); !st) {
    state.SkipWithError(st.message().c_str());
    return;
  }
  msg::Imu imu;
  imu.angular_velocity_rad_s()[0] = 0.01;
  imu.linear_acceleration_m_s2()[2] = -9.81;
  TimeNs t = kNsPerSecond;
  for (auto _ : state) {
    t += 10 * kNsPerMs;
    imu.timestamp_sample(t);
    imu.sample_seq(imu.sample_seq() + 1);
    if (const Status st = scheduler.inject(msgs::TopicId::imu, &imu, t); !st) {
      state.SkipWithError(st.message().c_str());
      return;
    }
  }
  const double iters = static_cast<double>(state.iterations());
  state.SetItemsProcessed(static_cast<std::int64_t>(module.count()));
  state.counters["delivered_per_iter"] = static_cast<double>(module.count()) / iters;
  state.counters["dropped"] = static_cast<double>(scheduler.stats().dropped);
  if (with_sink) {
    state.counters["sink_msgs_per_iter"] = static_cast<double>(sink.messages()) / iters;
    state.counters["sink_bytes_per_msg"] =
        sink.messages() > 0 ? static_cast<double>(sink.bytes()) / static_cast<double>(sink.messages()) : 0.0;
  }
}

void BM_ReplayInject(benchmark::State& state) { run(state, false); }
void BM_ReplayInjectRepublish(benchmark::State& state) { run(state, true); }

BENCHMARK(BM_ReplayInject)->ArgName("sink")->Arg(0)->Arg(1);
BENCHMARK(BM_ReplayInjectRepublish)->ArgName("sink")->Arg(0)->Arg(1);

}  // namespace

BENCHMARK_MAIN();
