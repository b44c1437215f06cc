// One 640x480 working frame through the segmenter (descriptors, GMMs,
// reflections, novelty, SVM), default parameters. Target: <= 50 ms on one core.
#include <benchmark/benchmark.h>

#include <cmath>
#include <vector>

#include "modules/river_segmentation/segmenter.hpp"

namespace {

using namespace rivermap::modules;

void BM_SegmentFrame(benchmark::State& state) {
  constexpr int kW = 640, kH = 480, kHorizon = 200;
  std::vector<std::uint8_t> bgr(3 * kW * kH);
  SplitMix r(7);
  for (int y = 0; y < kH; ++y) {
    for (int x = 0; x < kW; ++x) {
      std::uint8_t* p = &bgr[static_cast<std::size_t>(3 * (y * kW + x))];
      const double n = 60.0 * r.uniform();
      if (y > kHorizon && x > 120) {
        const double w = 8.0 * std::sin(0.9 * y) + 0.2 * n;
        p[0] = static_cast<std::uint8_t>(150 + w), p[1] = static_cast<std::uint8_t>(130 + w), p[2] = static_cast<std::uint8_t>(110 + w);
      } else {
        p[0] = static_cast<std::uint8_t>(30 + 0.3 * n), p[1] = static_cast<std::uint8_t>(90 + n), p[2] = static_cast<std::uint8_t>(50 + 0.5 * n);
      }
    }
  }
  WaterGeometry g;
  g.k << 300, 0, 319.5, 0, 300, 239.5, 0, 0, 1;
  g.r_world_cam << 1, 0, 0, 0, 0, 1, 0, -1, 0;
  g.height_m = 3.0;
  RiverSegmenter s;
  SegmenterParams p;
  s.configure(p);
  const Eigen::Vector3d l(0.0, -1.0, kHorizon);
  SegmentStats st;
  for (auto _ : state) {
    benchmark::DoNotOptimize(s.segment(bgr.data(), l, g, st));
  }
  state.counters["positives"] = st.positives;
  state.counters["corners"] = st.corners;
}
BENCHMARK(BM_SegmentFrame)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
