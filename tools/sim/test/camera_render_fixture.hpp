// The camera renderer tests' scene: a 300 m river and the default stereo rig,
// seen from 4 m above the centerline.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "tools/sim/camera_render.hpp"

namespace rivermap::sim::render_test {

inline constexpr std::uint64_t kSeed = 7;
inline constexpr double kHeight_m = 4.0;
inline constexpr int kSampleStride_px = 16;

// Camera 4 m above the centerline at x, looking downstream.
inline Eigen::Isometry3d camera_at(const World& w, const StereoRig& rig, double x, bool right = false) {
  const double yaw = std::atan(w.centerline_dy(x));
  Eigen::Matrix3d r_world_body;  // columns: forward, right, down (FRD) in ENU
  r_world_body.col(0) = Vec3(std::cos(yaw), std::sin(yaw), 0);
  r_world_body.col(1) = Vec3(std::sin(yaw), -std::cos(yaw), 0);
  r_world_body.col(2) = Vec3(0, 0, -1);
  return camera_in_world(Vec3(x, w.centerline_y(x), kHeight_m), Eigen::Quaterniond(r_world_body), rig, right);
}

struct Fixture {
  World world{WorldParams{.length_m = 300.0, .seed = kSeed}};
  StereoRig rig = default_stereo_rig();
  std::size_t n = static_cast<std::size_t>(rig.cam.width_px) * rig.cam.height_px;
  std::vector<std::uint8_t> bayer = std::vector<std::uint8_t>(n), mask = std::vector<std::uint8_t>(n);
  Exposure exposure{.exposure_us = 2000.0, .gain_db = 0.0};
  Vec3 ray(const Eigen::Isometry3d& pose, int u, int v) const {
    return pose.linear() * pixel_ray_camera(rig.cam, u, v);
  }
};

}  // namespace rivermap::sim::render_test
