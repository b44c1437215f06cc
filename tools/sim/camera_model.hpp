// Geometry of the simulated stereo camera (Bumblebee2-class): an ideal
// pinhole pair, already rectified (no distortion), left and right optical
// frames parallel, the right camera baseline_m along the left camera's +x.
// Header-only; tested analytically (projection into both cameras, horizon).
//
// Frames: optical x right, y down, z forward. Body FRD. World ENU.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>
#include <numbers>

namespace rivermap::sim {

struct PinholeCamera {
  int width_px = 1024;
  int height_px = 768;
  double fx_px = 0, fy_px = 0, cx_px = 0, cy_px = 0;
};

// Square pixels, principal point at the image centre, the given horizontal FOV.
inline PinholeCamera pinhole_from_hfov(int width_px, int height_px, double hfov_rad) {
  PinholeCamera c;
  c.width_px = width_px;
  c.height_px = height_px;
  c.fx_px = 0.5 * width_px / std::tan(0.5 * hfov_rad);
  c.fy_px = c.fx_px;
  c.cx_px = 0.5 * width_px - 0.5;  // pixel centres at integer coordinates
  c.cy_px = 0.5 * height_px - 0.5;
  return c;
}

struct StereoRig {
  PinholeCamera cam;
  double baseline_m = 0.12;
  Eigen::Vector3d t_body_left_m;   // [m] left optical centre in FRAME_BODY_FRD
  Eigen::Quaterniond q_body_cam;   // body <- optical (both cameras)
  double rate_hz = 15.0;           // [Hz] shutter rate of the hardware trigger
  double exposure_max_us = 8000;   // [us] auto-exposure ceiling

  Eigen::Vector3d t_body_right_m() const { return t_body_left_m + q_body_cam * Eigen::Vector3d(baseline_m, 0, 0); }
};

// The simulated rig: 1024x768, 97 deg HFOV, 12 cm baseline, looking forward
// and pitched 8 deg down, 20 cm ahead of and 5 cm above the body origin.
inline constexpr double kCameraPitchDown_rad = 8.0 * std::numbers::pi / 180.0;
inline StereoRig default_stereo_rig() {
  StereoRig r;
  r.cam = pinhole_from_hfov(1024, 768, 97.0 * std::numbers::pi / 180.0);
  r.baseline_m = 0.12;
  // Optical axes in body FRD: x_cam = body y, y_cam = body z, z_cam = body x;
  // then pitch down about the body y (= camera x) axis.
  Eigen::Matrix3d r_body_cam;
  r_body_cam << 0, 0, 1,  //
      1, 0, 0,            //
      0, 1, 0;
  const Eigen::Matrix3d pitch = Eigen::AngleAxisd(-kCameraPitchDown_rad, Eigen::Vector3d::UnitY()).toRotationMatrix();
  r.q_body_cam = Eigen::Quaterniond(pitch * r_body_cam);
  r.t_body_left_m = Eigen::Vector3d(0.20, -0.06, -0.05);
  return r;
}

// world <- camera, for the body pose (world <- body).
inline Eigen::Isometry3d camera_in_world(const Eigen::Vector3d& p_world_body, const Eigen::Quaterniond& q_world_body,
                                         const StereoRig& rig, bool right) {
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear() = (q_world_body * rig.q_body_cam).toRotationMatrix();
  t.translation() = p_world_body + q_world_body * (right ? rig.t_body_right_m() : rig.t_body_left_m);
  return t;
}

// Projects a world point; false when it is behind the camera (z <= 1 mm).
// The pixel may fall outside the image; the caller checks.
inline bool project(const PinholeCamera& c, const Eigen::Isometry3d& world_cam, const Eigen::Vector3d& p_world,
                    Eigen::Vector2d& uv_px) {
  const Eigen::Vector3d pc = world_cam.inverse() * p_world;
  if (pc.z() <= 1e-3) return false;
  uv_px = Eigen::Vector2d(c.fx_px * pc.x() / pc.z() + c.cx_px, c.fy_px * pc.y() / pc.z() + c.cy_px);
  return true;
}

// Unit ray through pixel (u, v) in the camera frame.
inline Eigen::Vector3d pixel_ray_camera(const PinholeCamera& c, double u_px, double v_px) {
  return Eigen::Vector3d((u_px - c.cx_px) / c.fx_px, (v_px - c.cy_px) / c.fy_px, 1.0).normalized();
}

// The horizon: the vanishing line of the horizontal (water) plane, as the
// line l with l . (u, v, 1) = 0. It is K^-T n, with n the world up axis in
// the camera frame. Returns false when the line is (near) vertical in the
// image (camera rolled 90 deg), where no row is defined.
inline bool horizon_line(const PinholeCamera& c, const Eigen::Quaterniond& q_world_cam, Eigen::Vector3d& line) {
  const Eigen::Vector3d n = q_world_cam.conjugate() * Eigen::Vector3d::UnitZ();
  Eigen::Matrix3d k;
  k << c.fx_px, 0, c.cx_px, 0, c.fy_px, c.cy_px, 0, 0, 1;
  line = k.inverse().transpose() * n;
  return std::fabs(line.y()) > 1e-9 * line.norm();
}

// Row of the horizon line at column u.
inline double horizon_row_at(const Eigen::Vector3d& line, double u_px) { return -(line.x() * u_px + line.z()) / line.y(); }

// Whether pixel (u, v) lies below the horizon (sees the ground side).
inline bool below_horizon(const PinholeCamera& c, const Eigen::Quaterniond& q_world_cam, double u_px, double v_px) {
  const Eigen::Vector3d d_world = q_world_cam * pixel_ray_camera(c, u_px, v_px);
  return d_world.z() < 0.0;
}

}  // namespace rivermap::sim
