// One steady-state stereo pair through the odometry (detection of both
// images, circular matching with the filter's prediction, sub-pixel
// refinement, RANSAC + GN, filter), default parameters, on rendered frames of
// the textured box scene (test/synthetic_scene.hpp) moving 0.6 m and 0.6 deg
// per frame (3 m/s at 5 Hz). Frames 2..5 of a sequence are timed (steady
// state, with the filter's prediction); items/s = pairs/s. The third
// argument picks the image kernels' SIMD twin: 0 native (SSE2 / NEON), 1 the
// portable code (simd.hpp), for their ratio in one run.
// Target: <= 20 ms per 1024x768 pair on one core; read the CPU column / 4.
#include <benchmark/benchmark.h>

#include <cstdlib>
#include <algorithm>
#include <cstring>
#include <vector>

#include "modules/stereo_vo/stereo_odometry.hpp"
#include "modules/stereo_vo/test/synthetic_scene.hpp"

namespace {

using namespace rivermap::vo;

constexpr int kFrames = 6;

void BM_StereoPair(benchmark::State& state) {
  const int w = static_cast<int>(state.range(0)), h = static_cast<int>(state.range(1));
  const Intrinsics k = test::sim_like_camera(w, h);
  const std::size_t px = static_cast<std::size_t>(w) * static_cast<std::size_t>(h);
  test::Scene scene;
  std::vector<std::vector<std::uint8_t>> frames;
  for (int f = 0; f < kFrames; ++f) {
    std::vector<std::uint8_t> pair(2 * px);
    scene.render(k, test::camera_pose({0.04 * f, 0, -4.0 + 0.6 * f}, 0.01 * f), pair.data(), pair.data() + px);
    frames.push_back(std::move(pair));
  }
  StereoOdometry vo;
  Params p;
  // Tuning aid: VO_NMS, VO_TAU, VO_SPB override the defaults.
  if (const char* e = std::getenv("VO_NMS")) p.nms_radius_px = std::atoi(e);
  if (const char* e = std::getenv("VO_TAU")) p.detect_threshold = std::atoi(e);
  if (const char* e = std::getenv("VO_SPB")) p.starts_per_bucket = std::atoi(e);
  vo.configure(p, w, h);
  vo.set_camera(k);
  vo.use_portable_kernels(state.range(2) != 0);
  state.SetLabel(vo.kernels());
  const auto load = [&](int f) {
    std::memcpy(vo.input_left(), frames[static_cast<std::size_t>(f)].data(), px);
    std::memcpy(vo.input_right(), frames[static_cast<std::size_t>(f)].data() + px, px);
  };
  constexpr std::int64_t kDt = 200'000'000;
  int inliers = 0, matches = 0, features = 0, ok = 0, timed = 0;
  double det = 0, mat = 0, mot = 0;
  for (auto _ : state) {
    // Frames 0 and 1 start the odometry and its filter (untimed); 2.. are steady state.
    state.PauseTiming();
    vo.reset();
    for (int f = 0; f < 2; ++f) {
      load(f);
      vo.process(f * kDt);
    }
    for (int f = 2; f < kFrames; ++f) {
      load(f);
      state.ResumeTiming();
      const FrameResult& r = vo.process(f * kDt);
      state.PauseTiming();
      benchmark::DoNotOptimize(r.inliers);
      inliers += r.inliers, matches += r.matches, features += r.features_left, ok += r.status == FrameStatus::kOk;
      det += r.cpu_detect_ms, mat += r.cpu_match_ms, mot += r.cpu_motion_ms;
      ++timed;
    }
    state.ResumeTiming();
  }
  state.SetItemsProcessed(timed);  // pairs
  state.counters["pairs_ok_pct"] = 100.0 * ok / std::max(timed, 1);
  state.counters["inliers"] = static_cast<double>(inliers) / std::max(timed, 1);
  state.counters["matches"] = static_cast<double>(matches) / std::max(timed, 1);
  state.counters["detect_ms"] = det / std::max(timed, 1);
  state.counters["match_ms"] = mat / std::max(timed, 1);
  state.counters["motion_ms"] = mot / std::max(timed, 1);
  state.counters["features"] = static_cast<double>(features) / std::max(timed, 1);
}
BENCHMARK(BM_StereoPair)
    ->Args({1024, 768, 0})
    ->Args({752, 480, 0})
    ->Args({1024, 768, 1})
    ->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
