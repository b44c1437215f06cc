// Camera renderer: the river mask against the world's reference raycaster,
// mirror-geometry of the reflections, the Bayer layout, texture for visual
// odometry, no heap use per frame. Determinism across thread counts is in
// camera_render_threads_test (the tsan preset's), the time per view in
// bench_camera_render.
#include "tools/sim/camera_render.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "tests/support/alloc_counter.hpp"
#include "tools/sim/test/camera_render_fixture.hpp"
#include "tools/sim/rng.hpp"

namespace rivermap::sim {
namespace {

using render_test::camera_at;
using render_test::Fixture;
using render_test::kSampleStride_px;
using render_test::kSeed;

TEST(CameraRender, TerrainMatchesWorld) {
  Fixture fx;
  CameraRenderer r(fx.world, fx.rig.cam, camera_render_params(kSeed), 1);
  Rng rng(3);
  for (int i = 0; i < 2000; ++i) {
    const double x = rng.uniform(-20, 320);
    const double y = fx.world.centerline_y(x) + rng.uniform(-40, 40);
    ASSERT_NEAR(r.terrain_height_m(x, y), fx.world.terrain_height_m(x, y), 1e-3) << x << " " << y;
  }
}

TEST(CameraRender, MaskMatchesWorldRaycast) {
  Fixture fx;
  CameraRenderer r(fx.world, fx.rig.cam, camera_render_params(kSeed), 2);
  const int w = fx.rig.cam.width_px, h = fx.rig.cam.height_px;
  for (double x : {30.0, 95.0, 150.0, 190.0}) {
    const Eigen::Isometry3d pose = camera_at(fx.world, fx.rig, x);
    r.render(pose, 10.0, fx.exposure, 1, fx.bayer, fx.mask);
    int samples = 0, agree = 0, interior = 0, interior_agree = 0, water = 0;
    for (int v = kSampleStride_px / 2; v < h; v += kSampleStride_px) {
      for (int u = kSampleStride_px / 2; u < w; u += kSampleStride_px) {
        const Hit hit = fx.world.raycast(pose.translation(), fx.ray(pose, u, v), CameraRenderer::kMaxRange_m);
        const bool truth = hit.surface == Surface::kWater;
        const bool got = fx.mask[static_cast<std::size_t>(v) * w + u] == 1;
        ++samples;
        agree += truth == got;
        water += truth;
        // Pixels whose 5x5 neighbourhood in the mask is uniform are away from
        // any boundary: there a disagreement means wrong geometry.
        bool uniform = true;
        for (int dv = -2; dv <= 2; ++dv)
          for (int du = -2; du <= 2; ++du)
            uniform &= fx.mask[static_cast<std::size_t>(v + dv) * w + u + du] == fx.mask[static_cast<std::size_t>(v) * w + u];
        if (uniform) {
          ++interior;
          interior_agree += truth == got;
          EXPECT_EQ(got, truth) << "x=" << x << " pixel " << u << "," << v;
        }
      }
    }
    EXPECT_GE(agree, 0.995 * samples) << "x=" << x;
    EXPECT_GT(water, samples / 10) << "the view must see the river";
    EXPECT_LT(water, samples * 9 / 10);
    std::printf("x=%.0f: mask agrees with World::raycast at %d/%d samples (%d/%d away from edges), water %d\n", x,
                agree, samples, interior_agree, interior, water);
  }
}

// With a mirror-flat, black (pure reflection) river, a water pixel whose
// mirrored ray (reflected about z = 0 at the water point) meets a tree crown
// must be darker than one in the same image row (about the same Fresnel
// factor) whose mirrored ray sees the open sky. Classify each row by the
// midpoint of its two class means and require the classes to separate
// cleanly; a wrong mirror (no flip, wrong plane, shifted) mixes them.
TEST(CameraRender, ReflectionsAreMirrorImages) {
  Fixture fx;
  CameraRenderParams params = camera_render_params(kSeed);
  params.ripple_slope_rad = 0.0;
  params.cloud_cover = 0.0;
  params.water_albedo.setZero();
  CameraRenderer r(fx.world, fx.rig.cam, params, 2);
  const int w = fx.rig.cam.width_px, h = fx.rig.cam.height_px;
  std::size_t n_crown = 0, n_sky = 0, ok = 0, rows = 0;
  double sum_crown = 0, sum_sky = 0;
  for (double x : {30.0, 95.0}) {
    const Eigen::Isometry3d pose = camera_at(fx.world, fx.rig, x);
    r.render(pose, 10.0, fx.exposure, 1, fx.bayer, fx.mask);
    for (int v = 0; v < h; v += 6) {
      std::vector<double> crown, sky;
      for (int uu = 1; uu < w; uu += 8) {  // green sites: (even row, odd col)
        const Vec3 d = fx.ray(pose, uu, v);
        const Hit hit = fx.world.raycast(pose.translation(), d, CameraRenderer::kMaxRange_m);
        if (hit.surface != Surface::kWater) continue;
        const Vec3 p = pose.translation() + hit.range_m * d;
        const Vec3 rd(d.x(), d.y(), -d.z());
        const Hit refl = fx.world.raycast(Vec3(p.x(), p.y(), 1e-6), rd, CameraRenderer::kMaxRange_m);
        const double g = fx.bayer[static_cast<std::size_t>(v) * w + uu];
        if (refl.surface == Surface::kObject && refl.range_m < 60) {
          const Vec3 q = p + refl.range_m * rd;
          bool is_crown = false;
          for (const Primitive& pr : fx.world.primitives())
            if (pr.kind == msg::OBSTACLE_CANOPY && std::fabs((q - pr.p0).norm() - pr.radius_m) < 1e-3) is_crown = true;
          if (is_crown) crown.push_back(g);
        } else if (refl.surface == Surface::kNone && rd.z() > 0.1) {
          sky.push_back(g);
        }
      }
      if (crown.size() < 4 || sky.size() < 4) continue;
      double mc = 0, ms = 0;
      for (double g : crown) mc += g;
      for (double g : sky) ms += g;
      sum_crown += mc;
      sum_sky += ms;
      mc /= static_cast<double>(crown.size());
      ms /= static_cast<double>(sky.size());
      const double thr = 0.5 * (mc + ms);
      for (double g : crown) ok += g < thr;
      for (double g : sky) ok += g >= thr;
      n_crown += crown.size();
      n_sky += sky.size();
      ++rows;
    }
  }
  ASSERT_GT(rows, 10u);
  ASSERT_GT(n_crown, 100u);
  ASSERT_GT(n_sky, 100u);
  const double mc = sum_crown / static_cast<double>(n_crown), ms = sum_sky / static_cast<double>(n_sky);
  const double frac = static_cast<double>(ok) / static_cast<double>(n_crown + n_sky);
  std::printf("reflections: crown mean %.1f DN (%zu px), sky mean %.1f DN (%zu px), %zu rows, %.1f%% separated\n", mc,
              n_crown, ms, n_sky, rows, 100.0 * frac);
  EXPECT_GT(ms, mc + 10.0);
  EXPECT_GE(frac, 0.95);
}

TEST(CameraRender, BayerRggbSkyIsBlue) {
  Fixture fx;
  CameraRenderer r(fx.world, fx.rig.cam, camera_render_params(kSeed), 2);
  const Eigen::Isometry3d pose = camera_at(fx.world, fx.rig, 95.0);
  r.render(pose, 0.0, Exposure{.exposure_us = 600.0, .gain_db = 0.0}, 5, fx.bayer, {});
  const int w = fx.rig.cam.width_px;
  int sky_quads = 0, blue_wins = 0;
  for (int v = 0; v + 1 < fx.rig.cam.height_px; v += 2) {
    for (int u = 0; u + 1 < w; u += 2) {
      const Vec3 d = fx.ray(pose, u, v);
      if (d.z() < 0.2) continue;
      if (fx.world.raycast(pose.translation(), d, CameraRenderer::kMaxRange_m).surface != Surface::kNone) continue;
      const int red = fx.bayer[static_cast<std::size_t>(v) * w + u];
      const int blue = fx.bayer[static_cast<std::size_t>(v + 1) * w + u + 1];
      ++sky_quads;
      blue_wins += blue > red;
    }
  }
  ASSERT_GT(sky_quads, 1000);
  EXPECT_GE(blue_wins, 0.9 * sky_quads) << "B at (odd, odd) must exceed R at (even, even) in the sky";
}

TEST(CameraRender, TextureHasCornersBelowHorizon) {
  Fixture fx;
  CameraRenderer r(fx.world, fx.rig.cam, camera_render_params(kSeed), 2);
  Exposure e = fx.exposure;
  const Eigen::Isometry3d pose = camera_at(fx.world, fx.rig, 95.0);
  for (int i = 0; i < 4; ++i) {  // let the auto exposure settle
    r.render(pose, 0.0, e, 9 + i, fx.bayer, fx.mask);
    e = r.next_exposure(e);
  }
  const int w = fx.rig.cam.width_px, h = fx.rig.cam.height_px;
  cv::Mat raw(h, w, CV_8UC1, fx.bayer.data()), grey;
  cv::cvtColor(raw, grey, cv::COLOR_BayerBG2GRAY);
  cv::Mat roi(h, w, CV_8UC1, cv::Scalar(0));
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u) roi.at<std::uint8_t>(v, u) = below_horizon(fx.rig.cam, Eigen::Quaterniond(pose.linear()), u, v) ? 255 : 0;
  std::vector<cv::Point2f> corners;
  cv::goodFeaturesToTrack(grey, corners, 2000, 0.01, 7, roi);
  std::printf("%zu corners below the horizon (mean %.0f DN, exposure %.0f us)\n", corners.size(), r.last_mean_dn(),
              e.exposure_us);
  EXPECT_GE(corners.size(), 300u);
  EXPECT_GT(r.last_mean_dn(), 60.0);
  EXPECT_LT(r.last_mean_dn(), 160.0);
}

TEST(CameraRender, AutoExposureConvergesAndClamps) {
  Fixture fx;
  CameraRenderParams params = camera_render_params(kSeed);
  CameraRenderer r(fx.world, fx.rig.cam, params, 2);
  const Eigen::Isometry3d pose = camera_at(fx.world, fx.rig, 95.0);
  Exposure e{.exposure_us = 20.0, .gain_db = 0.0};  // far too dark
  for (int i = 0; i < 12; ++i) {
    r.render(pose, 0.0, e, 100 + i, fx.bayer, {});
    e = r.next_exposure(e);
    EXPECT_GE(e.exposure_us, 20.0);
    EXPECT_LE(e.exposure_us, params.exposure_max_us);
    EXPECT_GE(e.gain_db, 0.0);
    EXPECT_LE(e.gain_db, 12.0);
  }
  r.render(pose, 0.0, e, 200, fx.bayer, {});
  EXPECT_NEAR(r.last_mean_dn(), params.ae_target_dn, 15.0);
}

TEST(CameraRender, NoHeapAllocationPerFrame) {
  Fixture fx;
  CameraRenderer r(fx.world, fx.rig.cam, camera_render_params(kSeed), 2);
  const Eigen::Isometry3d pose = camera_at(fx.world, fx.rig, 150.0);
  r.render(pose, 1.0, fx.exposure, 1, fx.bayer, fx.mask);
  test::AllocationScope scope;
  r.render(pose, 1.1, fx.exposure, 2, fx.bayer, fx.mask);
  EXPECT_EQ(scope.allocations(), 0u);
}

}  // namespace
}  // namespace rivermap::sim
