// Synthetic laser scans for the local map tests and benchmark: a Hokuyo-like
// fan of 1081 beams over 270 deg in a plane that rolls about the x axis (the
// spinning laser), cast analytically against a river world: water at z = -3 m
// (water returns), banks at y = +-15 m, vertical trunks.
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <limits>
#include <vector>

#include "modules/velocity_limits/local_map.hpp"

namespace rivermap::velocity_limits::test {

inline constexpr int kBeams = 1081;
inline constexpr double kFovRad = 1.5 * M_PI;
inline constexpr double kLaserRangeM = 30.0;

struct Trunk {
  double x, y, radius;
};

struct World {
  double water_z = -3.0;
  double bank_y = 15.0;
  std::vector<Trunk> trunks;
  World() {
    for (int i = 0; i < 200; ++i) trunks.push_back({-50.0 + 5.0 * i, (i % 2 ? 1 : -1) * (9.0 + (i % 5)), 0.15 + 0.05 * (i % 4)});
  }
  // Range along dir from o and the kind of point it gives.
  double cast(const Eigen::Vector3d& o, const Eigen::Vector3d& d, PointKind& kind) const {
    double best = kLaserRangeM;
    kind = PointKind::kNoReturn;
    if (d.z() < 0) {
      const double t = (water_z - o.z()) / d.z();
      if (t < best) best = t, kind = PointKind::kWater;
    }
    if (std::abs(d.y()) > 1e-9) {
      for (double y : {bank_y, -bank_y}) {
        const double t = (y - o.y()) / d.y();
        if (t > 0 && t < best) best = t, kind = PointKind::kReturn;
      }
    }
    const double a = d.x() * d.x() + d.y() * d.y();
    for (const Trunk& tr : trunks) {
      if (std::abs(tr.x - o.x()) > kLaserRangeM) continue;
      const double ox = o.x() - tr.x;
      const double oy = o.y() - tr.y;
      const double b = 2 * (ox * d.x() + oy * d.y());
      const double c = ox * ox + oy * oy - tr.radius * tr.radius;
      const double disc = b * b - 4 * a * c;
      if (a < 1e-12 || disc < 0) continue;
      const double t = (-b - std::sqrt(disc)) / (2 * a);
      if (t > 0 && t < best) best = t, kind = PointKind::kReturn;
    }
    return best;
  }
};

// One scan from origin with the scan plane rolled by roll_rad about x.
inline void make_scan(const World& w, const Eigen::Vector3d& o, double roll_rad, std::vector<MapPoint>& out) {
  out.clear();
  const double cr = std::cos(roll_rad);
  const double sr = std::sin(roll_rad);
  for (int i = 0; i < kBeams; ++i) {
    const double ang = -kFovRad / 2 + kFovRad * i / (kBeams - 1);
    // In-plane direction: the fan in the laser's x-y plane, rolled about x.
    const Eigen::Vector3d d(std::cos(ang), std::sin(ang) * cr, std::sin(ang) * sr);
    PointKind kind;
    const double r = w.cast(o, d, kind);
    const Eigen::Vector3d p = o + r * d;
    out.push_back({static_cast<float>(p.x()), static_cast<float>(p.y()), static_cast<float>(p.z()), kind});
  }
}

}  // namespace rivermap::velocity_limits::test
