// One 640x480 working frame through the segmenter (descriptors, GMMs,
// reflections, novelty, SVM), default parameters. Target: <= 50 ms on one core.
// BM_SegmentFrame: a synthetic frame (no mirror image in it);
// BM_SegmentSimulatorFrame: simulator views of the renderer's test river,
// which the dense reflection search works hardest on.
#include <benchmark/benchmark.h>

#include <cmath>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "modules/river_segmentation/segmenter.hpp"
#include "tools/sim/test/camera_render_fixture.hpp"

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

void BM_SegmentSimulatorFrame(benchmark::State& state) {
  using namespace rivermap::sim;
  constexpr int kW = 640, kH = 480;
  constexpr double kStations_m[] = {40.0, 70.0, 95.0, 120.0, 150.0, 185.0};
  constexpr int kStations = 6;
  render_test::Fixture fx;
  CameraRenderer r(fx.world, fx.rig.cam, camera_render_params(render_test::kSeed), 2);
  const double scale = static_cast<double>(kW) / fx.rig.cam.width_px;
  // Rendered, demosaicked and resized as the module does, before timing.
  std::vector<std::vector<std::uint8_t>> frames;
  std::vector<WaterGeometry> geometry;
  for (int i = 0; i < kStations; ++i) {
    const Eigen::Isometry3d pose = render_test::camera_at(fx.world, fx.rig, kStations_m[i]);
    r.render(pose, kStations_m[i], fx.exposure, static_cast<std::uint64_t>(i), fx.bayer, fx.mask);
    const cv::Mat raw(fx.rig.cam.height_px, fx.rig.cam.width_px, CV_8UC1, fx.bayer.data());
    cv::Mat bgr, small;
    cv::cvtColor(raw, bgr, cv::COLOR_BayerBG2BGR);
    cv::resize(bgr, small, cv::Size(kW, kH), 0, 0, cv::INTER_LINEAR);
    frames.emplace_back(small.data, small.data + 3 * kW * kH);
    WaterGeometry g;
    g.k << fx.rig.cam.fx_px * scale, 0, (fx.rig.cam.cx_px + 0.5) * scale - 0.5, 0, fx.rig.cam.fy_px * scale,
        (fx.rig.cam.cy_px + 0.5) * scale - 0.5, 0, 0, 1;
    g.r_world_cam = pose.linear();
    g.height_m = pose.translation().z();
    geometry.push_back(g);
  }
  RiverSegmenter s;
  SegmenterParams p;
  s.configure(p);
  SegmentStats st;
  int i = 0;
  for (auto _ : state) {
    const WaterGeometry& g = geometry[static_cast<std::size_t>(i % kStations)];
    benchmark::DoNotOptimize(s.segment(frames[static_cast<std::size_t>(i % kStations)].data(), g.horizon(), g, st));
    ++i;
  }
  state.counters["reflections"] = st.dense_reflections + st.flat_reflections;
  state.counters["positives"] = st.positives;
}
BENCHMARK(BM_SegmentSimulatorFrame)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
