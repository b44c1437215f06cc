#include "modules/river_map/water_projection.hpp"

#include <algorithm>
#include <cmath>

namespace rivermap::modules::river_map {

namespace {
constexpr double kViewRadiusFactor = 2.0;   // generous: barrel distortion pulls the corners in
constexpr double kMinRayDown = 1e-9;        // a ray this close to horizontal never meets the plane
}  // namespace

void set_view_limit(CameraModel& cam) {
  const Eigen::Matrix3d k_inv = cam.k.inverse();
  double r2 = 0.0;
  for (int c = 0; c < 4; ++c) {
    const double u = (c & 1) ? cam.width_px - 0.5 : -0.5, v = (c & 2) ? cam.height_px - 0.5 : -0.5;
    const Eigen::Vector3d x = k_inv * Eigen::Vector3d(u, v, 1.0);
    r2 = std::max(r2, (x.x() * x.x() + x.y() * x.y()) / (x.z() * x.z()));
  }
  cam.max_r2 = kViewRadiusFactor * kViewRadiusFactor * r2;
}

std::optional<Eigen::Vector2d> project_camera_point(const CameraModel& cam, const Eigen::Vector3d& p_cam_m) {
  if (p_cam_m.z() < kMinDepth_m) return std::nullopt;
  double x = p_cam_m.x() / p_cam_m.z(), y = p_cam_m.y() / p_cam_m.z();
  const double r2 = x * x + y * y;
  if (r2 > cam.max_r2) return std::nullopt;
  const std::array<double, 5>& d = cam.d;
  if (cam.distortion == Distortion::kRadTan) {
    const double radial = 1.0 + r2 * (d[0] + r2 * (d[1] + r2 * d[4]));
    const double xd = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x);
    const double yd = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y;
    x = xd, y = yd;
  } else if (cam.distortion == Distortion::kEquidistant) {
    const double r = std::sqrt(r2);
    if (r > 0.0) {
      const double th = std::atan(r), t2 = th * th;
      const double thd = th * (1.0 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3]))));
      x *= thd / r, y *= thd / r;
    }
  }
  const Eigen::Vector3d h = cam.k * Eigen::Vector3d(x, y, 1.0);
  return Eigen::Vector2d(h.x() / h.z(), h.y() / h.z());
}

std::optional<Eigen::Vector3d> pixel_on_water(const CameraModel& cam, const CameraPose& pose, double u_px, double v_px,
                                              double water_z_m) {
  const Eigen::Vector3d dir = pose.r_world_cam * (cam.k.inverse() * Eigen::Vector3d(u_px, v_px, 1.0));
  if (dir.z() > -kMinRayDown) return std::nullopt;
  const double s = (water_z_m - pose.p_world_m.z()) / dir.z();
  if (s <= 0.0) return std::nullopt;  // camera under the plane
  return Eigen::Vector3d(pose.p_world_m + s * dir);
}

}  // namespace rivermap::modules::river_map
