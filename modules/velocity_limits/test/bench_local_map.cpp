// Local map costs: insert_scan per 1081-point scan (target <= 2.5 ms = 10 % of
// a core at 43 240 points/s), the 72-sector distances, collision queries.
#include <benchmark/benchmark.h>

#include <chrono>
#include <vector>

#include "modules/velocity_limits/collision.hpp"
#include "modules/velocity_limits/local_map.hpp"
#include "modules/velocity_limits/test/scan_fixture.hpp"

namespace rv = rivermap::velocity_limits;
using Eigen::Vector3d;

namespace {
constexpr double kSpeedMS = 2.0;
constexpr double kScanHz = 40.0;
constexpr int kSweepScans = 40;  // a half turn of the laser

struct Flight {
  explicit Flight(const rv::LocalMapConfig& c) : map(c) { scan.reserve(rv::test::kBeams); }
  // Advances one scan: fly along x, roll the scan plane.
  rv::InsertStats step() {
    const Vector3d o(kSpeedMS * n / kScanHz, 0, 0);
    rv::test::make_scan(world, o, n * M_PI / kSweepScans, scan);
    map.recentre(o);
    ++n;
    return map.insert_scan(o, scan);
  }
  Vector3d position() const { return {kSpeedMS * n / kScanHz, 0, 0}; }
  rv::test::World world;
  rv::LocalMap map;
  std::vector<rv::MapPoint> scan;
  int n = 0;
};

rv::LocalMapConfig config(double free_range_m, int stride) {
  rv::LocalMapConfig c;
  c.free_range_m = free_range_m;
  c.free_ray_stride = stride;
  return c;
}

// Args: free range [m], free-ray stride. Scan generation is excluded (paused).
void BM_InsertScan(benchmark::State& state) {
  Flight f(config(static_cast<double>(state.range(0)), static_cast<int>(state.range(1))));
  for (int i = 0; i < 2 * kSweepScans; ++i) f.step();
  double free_cells = 0;
  double endpoints = 0;
  for (auto _ : state) {
    state.PauseTiming();
    const Vector3d o(kSpeedMS * f.n / kScanHz, 0, 0);
    rv::test::make_scan(f.world, o, f.n * M_PI / kSweepScans, f.scan);
    ++f.n;
    state.ResumeTiming();
    f.map.recentre(o);
    const rv::InsertStats st = f.map.insert_scan(o, f.scan);
    free_cells += static_cast<double>(st.free_cells);
    endpoints += static_cast<double>(st.endpoints);
  }
  state.counters["free_cells"] = benchmark::Counter(free_cells, benchmark::Counter::kAvgIterations);
  state.counters["endpoints"] = benchmark::Counter(endpoints, benchmark::Counter::kAvgIterations);
  state.counters["nodes"] = static_cast<double>(f.map.node_count());
  state.counters["arrays_per_node"] = static_cast<double>(f.map.pool().in_use(2)) / static_cast<double>(f.map.pool().in_use(0));
  state.counters["coarse_kb"] = static_cast<double>(f.map.coarse().bytes()) / 1024.0;
}
BENCHMARK(BM_InsertScan)
    ->Args({4, 1})->Args({8, 1})->Args({8, 2})->Args({12, 2})->Args({15, 4})->Args({30, 1})->Args({30, 4})->Args({30, 8})
    ->Unit(benchmark::kMillisecond)->Iterations(400);

void BM_Recentre(benchmark::State& state) {
  Flight f(config(8, 1));
  for (int i = 0; i < 200; ++i) f.step();
  double shift = 0;
  for (auto _ : state) {
    shift += 5.1;
    f.map.recentre(f.position() + Vector3d(shift, 0, 0));
    state.PauseTiming();
    // The recentre call deletes evict_nodes_per_call nodes; the rest would go
    // in the next scans' inserts: here at once, to count the whole eviction.
    state.counters["evicted_in_call"] = static_cast<double>(f.map.last_evicted_nodes());
    const auto t0 = std::chrono::steady_clock::now();
    f.map.finish_eviction();
    state.counters["evict_rest_us"] = std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
    state.counters["evicted_total"] = static_cast<double>(f.map.last_evicted_nodes());
    f.map.recentre(f.position(), true);
    for (int i = 0; i < 20; ++i) f.step();
    shift = 0;
    state.ResumeTiming();
  }
}
BENCHMARK(BM_Recentre)->Unit(benchmark::kMicrosecond)->Iterations(20);

void BM_SectorDistances(benchmark::State& state) {
  Flight f(config(8, 1));
  for (int i = 0; i < 200; ++i) f.step();
  rv::SectorDistances s;
  for (auto _ : state) {
    f.map.sector_distances(f.position(), 30.0, s);
    benchmark::DoNotOptimize(s);
  }
}
BENCHMARK(BM_SectorDistances)->Unit(benchmark::kMicrosecond);

// Args: 0 sphere, 1 capsule 1 m; occupied via 0 FCL, 1 own traversal.
void BM_Collision(benchmark::State& state) {
  Flight f(config(8, 1));
  for (int i = 0; i < 200; ++i) f.step();
  rv::CollisionChecker check(f.map, 2.0, state.range(1) == 0 ? rv::CollisionChecker::Occupied::kFcl : rv::CollisionChecker::Occupied::kOwnTraversal);
  const Vector3d p = f.position();
  int i = 0;
  double dist = 0;
  for (auto _ : state) {
    const Vector3d a = p + Vector3d(0.05 * (i % 20), 0.03 * (i % 7), 0);
    const Vector3d b = state.range(0) == 0 ? a : Vector3d(a + Vector3d(1.0, 0.2, 0));
    const rv::CollisionResult r = check.segment(a, b, 0.5);
    dist += r.distance_m;
    benchmark::DoNotOptimize(r);
    ++i;
  }
  state.counters["mean_distance_m"] = benchmark::Counter(dist, benchmark::Counter::kAvgIterations);
}
BENCHMARK(BM_Collision)->Args({0, 0})->Args({1, 0})->Args({0, 1})->Args({1, 1})->Unit(benchmark::kMicrosecond);
}  // namespace

BENCHMARK_MAIN();
