// Scan in -> limits out: one 1081-point registered cloud through the module
// (LocalMap recentre + insert, sector and cone distances, limits, publish of
// velocity_limits and obstacle_distance) in the replay scheduler, on the
// analytic river world of scan_fixture.hpp (water, banks at +-15 m, trunks),
// the vehicle flying at 3 m/s. Reports the thread CPU time per scan: mean
// (Google Benchmark's cpu_time) and p50 / p99 / max over the iterations of
// the whole step, and to_limits_*: from the step's start to the publication
// of the limits (the module publishes them before it inserts the scan).
#include <benchmark/benchmark.h>
#include <time.h>

#include <algorithm>
#include <vector>

#include "modules/velocity_limits/test/scan_fixture.hpp"
#include "modules/velocity_limits/test/vl_fixture.hpp"

namespace {

using namespace rivermap;
using namespace rivermap::modules::vltest;

double thread_cpu_ns() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) * 1e9 + static_cast<double>(ts.tv_nsec);
}

Caster river_world() {
  static const velocity_limits::test::World world;
  return [](const Eigen::Vector3d& o, const Eigen::Vector3d& d, msg::PointKind& kind) {
    velocity_limits::PointKind k;
    const double r = world.cast(o, d, k);
    kind = static_cast<msg::PointKind>(k);
    return r;
  };
}

void BM_ScanToLimits(benchmark::State& state) {
  Harness h;
  if (!h.status()) {
    state.SkipWithError(h.status().to_string().c_str());
    return;
  }
  h.sink().keep = false;
  const Caster cast = river_world();
  int i = 0;
  const auto inputs = [&](bool send) {
    const TimeNs t = kNsPerSecond + i * kScanPeriod_ns;
    const Eigen::Vector3d p(0.075 * i, 0.0, 0.0);  // 3 m/s
    h.pose(t, p, 0.0);
    h.scan(t);
    h.prepare_scan(p, cast, 0.157 * i);
    if (send) h.send_prepared(t, p);
    ++i;
    return std::make_pair(t, p);
  };
  for (int w = 0; w < 200; ++w) inputs(true);  // 5 s: the map is full around the vehicle
  std::vector<double> ns, sector_ns, vertical_ns, to_limits_ns;
  ns.reserve(100000);
  to_limits_ns.reserve(100000);
  double step_start_ns = 0;
  h.sink().on_limits = [&] { to_limits_ns.push_back(thread_cpu_ns() - step_start_ns); };
  sector_ns.reserve(100000);
  vertical_ns.reserve(100000);
  velocity_limits::SectorDistances sd;
  velocity_limits::VerticalDistances vd;
  for (auto _ : state) {
    state.PauseTiming();
    const auto [t, p] = inputs(false);
    state.ResumeTiming();
    const double c0 = thread_cpu_ns();
    step_start_ns = c0;
    h.send_prepared(t, p);
    ns.push_back(thread_cpu_ns() - c0);
    // The two distance queries again, alone (the same map and pose): their share of the above.
    state.PauseTiming();
    const double c1 = thread_cpu_ns();
    h.module().map().sector_distances(p, 30.0, sd);
    const double c2 = thread_cpu_ns();
    h.module().map().vertical_distances(p, 30.0, velocity_limits::kVerticalConeHalfAngleRad, 0.0, vd);
    vertical_ns.push_back(thread_cpu_ns() - c2);
    sector_ns.push_back(c2 - c1);
    state.ResumeTiming();
  }
  std::sort(ns.begin(), ns.end());
  std::sort(sector_ns.begin(), sector_ns.end());
  std::sort(vertical_ns.begin(), vertical_ns.end());
  std::sort(to_limits_ns.begin(), to_limits_ns.end());
  h.sink().on_limits = nullptr;
  const auto pct_of = [](const std::vector<double>& v, double q) { return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1))] / 1e6; };
  const auto pct = [&](double q) { return pct_of(ns, q); };
  state.counters["sector_p50_ms"] = pct_of(sector_ns, 0.5);
  state.counters["sector_p99_ms"] = pct_of(sector_ns, 0.99);
  state.counters["vertical_p50_ms"] = pct_of(vertical_ns, 0.5);
  state.counters["vertical_p99_ms"] = pct_of(vertical_ns, 0.99);
  state.counters["to_limits_p50_ms"] = pct_of(to_limits_ns, 0.5);
  state.counters["to_limits_p99_ms"] = pct_of(to_limits_ns, 0.99);
  state.counters["to_limits_max_ms"] = pct_of(to_limits_ns, 1.0);
  state.counters["p50_ms"] = pct(0.5);
  state.counters["p99_ms"] = pct(0.99);
  state.counters["max_ms"] = pct(1.0);
  state.counters["map_nodes"] = static_cast<double>(h.module().map().node_count());
}
BENCHMARK(BM_ScanToLimits)->Unit(benchmark::kMillisecond)->Iterations(800);

}  // namespace

BENCHMARK_MAIN();
