#include "tools/sim/canopy_grid.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

namespace rivermap::sim {

namespace {
constexpr float kNaNf = std::numeric_limits<float>::quiet_NaN();
constexpr double kMargin_m = 5.0;  // grid border beyond the outermost primitive

bool is_vegetation(msg::ObstacleKind k) {
  return k == msg::OBSTACLE_CANOPY || k == msg::OBSTACLE_TRUNK || k == msg::OBSTACLE_BRANCH ||
         k == msg::OBSTACLE_VINE;
}

class GridWriter {
 public:
  GridWriter(msg::GtCanopyGrid& g) : g_(g) {}
  // Records an object column [bottom_z, top_z] over cell (ix, iy).
  void column(long ix, long iy, double bottom_z, double top_z, bool vegetation) {
    if (ix < 0 || iy < 0 || ix >= static_cast<long>(g_.width_cells()) || iy >= static_cast<long>(g_.height_cells())) {
      return;
    }
    const std::size_t i = static_cast<std::size_t>(iy) * g_.width_cells() + static_cast<std::size_t>(ix);
    const double ground = g_.ground_m()[i];
    if (top_z <= ground) return;  // buried (a trunk's foot)
    const float low = static_cast<float>(std::max(bottom_z, ground));
    float& clear = g_.clearance_m()[i];
    if (std::isnan(clear) || low < clear) clear = low;
    if (vegetation) {
      float& top = g_.canopy_top_m()[i];
      if (std::isnan(top) || top_z > top) top = static_cast<float>(top_z);
    }
  }
  long ix(double east_m) const { return static_cast<long>(std::floor((east_m - g_.origin_east_m()) / g_.resolution_m())); }
  long iy(double north_m) const {
    return static_cast<long>(std::floor((north_m - g_.origin_north_m()) / g_.resolution_m()));
  }
  double cx(long ix) const { return g_.origin_east_m() + (static_cast<double>(ix) + 0.5) * g_.resolution_m(); }
  double cy(long iy) const { return g_.origin_north_m() + (static_cast<double>(iy) + 0.5) * g_.resolution_m(); }

  // A sphere: exact column extent over every cell whose centre it covers,
  // and the cell holding its centre (for spheres smaller than a cell).
  void sphere(const Vec3& c, double r, bool vegetation) {
    for (long y = iy(c.y() - r); y <= iy(c.y() + r); ++y) {
      for (long x = ix(c.x() - r); x <= ix(c.x() + r); ++x) {
        const double d2 = (cx(x) - c.x()) * (cx(x) - c.x()) + (cy(y) - c.y()) * (cy(y) - c.y());
        if (d2 > r * r) continue;
        const double h = std::sqrt(r * r - d2);
        column(x, y, c.z() - h, c.z() + h, vegetation);
      }
    }
    column(ix(c.x()), iy(c.y()), c.z() - r, c.z() + r, vegetation);
  }

 private:
  msg::GtCanopyGrid& g_;
};
}  // namespace

Status make_canopy_grid(const World& world, double resolution_m, msg::GtCanopyGrid& out) {
  if (!(resolution_m > 0)) return Status(ErrorCode::kInvalidArgument, "canopy grid resolution must be > 0");
  double x0 = -kMargin_m, x1 = world.length_m() + kMargin_m;
  double y0 = std::numeric_limits<double>::infinity(), y1 = -y0;
  for (double x = x0; x <= x1; x += resolution_m) {
    const Vec3 l = world.at_lateral(x, -world.width_m(x) / 2, 0), r = world.at_lateral(x, world.width_m(x) / 2, 0);
    y0 = std::min({y0, l.y(), r.y()});
    y1 = std::max({y1, l.y(), r.y()});
  }
  for (const Primitive& p : world.primitives()) {
    const double r = p.radius_m;
    x0 = std::min({x0, p.p0.x() - r, p.p1.x() - r});
    x1 = std::max({x1, p.p0.x() + r, p.p1.x() + r});
    y0 = std::min({y0, p.p0.y() - r, p.p1.y() - r});
    y1 = std::max({y1, p.p0.y() + r, p.p1.y() + r});
  }
  x0 = std::floor((x0 - kMargin_m) / resolution_m) * resolution_m;
  y0 = std::floor((y0 - kMargin_m) / resolution_m) * resolution_m;
  const auto w = static_cast<std::size_t>(std::ceil((x1 + kMargin_m - x0) / resolution_m));
  const auto h = static_cast<std::size_t>(std::ceil((y1 + kMargin_m - y0) / resolution_m));
  if (w * h > msg::GT_CANOPY_MAX_CELLS) {
    return Status(ErrorCode::kCapacity, "canopy grid of " + std::to_string(w) + "x" + std::to_string(h) +
                                            " cells exceeds GT_CANOPY_MAX_CELLS");
  }
  out.origin_east_m(x0);
  out.origin_north_m(y0);
  out.resolution_m(static_cast<float>(resolution_m));
  out.width_cells(static_cast<std::uint32_t>(w));
  out.height_cells(static_cast<std::uint32_t>(h));
  out.ground_m().assign(w * h, 0.0f);
  out.canopy_top_m().assign(w * h, kNaNf);
  out.clearance_m().assign(w * h, kNaNf);
  for (std::size_t j = 0; j < h; ++j) {
    for (std::size_t i = 0; i < w; ++i) {
      const double e = x0 + (static_cast<double>(i) + 0.5) * resolution_m;
      const double n = y0 + (static_cast<double>(j) + 0.5) * resolution_m;
      out.ground_m()[j * w + i] = static_cast<float>(world.terrain_height_m(e, n));
    }
  }
  GridWriter g(out);
  for (const Primitive& p : world.primitives()) {
    const bool veg = is_vegetation(p.kind);
    switch (p.kind) {
      case msg::OBSTACLE_CANOPY: g.sphere(p.p0, p.radius_m, veg); break;
      case msg::OBSTACLE_BRIDGE:
      case msg::OBSTACLE_PIER:
      case msg::OBSTACLE_BOAT: {
        const Vec3 c = 0.5 * (p.p0 + p.p1);
        for (long y = g.iy(p.p0.y()); y <= g.iy(p.p1.y()); ++y) {
          for (long x = g.ix(p.p0.x()); x <= g.ix(p.p1.x()); ++x) {
            const bool inside = g.cx(x) >= p.p0.x() && g.cx(x) <= p.p1.x() && g.cy(y) >= p.p0.y() &&
                                g.cy(y) <= p.p1.y();
            if (inside || (x == g.ix(c.x()) && y == g.iy(c.y()))) g.column(x, y, p.p0.z(), p.p1.z(), veg);
          }
        }
        break;
      }
      default: {
        // Capsule: spheres along the segment, spaced a quarter cell, so that
        // a 2 cm branch marks every cell it crosses.
        const double len = (p.p1 - p.p0).norm();
        const int n = std::max(1, static_cast<int>(std::ceil(len / (0.25 * resolution_m))));
        for (int k = 0; k <= n; ++k) g.sphere(p.p0 + (p.p1 - p.p0) * (static_cast<double>(k) / n), p.radius_m, veg);
        break;
      }
    }
  }
  return Status();
}

}  // namespace rivermap::sim
