// A textured 3D scene rendered into an ideal rectified stereo pair, for
// known-answer tests: a box of planes (floor, back wall, two side walls,
// ceiling) covered with random-dot value noise fixed to the surfaces, ray cast
// per pixel. The camera pose is world <- left camera (optical frame).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "modules/stereo_vo/stereo_odometry.hpp"

namespace rivermap::vo::test {

inline vo::Intrinsics sim_like_camera(int w = 1024, int h = 768) {
  vo::Intrinsics k;
  k.width_px = w, k.height_px = h;
  k.fx_px = k.fy_px = 0.5 * w / std::tan(0.5 * 97.0 * 3.14159265358979 / 180.0);
  k.cx_px = 0.5 * w - 0.5, k.cy_px = 0.5 * h - 0.5;
  k.baseline_m = 0.12;
  return k;
}

inline double lattice(std::int64_t i, std::int64_t j, std::uint64_t salt) {
  std::uint64_t z = static_cast<std::uint64_t>(i) * 0x9E3779B97F4A7C15ull ^ static_cast<std::uint64_t>(j) * 0xC2B2AE3D27D4EB4Full ^ salt;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return static_cast<double>((z ^ (z >> 31)) >> 11) * (1.0 / 9007199254740992.0);
}

// Value noise: random dots on a lattice of `cell` m, bilinear between them.
inline double noise(double a, double b, double cell, std::uint64_t salt) {
  const double x = a / cell, y = b / cell;
  const double fx = std::floor(x), fy = std::floor(y);
  const auto i = static_cast<std::int64_t>(fx), j = static_cast<std::int64_t>(fy);
  const double tx = x - fx, ty = y - fy;
  const double v00 = lattice(i, j, salt), v10 = lattice(i + 1, j, salt), v01 = lattice(i, j + 1, salt),
               v11 = lattice(i + 1, j + 1, salt);
  return (v00 * (1 - tx) + v10 * tx) * (1 - ty) + (v01 * (1 - tx) + v11 * tx) * ty;
}

inline double texture(double a, double b, std::uint64_t salt) {
  return 0.55 * noise(a, b, 0.04, salt) + 0.3 * noise(a, b, 0.15, salt + 1) + 0.15 * noise(a, b, 0.6, salt + 2);
}

struct Scene {
  double half_width_m = 6.0, floor_y_m = 2.5, ceiling_y_m = -4.0, back_z_m = 18.0, front_z_m = -30.0;

  // Grey value seen along a ray (world frame).
  double shade(const Eigen::Vector3d& o, const Eigen::Vector3d& d) const {
    double best = 1e30;
    double value = 0.0;
    const auto hit = [&](double t, double a, double b, std::uint64_t salt) {
      if (t > 1e-6 && t < best) best = t, value = texture(a, b, salt);
    };
    if (d.y() > 1e-12) {
      const double t = (floor_y_m - o.y()) / d.y();
      const Eigen::Vector3d p = o + t * d;
      hit(t, p.x(), p.z(), 11);
    }
    if (d.y() < -1e-12) {
      const double t = (ceiling_y_m - o.y()) / d.y();
      const Eigen::Vector3d p = o + t * d;
      hit(t, p.x(), p.z(), 23);
    }
    if (d.z() > 1e-12) {
      const double t = (back_z_m - o.z()) / d.z();
      const Eigen::Vector3d p = o + t * d;
      hit(t, p.x(), p.y(), 37);
    }
    if (d.z() < -1e-12) {
      const double t = (front_z_m - o.z()) / d.z();
      const Eigen::Vector3d p = o + t * d;
      hit(t, p.x(), p.y(), 41);
    }
    if (d.x() > 1e-12) {
      const double t = (half_width_m - o.x()) / d.x();
      const Eigen::Vector3d p = o + t * d;
      hit(t, p.z(), p.y(), 53);
    }
    if (d.x() < -1e-12) {
      const double t = (-half_width_m - o.x()) / d.x();
      const Eigen::Vector3d p = o + t * d;
      hit(t, p.z(), p.y(), 67);
    }
    return value;
  }

  // Renders the pair seen from world <- left camera; 2x2 supersampled.
  void render(const vo::Intrinsics& k, const vo::Rigid& world_left, std::uint8_t* left, std::uint8_t* right) const {
    for (int side = 0; side < 2; ++side) {
      std::uint8_t* out = side == 0 ? left : right;
      const Eigen::Vector3d o = world_left * Eigen::Vector3d(side == 0 ? 0.0 : k.baseline_m, 0, 0);
      for (int v = 0; v < k.height_px; ++v) {
        for (int u = 0; u < k.width_px; ++u) {
          double s = 0;
          for (int sy = 0; sy < 2; ++sy) {
            for (int sx = 0; sx < 2; ++sx) {
              const Eigen::Vector3d ray((u - 0.25 + 0.5 * sx - k.cx_px) / k.fx_px, (v - 0.25 + 0.5 * sy - k.cy_px) / k.fy_px, 1.0);
              s += shade(o, world_left.r * ray);
            }
          }
          out[static_cast<std::size_t>(v) * static_cast<std::size_t>(k.width_px) + static_cast<std::size_t>(u)] =
              static_cast<std::uint8_t>(std::clamp(20.0 + 215.0 * s / 4.0, 0.0, 255.0));
        }
      }
    }
  }
};

// world <- camera for a camera at p looking along +z rotated by (yaw about y, pitch about x).
inline vo::Rigid camera_pose(const Eigen::Vector3d& p, double yaw_rad, double pitch_rad = 0, double roll_rad = 0) {
  vo::Rigid t;
  t.r = (Eigen::AngleAxisd(yaw_rad, Eigen::Vector3d::UnitY()) * Eigen::AngleAxisd(pitch_rad, Eigen::Vector3d::UnitX()) *
         Eigen::AngleAxisd(roll_rad, Eigen::Vector3d::UnitZ()))
            .toRotationMatrix();
  t.t = p;
  return t;
}

}  // namespace rivermap::vo::test
