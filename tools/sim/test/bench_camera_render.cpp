// One 1024x768 stereo view of the renderer's test scene (4 m above a 300 m
// river), with one worker thread and with two, at four places along the
// river. The simulator renders every pair of a mission this way, so this is
// what `rivermap sim` spends per camera frame.
#include <benchmark/benchmark.h>

#include "tools/sim/camera_render.hpp"
#include "tools/sim/test/camera_render_fixture.hpp"

namespace {

using namespace rivermap::sim;

void BM_RenderView(benchmark::State& state) {
  const int threads = static_cast<int>(state.range(0));
  render_test::Fixture fx;
  CameraRenderer r(fx.world, fx.rig.cam, camera_render_params(render_test::kSeed), threads);
  constexpr double kStations_m[] = {40.0, 95.0, 150.0, 185.0};
  std::uint64_t view = 0;
  for (auto _ : state) {
    const double x = kStations_m[view % 4];
    const bool right = (view / 4) % 2 == 1;
    r.render(render_test::camera_at(fx.world, fx.rig, x, right), x, fx.exposure, view, fx.bayer, fx.mask);
    benchmark::DoNotOptimize(fx.bayer.data());
    ++view;
  }
  state.SetLabel(std::to_string(threads) + " thread(s)");
}
BENCHMARK(BM_RenderView)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
