// render_frame: renders one simulated stereo frame as PNG, for the docs and
// for looking at the camera renderer (camera_render.hpp). Builds the same
// world and trajectory as `rivermap sim` for the seed and mission, renders
// the left and right raw Bayer views at the given mission time, demosaics
// them, and writes
//   PREFIX_left.png, PREFIX_right.png   the demosaiced views
//   PREFIX_mask.png                     the true river mask over the left view
//
//   render_frame --seed N --mission {smoke|river2km} --time T_S --out PREFIX [--width PX]
// --width downscales the PNGs (e.g. 512 for the docs). Prints the render time
// and where the vehicle is (canopy, bridge, pier distances) to help pick times.
#include <Eigen/Geometry>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "tools/sim/camera_model.hpp"
#include "tools/sim/camera_render.hpp"
#include "tools/sim/trajectory.hpp"
#include "tools/sim/world.hpp"

namespace {

namespace sim = rivermap::sim;

constexpr double kSmokeLength_m = 300.0;   // as sim.cpp builds the missions
constexpr double kRiver2kmLength_m = 1000.0;
constexpr double kPierAt = 0.3;            // the pier stands at this fraction of the river (world.cpp)
constexpr int kAeWarmupFrames = 6;         // converge the auto exposure before the frame we keep
constexpr double kFramePeriod_s = 1.0 / 15.0;
constexpr double kMaskAlpha = 0.45;

int usage() {
  std::fprintf(stderr, "usage: render_frame --seed N --mission {smoke|river2km} --time T_S --out PREFIX [--width PX]\n");
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  std::uint64_t seed = 1;
  std::string mission = "smoke", prefix;
  double t_s = 20.0;
  int out_width = 0;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--seed") seed = std::strtoull(argv[i + 1], nullptr, 10);
    else if (a == "--mission") mission = argv[i + 1];
    else if (a == "--time") t_s = std::atof(argv[i + 1]);
    else if (a == "--out") prefix = argv[i + 1];
    else if (a == "--width") out_width = std::atoi(argv[i + 1]);
    else return usage();
  }
  if (prefix.empty() || (mission != "smoke" && mission != "river2km") || argc % 2 != 1) return usage();
  const bool river2km = mission == "river2km";

  const sim::World world(sim::WorldParams{.length_m = river2km ? kRiver2kmLength_m : kSmokeLength_m, .seed = seed});
  const sim::Trajectory traj(world, river2km, seed);
  const sim::StereoRig rig = sim::default_stereo_rig();
  sim::CameraRenderParams params = sim::camera_render_params(seed);
  params.exposure_max_us = rig.exposure_max_us;
  sim::CameraRenderer renderer(world, rig.cam, params, 2);

  const std::size_t n = static_cast<std::size_t>(rig.cam.width_px) * rig.cam.height_px;
  std::vector<std::uint8_t> left(n), right(n), mask(n);
  sim::Exposure exposure{.exposure_us = 0.25 * rig.exposure_max_us, .gain_db = 0.0};
  double ms = 0;
  for (int k = kAeWarmupFrames; k >= 0; --k) {
    const double t = std::max(0.0, t_s - k * kFramePeriod_s);
    sim::Vec3 p;
    Eigen::Quaterniond q;
    traj.pose(t, p, q);
    const auto t0 = std::chrono::steady_clock::now();
    const std::uint64_t key = static_cast<std::uint64_t>(std::llround(t * 1e3)) << 1;
    renderer.render(sim::camera_in_world(p, q, rig, false), t, exposure, key, left, mask);
    ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    renderer.render(sim::camera_in_world(p, q, rig, true), t, exposure, key | 1u, right, {});
    if (k > 0) exposure = renderer.next_exposure(exposure);
  }
  sim::Vec3 p;
  Eigen::Quaterniond q;
  traj.pose(t_s, p, q);

  // RGGB with R at (0,0): OpenCV names Bayer patterns by the second row's
  // first two pixels, so RGGB is COLOR_BayerBG.
  const int w = rig.cam.width_px, h = rig.cam.height_px;
  cv::Mat l_raw(h, w, CV_8UC1, left.data()), r_raw(h, w, CV_8UC1, right.data()), m(h, w, CV_8UC1, mask.data());
  cv::Mat l_bgr, r_bgr;
  cv::cvtColor(l_raw, l_bgr, cv::COLOR_BayerBG2BGR);
  cv::cvtColor(r_raw, r_bgr, cv::COLOR_BayerBG2BGR);
  cv::Mat overlay = l_bgr.clone();
  cv::Mat tint(h, w, CV_8UC3, cv::Scalar(255, 60, 0));
  cv::Mat blended;
  cv::addWeighted(l_bgr, 1 - kMaskAlpha, tint, kMaskAlpha, 0, blended);
  blended.copyTo(overlay, m);
  if (out_width > 0 && out_width < w) {
    const cv::Size sz(out_width, out_width * h / w);
    for (cv::Mat* img : {&l_bgr, &r_bgr, &overlay}) cv::resize(*img, *img, sz, 0, 0, cv::INTER_AREA);
  }
  if (!cv::imwrite(prefix + "_left.png", l_bgr) || !cv::imwrite(prefix + "_right.png", r_bgr) ||
      !cv::imwrite(prefix + "_mask.png", overlay)) {
    std::fprintf(stderr, "render_frame: cannot write %s_*.png\n", prefix.c_str());
    return 1;
  }
  std::printf("t=%.2f s  body (%.1f, %.1f, %.1f) m  canopy_closed=%d  bridge at %.1f m  pier at %.1f m\n", t_s, p.x(),
              p.y(), p.z(), world.canopy_closed(p.x()) ? 1 : 0, world.bridge_x() - p.x(),
              kPierAt * world.length_m() - p.x());
  std::printf("left view %.1f ms (2 threads), exposure %.0f us %.1f dB, mean %.0f DN -> %s_{left,right,mask}.png\n", ms,
              exposure.exposure_us, exposure.gain_db, renderer.last_mean_dn(), prefix.c_str());
  return 0;
}
