// A synthetic river scene for the canopy tests, ray cast like the laser:
// water at z = 0, a flat canopy plane at 12 m, one branch (a thin box) at
// 4 m. Each beam returns its first hit, so occlusion is physical.
#pragma once

#include <array>
#include <cmath>
#include <limits>
#include <numbers>
#include <vector>

#include "modules/canopy_map/canopy_grid.hpp"

namespace rivermap::canopy::test {

struct Box {
  std::array<double, 3> lo, hi;
};

struct Scene {
  double water_z_m = 0.0;
  double canopy_z_m = 12.0;
  double canopy_half_extent_m = 25.0;       // the plane covers +- this in east and north
  Box branch{{5.0, -3.0, 4.0}, {5.5, 3.0, 4.1}};
  double max_range_m = 30.0;
  double step_deg = 2.0;                     // beam spacing in azimuth and elevation
  double min_elevation_deg = -60.0, max_elevation_deg = 80.0;
};

// Distance along unit d from o to the box, or +inf (slab test).
inline double hit_box(const std::array<double, 3>& o, const std::array<double, 3>& d, const Box& b) {
  double t0 = 0.0, t1 = std::numeric_limits<double>::infinity();
  for (int a = 0; a < 3; ++a) {
    if (std::abs(d[a]) < 1e-12) {
      if (o[a] < b.lo[a] || o[a] > b.hi[a]) return std::numeric_limits<double>::infinity();
      continue;
    }
    double ta = (b.lo[a] - o[a]) / d[a], tb = (b.hi[a] - o[a]) / d[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
    if (t0 > t1) return std::numeric_limits<double>::infinity();
  }
  return t0;
}

// One sweep of beams from o: returns, water returns and no-return beams (at max range).
inline std::vector<GridPoint> sweep(const Scene& s, const std::array<double, 3>& o, bool with_branch = true) {
  std::vector<GridPoint> out;
  const double inf = std::numeric_limits<double>::infinity();
  for (double el = s.min_elevation_deg; el <= s.max_elevation_deg + 1e-9; el += s.step_deg) {
    for (double az = 0.0; az < 360.0 - 1e-9; az += s.step_deg) {
      const double e = el * std::numbers::pi / 180.0, a = az * std::numbers::pi / 180.0;
      const std::array<double, 3> d{std::cos(e) * std::cos(a), std::cos(e) * std::sin(a), std::sin(e)};
      double t = inf;
      PointKind kind = PointKind::kNoReturn;
      if (d[2] < 0) {
        t = (s.water_z_m - o[2]) / d[2];
        kind = PointKind::kWater;
      }
      if (d[2] > 0) {
        const double tc = (s.canopy_z_m - o[2]) / d[2];
        const double x = o[0] + tc * d[0], y = o[1] + tc * d[1];
        if (std::abs(x) <= s.canopy_half_extent_m && std::abs(y) <= s.canopy_half_extent_m && tc < t) {
          t = tc;
          kind = PointKind::kReturn;
        }
      }
      if (with_branch) {
        const double tb = hit_box(o, d, s.branch);
        if (tb < t) t = tb, kind = PointKind::kReturn;
      }
      if (t > s.max_range_m) t = s.max_range_m, kind = PointKind::kNoReturn;
      out.push_back({static_cast<float>(o[0] + t * d[0]), static_cast<float>(o[1] + t * d[1]),
                     static_cast<float>(o[2] + t * d[2]), kind});
    }
  }
  return out;
}

}  // namespace rivermap::canopy::test
