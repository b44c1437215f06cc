// Analytic checks of the simulated camera geometry and the canopy ground truth.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <numbers>

#include "tools/sim/camera_model.hpp"
#include "tools/sim/canopy_grid.hpp"
#include "tools/sim/world.hpp"

namespace rivermap::sim {
namespace {

constexpr double kPi = std::numbers::pi;

// Level flight heading east: body FRD x = east, y = south, z = down.
Eigen::Quaterniond level_east(double roll_rad = 0.0) {
  return Eigen::Quaterniond(Eigen::AngleAxisd(kPi, Eigen::Vector3d::UnitX())) *
         Eigen::Quaterniond(Eigen::AngleAxisd(roll_rad, Eigen::Vector3d::UnitX()));
}

TEST(CameraModel, IntrinsicsAreTheBumblebeeTwo) {
  const StereoRig rig = default_stereo_rig();
  EXPECT_EQ(rig.cam.width_px, 1024);
  EXPECT_EQ(rig.cam.height_px, 768);
  // 97 deg HFOV: the image edges (pixel edges at -0.5 and 1023.5) at +-48.5 deg.
  EXPECT_NEAR(2 * std::atan((rig.cam.width_px / 2.0) / rig.cam.fx_px), 97.0 * kPi / 180, 1e-12);
  EXPECT_NEAR((rig.t_body_right_m() - rig.t_body_left_m).norm(), 0.12, 1e-12);
  // The right camera sits to the right (body +y) of the left one.
  EXPECT_NEAR((rig.t_body_right_m() - rig.t_body_left_m).y(), 0.12, 1e-12);
}

TEST(CameraModel, PointProjectsIntoBothCamerasWithTheStereoDisparity) {
  const StereoRig rig = default_stereo_rig();
  const Eigen::Vector3d body(10, 20, 4);
  const Eigen::Quaterniond q = level_east();
  const Eigen::Isometry3d left = camera_in_world(body, q, rig, false);
  const Eigen::Isometry3d right = camera_in_world(body, q, rig, true);
  // 10 m along the left optical axis: pitched 8 deg down from east.
  const double depth_m = 10.0, pitch = kCameraPitchDown_rad;
  const Eigen::Vector3d axis(std::cos(pitch), 0, -std::sin(pitch));
  EXPECT_NEAR((left.linear() * Eigen::Vector3d::UnitZ() - axis).norm(), 0, 1e-12);
  const Eigen::Vector3d p = left.translation() + depth_m * axis;
  Eigen::Vector2d uv_l, uv_r;
  ASSERT_TRUE(project(rig.cam, left, p, uv_l));
  ASSERT_TRUE(project(rig.cam, right, p, uv_r));
  EXPECT_NEAR(uv_l.x(), rig.cam.cx_px, 1e-9);
  EXPECT_NEAR(uv_l.y(), rig.cam.cy_px, 1e-9);
  // Rectified pair: same row, disparity f * b / Z.
  EXPECT_NEAR(uv_r.y(), uv_l.y(), 1e-9);
  EXPECT_NEAR(uv_l.x() - uv_r.x(), rig.cam.fx_px * 0.12 / depth_m, 1e-9);
  // A point 2 m to the right (south) and 1 m below the axis point, by hand:
  // camera x = 2, y = 1 (down), z = 10.
  const Eigen::Vector3d right_vec = left.linear() * Eigen::Vector3d::UnitX();
  const Eigen::Vector3d down_vec = left.linear() * Eigen::Vector3d::UnitY();
  EXPECT_NEAR((right_vec - Eigen::Vector3d(0, -1, 0)).norm(), 0, 1e-12);
  ASSERT_TRUE(project(rig.cam, left, p + 2 * right_vec + 1 * down_vec, uv_l));
  EXPECT_NEAR(uv_l.x(), rig.cam.cx_px + rig.cam.fx_px * 0.2, 1e-9);
  EXPECT_NEAR(uv_l.y(), rig.cam.cy_px + rig.cam.fy_px * 0.1, 1e-9);
  // Behind the camera: no projection.
  EXPECT_FALSE(project(rig.cam, left, left.translation() - axis, uv_l));
  // The pixel ray inverts the projection.
  const Eigen::Vector3d ray = pixel_ray_camera(rig.cam, 100.0, 700.0);
  ASSERT_TRUE(project(rig.cam, Eigen::Isometry3d::Identity(), 7.0 * ray, uv_l));
  EXPECT_NEAR(uv_l.x(), 100.0, 1e-9);
  EXPECT_NEAR(uv_l.y(), 700.0, 1e-9);
}

TEST(CameraModel, HorizonOfALevelCameraPitchedDownIsAboveTheCentre) {
  const StereoRig rig = default_stereo_rig();
  const Eigen::Isometry3d left = camera_in_world(Eigen::Vector3d(0, 0, 4), level_east(), rig, false);
  Eigen::Vector3d line;
  ASSERT_TRUE(horizon_line(rig.cam, Eigen::Quaterniond(left.linear()), line));
  // tan(8 deg) * f above the principal point, level across the image.
  const double row = rig.cam.cy_px - rig.cam.fy_px * std::tan(kCameraPitchDown_rad);
  EXPECT_NEAR(horizon_row_at(line, 0.0), row, 1e-9);
  EXPECT_NEAR(horizon_row_at(line, 1023.0), row, 1e-9);
  // A point on the water 1 km ahead projects just below it, a point 1 m above the water 1 km ahead just above...
  Eigen::Vector2d uv;
  ASSERT_TRUE(project(rig.cam, left, Eigen::Vector3d(1000, 0, 0), uv));
  EXPECT_GT(uv.y(), row);
  ASSERT_TRUE(project(rig.cam, left, Eigen::Vector3d(1000, 0, 5), uv));
  EXPECT_LT(uv.y(), row);
  EXPECT_TRUE(below_horizon(rig.cam, Eigen::Quaterniond(left.linear()), 512, 767));
  EXPECT_FALSE(below_horizon(rig.cam, Eigen::Quaterniond(left.linear()), 512, 0));
}

TEST(CameraModel, HorizonTiltsWithRollAndHoldsFarHorizontalPoints) {
  StereoRig rig = default_stereo_rig();
  for (double roll_deg : {-20.0, -5.0, 10.0, 25.0}) {
    const double roll = roll_deg * kPi / 180;
    const Eigen::Isometry3d left = camera_in_world(Eigen::Vector3d(0, 0, 4), level_east(roll), rig, false);
    Eigen::Vector3d line;
    ASSERT_TRUE(horizon_line(rig.cam, Eigen::Quaterniond(left.linear()), line));
    // Points on the horizontal plane at the camera height, 1e6 m away in
    // every visible direction, lie on the line.
    int seen = 0;
    for (double az = -40; az <= 40; az += 10) {
      const double a = az * kPi / 180;
      const Eigen::Vector3d far = left.translation() + 1e6 * Eigen::Vector3d(std::cos(a), std::sin(a), 0);
      Eigen::Vector2d uv;
      if (!project(rig.cam, left, far, uv)) continue;
      ++seen;
      EXPECT_NEAR(uv.y(), horizon_row_at(line, uv.x()), 1e-3) << "roll " << roll_deg << " az " << az;
    }
    EXPECT_GE(seen, 7);
  }
  // Without the camera's pitch, pure roll: the line passes through the
  // principal point with slope -tan(roll) (right wing down raises the
  // horizon's right end in the image).
  Eigen::Matrix3d r_body_cam;
  r_body_cam << 0, 0, 1, 1, 0, 0, 0, 1, 0;
  rig.q_body_cam = Eigen::Quaterniond(r_body_cam);
  const double roll = 15.0 * kPi / 180;
  const Eigen::Isometry3d left = camera_in_world(Eigen::Vector3d(0, 0, 4), level_east(roll), rig, false);
  Eigen::Vector3d line;
  ASSERT_TRUE(horizon_line(rig.cam, Eigen::Quaterniond(left.linear()), line));
  EXPECT_NEAR(horizon_row_at(line, rig.cam.cx_px), rig.cam.cy_px, 1e-9);
  EXPECT_NEAR(horizon_row_at(line, rig.cam.cx_px + 100) - horizon_row_at(line, rig.cam.cx_px), -100 * std::tan(roll),
              1e-9);
}

TEST(CanopyGrid, AgreesWithVerticalRaysThroughTheWorld) {
  const World world(WorldParams{.length_m = 300.0, .seed = 5});
  msg::GtCanopyGrid g;
  ASSERT_TRUE(make_canopy_grid(world, kCanopyGridResolution_m, g).is_ok());
  const std::size_t w = g.width_cells(), h = g.height_cells();
  ASSERT_EQ(g.canopy_top_m().size(), w * h);
  // The grid covers the river end to end.
  EXPECT_LE(g.origin_east_m(), 0.0);
  EXPECT_GE(g.origin_east_m() + w * g.resolution_m(), 300.0);
  int checked = 0, exact = 0, missed = 0, closed_over_water = 0, canopy_ok = 0;
  for (std::size_t j = 0; j < h; j += 3) {
    for (std::size_t i = 0; i < w; i += 3) {
      const double e = g.origin_east_m() + (i + 0.5) * g.resolution_m();
      const double n = g.origin_north_m() + (j + 0.5) * g.resolution_m();
      const std::size_t k = j * w + i;
      EXPECT_NEAR(g.ground_m()[k], world.terrain_height_m(e, n), 1e-5);
      const Hit up = world.raycast(Eigen::Vector3d(e, n, g.ground_m()[k] + 1e-3), Eigen::Vector3d::UnitZ(), 100.0);
      const float clear = g.clearance_m()[k];
      if (up.surface == Surface::kNone) continue;
      ++checked;
      const double z_hit = g.ground_m()[k] + 1e-3 + up.range_m;
      // Never misses an object seen from below; equal unless a thin capsule
      // marked the cell from off its centre (lower is then allowed).
      if (std::isnan(clear) || clear > z_hit + 1e-3) {
        ++missed;
      } else if (std::fabs(clear - z_hit) < 1e-3) {
        ++exact;
      }
      if (world.over_water(e, n) && world.canopy_closed(e) && z_hit > 9.9) ++closed_over_water;
      // Seen from above, the first surface is at most the canopy top.
      const Hit down = world.raycast(Eigen::Vector3d(e, n, 80.0), -Eigen::Vector3d::UnitZ(), 80.0);
      if (down.surface == Surface::kObject && !std::isnan(g.canopy_top_m()[k]) &&
          std::fabs((80.0 - down.range_m) - g.canopy_top_m()[k]) < 1e-3) {
        ++canopy_ok;
      }
    }
  }
  std::printf("checked %d exact %d missed %d closed %d canopy_ok %d\n", checked, exact, missed, closed_over_water, canopy_ok);
  EXPECT_GT(checked, 500);
  EXPECT_EQ(missed, 0);
  EXPECT_GE(exact, checked * 98 / 100);
  EXPECT_GT(closed_over_water, 20);  // crowns close over the river 10-20 m up
  EXPECT_GE(canopy_ok, checked * 90 / 100);
}

}  // namespace
}  // namespace rivermap::sim
