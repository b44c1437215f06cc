// Time to register one full 1081-step scan (eq. 1 + deskew with a pose ring
// of 500 poses at 200 Hz, every step a return, water filter on). Target: <= 50 us.
#include <benchmark/benchmark.h>

#include <cmath>
#include <numbers>

#include "modules/laser_registration/registration.hpp"

namespace {

using namespace rivermap;
using namespace rivermap::modules;

void BM_RegisterScan(benchmark::State& state) {
  constexpr std::size_t kSteps = msg::LASER_SCAN_MAX_STEPS;
  constexpr TimeNs kT0 = 10 * kNsPerSecond;
  constexpr double kDeg = std::numbers::pi / 180.0;
  msg::LaserScan scan;
  scan.timestamp_sample(kT0);
  scan.angle_min_rad(static_cast<float>(-135 * kDeg));
  scan.angle_increment_rad(static_cast<float>(0.25 * kDeg));
  scan.time_increment_ns(17361);
  scan.range_min_m(0.1f);
  scan.range_max_m(30.0f);
  scan.ranges_m().resize(kSteps);
  scan.intensities().assign(kSteps, 1000.0f);
  for (std::size_t i = 0; i < kSteps; ++i) scan.ranges_m()[i] = 3.0f + 0.01f * static_cast<float>(i % 500);
  scan.sweep_angle_start_rad(6.2f);
  scan.sweep_angle_end_rad(0.02f);
  PoseRing ring;
  ring.reserve(500);
  // Flying east at 3 m/s, 5 m up, yawing at 0.2 rad/s: poses 5 ms apart ending after the scan.
  for (int k = -480; k < 20; ++k) {
    const TimeNs t = kT0 + static_cast<TimeNs>(k * 5) * kNsPerMs;
    const double ts = static_cast<double>(t - kT0) / 1e9;
    ring.push(BodyPose{.t_ns = t, .p_m = Eigen::Vector3d(3.0 * ts, 0.0, 5.0),
                       .q = Eigen::Quaterniond(Eigen::AngleAxisd(0.2 * ts, Eigen::Vector3d::UnitZ()))});
  }
  const LaserGeometry geometry;
  const RegistrationFilter filter;
  msg::PointCloud cloud;
  cloud.points().reserve(kSteps);
  RegistrationCounts counts;
  for (auto _ : state) {
    const RegisterResult r = register_scan(scan, geometry, scan.sweep_angle_start_rad(), scan.sweep_angle_end_rad(),
                                           ring, filter, cloud, counts);
    benchmark::DoNotOptimize(r);
    benchmark::DoNotOptimize(cloud.points().data());
  }
  state.counters["points"] = counts.registered;
  state.SetItemsProcessed(state.iterations() * static_cast<std::int64_t>(kSteps));
}
BENCHMARK(BM_RegisterScan)->Unit(benchmark::kMicrosecond);

}  // namespace

BENCHMARK_MAIN();
