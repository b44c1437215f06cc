// Publish -> receive latency through rivermap::dds between two participants
// of this process on the default (loopback-confined) options: a 1081-point
// LaserScan on rt/sensors/laser_scan (best effort) and a VelocityLimits on
// rt/safety/velocity_limits (reliable, 100 ms deadline).
//
// One iteration publishes one sample and waits (spinning with yield) until
// the subscriber's handler has seen that sample; the iteration time is the
// steady-clock interval from just before publish() to the handler's entry
// (manual time). Counters: p50_us, p99_us, max_us over the iterations of the
// run, and lost (best-effort samples that did not arrive within 100 ms and
// were sent again; not part of the latencies).
//
// --path=interprocess|interprocess-noshm|intraprocess (default
// interprocess) picks how Fast DDS 2.9 carries the samples. Both participants
// live in this process, and by default Fast DDS hands samples between
// participants of one process directly (intraprocess delivery), which is not
// what two processes on one host see:
//   interprocess        intraprocess delivery off (library settings), SHM
//                       transport on (the flight default). User data goes by
//                       Fast DDS data sharing (DataSharingQosPolicy AUTO: the
//                       types are bounded and the endpoints on one host; the
//                       writer pools appear as /dev/shm/fast_datasharing_*),
//                       the reliable protocol's control messages by the SHM
//                       transport, discovery by UDPv4 on 127.0.0.1.
//   interprocess-noshm  as interprocess with the SHM transport off: data
//                       sharing still carries the samples, the control
//                       messages go by UDPv4 on 127.0.0.1 too (about one
//                       datagram per reliable sample in /proc/net/snmp).
//   intraprocess        Fast DDS's default within one process.
// No mode puts the sample payload on the UDP socket: that would need data
// sharing off in the DataWriter/DataReader QoS that platform/dds/dds.cpp sets.
// The participants are created once per process: Fast DDS 2.9 does not reuse
// participant ids, and unicast discovery only looks for ids 0..3.
#include <benchmark/benchmark.h>
#include <unistd.h>

#include <fastdds/dds/domain/DomainParticipantFactory.hpp>
#include <fastrtps/xmlparser/XMLProfileManager.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "platform/dds/dds.hpp"

namespace {

using rivermap::msgs::TopicId;
using Clock = std::chrono::steady_clock;

std::string g_path = "interprocess";

struct Probe {
  std::atomic<std::uint64_t> seen_seq{0};
  std::atomic<std::int64_t> seen_at_ns{0};
};

std::int64_t now_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now().time_since_epoch()).count();
}

struct Pair {
  Probe scan_probe;
  Probe limits_probe;
  std::unique_ptr<rivermap::dds::Participant> pub;
  std::unique_ptr<rivermap::dds::Participant> sub;
  std::string error;
};

std::unique_ptr<Pair> g_pair;

Pair& pair() {
  if (g_pair) return *g_pair;
  g_pair = std::make_unique<Pair>();
  Pair& out = *g_pair;
  {
    auto* factory = eprosima::fastdds::dds::DomainParticipantFactory::get_instance();
    if (factory->load_profiles() != ReturnCode_t::RETCODE_OK) {
      out.error = "cannot load Fast DDS profiles";
      return out;
    }
    eprosima::fastrtps::LibrarySettingsAttributes lib = eprosima::fastrtps::xmlparser::XMLProfileManager::library_settings();
    lib.intraprocess_delivery =
        g_path == "intraprocess" ? eprosima::fastrtps::INTRAPROCESS_FULL : eprosima::fastrtps::INTRAPROCESS_OFF;
    eprosima::fastrtps::xmlparser::XMLProfileManager::library_settings(lib);
    rivermap::dds::DdsOptions o;
    o.domain_id = static_cast<std::uint32_t>(::getpid() % 200 + 10);
    o.shared_memory = g_path != "interprocess-noshm";
    o.participant_name = "bench_dds_pub";
    auto pub = rivermap::dds::Participant::create(o);
    o.participant_name = "bench_dds_sub";
    auto sub = rivermap::dds::Participant::create(o);
    if (!pub || !sub) {
      out.error = "cannot create participants: " + (!pub ? pub.status().message() : sub.status().message());
      return out;
    }
    out.pub = std::move(*pub);
    out.sub = std::move(*sub);
  }
  return out;
}

// Starts the subscription once and waits (at most 10 s) for the match.
bool ensure_matched(Pair& p, TopicId topic, bool& subscribed) {
  if (!subscribed) {
    Probe* probe = topic == TopicId::laser_scan ? &p.scan_probe : &p.limits_probe;
    rivermap::dds::SampleHandler handler;
    if (topic == TopicId::laser_scan) {
      handler = [probe](const void* m) {
        const std::int64_t t = now_ns();
        const auto* s = static_cast<const rivermap::msg::LaserScan*>(m);
        probe->seen_at_ns.store(t, std::memory_order_relaxed);
        probe->seen_seq.store(s->scan_seq(), std::memory_order_release);
      };
    } else {
      handler = [probe](const void* m) {
        const std::int64_t t = now_ns();
        const auto* v = static_cast<const rivermap::msg::VelocityLimits*>(m);
        probe->seen_at_ns.store(t, std::memory_order_relaxed);
        probe->seen_seq.store(v->timestamp_sample(), std::memory_order_release);
      };
    }
    if (!p.sub->subscribe(topic, std::move(handler)) || !p.pub->ensure_writer(topic)) return false;
    subscribed = true;
  }
  const auto deadline = Clock::now() + std::chrono::seconds(10);
  while (p.pub->matched_readers(topic) < 1 || p.sub->matched_writers(topic) < 1) {
    if (Clock::now() > deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return true;
}

void report(benchmark::State& state, std::vector<double>& lat_us, std::uint64_t lost) {
  if (lat_us.empty()) return;
  std::sort(lat_us.begin(), lat_us.end());
  auto pct = [&](double q) {
    const std::size_t i = static_cast<std::size_t>(q * static_cast<double>(lat_us.size() - 1) + 0.5);
    return lat_us[std::min(i, lat_us.size() - 1)];
  };
  state.counters["p50_us"] = pct(0.50);
  state.counters["p99_us"] = pct(0.99);
  state.counters["max_us"] = lat_us.back();
  state.counters["samples"] = static_cast<double>(lat_us.size());
  state.counters["lost"] = static_cast<double>(lost);
}

template <typename Msg>
void run_latency(benchmark::State& state, TopicId topic, Msg& msg, Probe& probe, bool reliable,
                 void (*set_seq)(Msg&, std::uint64_t)) {
  static std::uint64_t seq = 0;  // grows across runs, so a late sample of an earlier run never matches
  std::vector<double> lat_us;
  lat_us.reserve(1 << 16);
  std::uint64_t lost = 0;
  Pair& p = pair();
  for (auto _ : state) {
    for (;;) {
      set_seq(msg, ++seq);
      const std::int64_t t0 = now_ns();
      if (!p.pub->publish(topic, &msg)) {
        state.SkipWithError("publish failed");
        return;
      }
      const std::int64_t give_up = t0 + (reliable ? 10'000'000'000 : 100'000'000);
      bool got = false;
      while (now_ns() < give_up) {
        if (probe.seen_seq.load(std::memory_order_acquire) == seq) {
          got = true;
          break;
        }
        std::this_thread::yield();
      }
      if (got) {
        const double dt = static_cast<double>(probe.seen_at_ns.load(std::memory_order_relaxed) - t0) * 1e-9;
        state.SetIterationTime(dt);
        lat_us.push_back(dt * 1e6);
        break;
      }
      if (reliable) {
        state.SkipWithError("reliable sample not received within 10 s");
        return;
      }
      ++lost;
    }
  }
  report(state, lat_us, lost);
}

void BM_DdsLatency_LaserScan_BestEffort(benchmark::State& state) {
  static bool subscribed = false;
  Pair& p = pair();
  if (!p.error.empty()) {
    state.SkipWithError(p.error.c_str());
    return;
  }
  if (!ensure_matched(p, TopicId::laser_scan, subscribed)) {
    state.SkipWithError("laser_scan: no match within 10 s");
    return;
  }
  rivermap::msg::LaserScan scan;
  scan.ranges_m().resize(rivermap::msg::LASER_SCAN_MAX_STEPS);
  scan.intensities().resize(rivermap::msg::LASER_SCAN_MAX_STEPS);
  for (std::size_t i = 0; i < rivermap::msg::LASER_SCAN_MAX_STEPS; ++i) {
    scan.ranges_m()[i] = 1.0f + 0.01f * static_cast<float>(i);
    scan.intensities()[i] = static_cast<float>(i % 512);
  }
  state.SetLabel(g_path);
  run_latency<rivermap::msg::LaserScan>(state, TopicId::laser_scan, scan, p.scan_probe, false,
                                        [](rivermap::msg::LaserScan& m, std::uint64_t s) {
                                          m.scan_seq(static_cast<std::uint32_t>(s));
                                        });
}

void BM_DdsLatency_VelocityLimits_Reliable(benchmark::State& state) {
  static bool subscribed = false;
  Pair& p = pair();
  if (!p.error.empty()) {
    state.SkipWithError(p.error.c_str());
    return;
  }
  if (!ensure_matched(p, TopicId::velocity_limits, subscribed)) {
    state.SkipWithError("velocity_limits: no match within 10 s");
    return;
  }
  rivermap::msg::VelocityLimits limits;
  for (std::size_t i = 0; i < limits.max_speed_m_s().size(); ++i) limits.max_speed_m_s()[i] = 3.0f;
  state.SetLabel(g_path);
  run_latency<rivermap::msg::VelocityLimits>(state, TopicId::velocity_limits, limits, p.limits_probe, true,
                                             [](rivermap::msg::VelocityLimits& m, std::uint64_t s) {
                                               m.timestamp_sample(s);
                                             });
}

BENCHMARK(BM_DdsLatency_LaserScan_BestEffort)->UseManualTime()->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_DdsLatency_VelocityLimits_Reliable)->UseManualTime()->Unit(benchmark::kMicrosecond);

}  // namespace

int main(int argc, char** argv) {
  // Our own flag, removed before Google Benchmark sees the arguments.
  int kept = 1;
  for (int i = 1; i < argc; ++i) {
    constexpr std::string_view kFlag = "--path=";
    const std::string_view a(argv[i]);
    if (a.starts_with(kFlag)) {
      g_path = std::string(a.substr(kFlag.size()));
      if (g_path != "interprocess" && g_path != "interprocess-noshm" && g_path != "intraprocess") {
        std::fprintf(stderr, "bench_dds: --path must be interprocess, interprocess-noshm or intraprocess\n");
        return 2;
      }
    } else {
      argv[kept++] = argv[i];
    }
  }
  argc = kept;
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  // The participants go before static destruction reaches Fast DDS.
  g_pair.reset();
  return 0;
}
