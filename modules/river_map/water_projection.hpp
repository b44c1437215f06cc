// Camera <-> water plane geometry of the river map: the forward projection
// of a world point into the raw image (pinhole K with the CameraInfo's
// distortion), and the inverse of an undistorted pixel onto the plane
// z = water_z_m (tests, tools). Frames: world ENU, body FRD, camera optical
// (x right, y down, z forward). Pixel centres are at integer coordinates.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <limits>
#include <optional>

namespace rivermap::modules::river_map {

enum class Distortion { kNone, kRadTan, kEquidistant };

struct CameraModel {
  Eigen::Matrix3d k = Eigen::Matrix3d::Identity();  // [px] raw image
  Distortion distortion = Distortion::kNone;
  std::array<double, 5> d{};  // radtan k1 k2 p1 p2 k3; equidistant k1..k4
  int width_px = 0, height_px = 0;
  // Normalized points with x^2 + y^2 above this are out of view: the radtan
  // polynomial folds back far outside the image and would alias them in.
  double max_r2 = std::numeric_limits<double>::infinity();
};

// max_r2 for `cam`: kViewRadiusFactor^2 times the undistorted radius^2 of the image corners.
void set_view_limit(CameraModel& cam);

// world <- camera for one image.
struct CameraPose {
  Eigen::Matrix3d r_world_cam = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p_world_m = Eigen::Vector3d::Zero();  // optical centre
};

// Points closer than this along the optical axis are behind the camera.
inline constexpr double kMinDepth_m = 0.05;

// Pixel (u, v) of a point given in the camera frame; nullopt behind the
// camera. The pixel may lie outside the image.
std::optional<Eigen::Vector2d> project_camera_point(const CameraModel& cam, const Eigen::Vector3d& p_cam_m);

// The water-plane point seen by an (undistorted) pixel; nullopt when the ray
// does not go down to the plane (at or above the horizon).
std::optional<Eigen::Vector3d> pixel_on_water(const CameraModel& cam, const CameraPose& pose, double u_px, double v_px,
                                              double water_z_m);

}  // namespace rivermap::modules::river_map
