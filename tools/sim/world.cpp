#include "tools/sim/world.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

#include "tools/sim/rng.hpp"

namespace rivermap::sim {

namespace {
constexpr double kTwoPi = 2.0 * std::numbers::pi;
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kBankSlope = 0.8;           // [1] rise per metre from the water's edge
constexpr double kTerrainStep_m = 0.25;      // ray-march step over the terrain
constexpr int kBisections = 12;              // refines a terrain hit to < 0.1 mm
constexpr double kTreeSpacingMin_m = 5.0;
constexpr double kTreeSpacingMax_m = 11.0;
constexpr double kPathClearance_m = 2.0;     // thin obstacles end this far from the centerline
constexpr double kBridgeHalfLength_m = 4.0;
constexpr double kBridgeDeckBottom_m = 8.0;
constexpr double kGpsBridgeShadow_m = 12.0;
constexpr double kCanopyBottomMin_m = 10.0;  // crowns over the river: underside 10-20 m up
constexpr double kCanopyBottomMax_m = 20.0;

double ray_sphere(const Vec3& o, const Vec3& d, const Vec3& c, double r, Vec3& n) {
  const Vec3 oc = o - c;
  const double b = oc.dot(d);
  const double q = oc.squaredNorm() - r * r;
  const double disc = b * b - q;
  if (disc < 0) return kInf;
  const double s = std::sqrt(disc);
  double t = -b - s;
  if (t <= 1e-9) t = -b + s;
  if (t <= 1e-9) return kInf;
  n = (o + t * d - c).normalized();
  return t;
}

// Ray against a capsule (segment a-b, radius r).
double ray_capsule(const Vec3& o, const Vec3& d, const Vec3& a, const Vec3& b, double r, Vec3& n) {
  const Vec3 ba = b - a;
  const Vec3 oa = o - a;
  const double baba = ba.dot(ba);
  const double bard = ba.dot(d);
  const double baoa = ba.dot(oa);
  const double rdoa = d.dot(oa);
  const double oaoa = oa.dot(oa);
  const double qa = baba - bard * bard;
  const double qb = baba * rdoa - baoa * bard;
  const double qc = baba * oaoa - baoa * baoa - r * r * baba;
  double best = kInf;
  if (qa > 1e-12) {
    const double h = qb * qb - qa * qc;
    if (h >= 0) {
      const double t = (-qb - std::sqrt(h)) / qa;
      const double y = baoa + t * bard;
      if (t > 1e-9 && y > 0 && y < baba) {
        best = t;
        const Vec3 p = o + t * d;
        n = (p - (a + ba * (y / baba))).normalized();
      }
    }
  }
  Vec3 nc;
  const double ta = ray_sphere(o, d, a, r, nc);
  if (ta < best) {
    best = ta;
    n = nc;
  }
  const double tb = ray_sphere(o, d, b, r, nc);
  if (tb < best) {
    best = tb;
    n = nc;
  }
  return best;
}

double ray_box(const Vec3& o, const Vec3& d, const Vec3& lo, const Vec3& hi, Vec3& n) {
  double t0 = -kInf, t1 = kInf;
  int axis = 0;
  double sign = 1.0;
  for (int i = 0; i < 3; ++i) {
    if (std::fabs(d[i]) < 1e-12) {
      if (o[i] < lo[i] || o[i] > hi[i]) return kInf;
      continue;
    }
    double a = (lo[i] - o[i]) / d[i];
    double b = (hi[i] - o[i]) / d[i];
    double s = -1.0;
    if (a > b) {
      std::swap(a, b);
      s = 1.0;
    }
    if (a > t0) {
      t0 = a;
      axis = i;
      sign = s;
    }
    t1 = std::min(t1, b);
    if (t0 > t1) return kInf;
  }
  if (t0 <= 1e-9) return kInf;  // origin inside: no return
  n = Vec3::Zero();
  n[axis] = sign;
  return t0;
}

}  // namespace

World::World(const WorldParams& params) : params_(params) {
  Rng rng(params.seed * 0x2545F4914F6CDD1DULL + 17);
  // Meanders with a course slope |dc/dx| < 0.85 (the river never turns more
  // than 40 deg from its general course).
  a1_ = rng.uniform(8, 18);
  l1_ = rng.uniform(200, 350);
  ph1_ = rng.uniform(0, kTwoPi);
  a2_ = rng.uniform(1.5, 3);
  l2_ = rng.uniform(70, 110);
  ph2_ = rng.uniform(0, kTwoPi);
  w0_ = rng.uniform(16, 24);
  wa_ = rng.uniform(4, 8);
  lw_ = rng.uniform(120, 260);
  phw_ = rng.uniform(0, kTwoPi);
  bank_top_m_ = rng.uniform(1.5, 3.0);
  const double L = params.length_m;

  // Canopy stretches: about a third of the river, in 2-4 spans.
  const int spans = 2 + static_cast<int>(rng.uniform() * 3);
  for (int i = 0; i < spans; ++i) {
    const double centre = L * (i + 0.5) / spans + rng.uniform(-0.1, 0.1) * L / spans;
    const double half = L / spans * rng.uniform(0.12, 0.2);
    canopy_spans_.push_back({centre - half, centre + half});
  }
  bridge_x_ = L * 0.62;

  // Trees on both banks.
  for (int side = -1; side <= 1; side += 2) {
    for (double x = rng.uniform(0, kTreeSpacingMax_m); x < L; x += rng.uniform(kTreeSpacingMin_m, kTreeSpacingMax_m)) {
      if (std::fabs(x - bridge_x_) < kBridgeHalfLength_m + 6) continue;
      const double off = width_m(x) / 2 + rng.uniform(1.0, 8.0);
      const Vec3 base = at_lateral(x, side * off, 0.0);
      const double ground = terrain_height_m(base.x(), base.y());
      const double height = rng.uniform(10, 25);
      const double trunk_r = rng.uniform(0.15, 0.4);
      add_capsule(msg::OBSTACLE_TRUNK, base + Vec3(0, 0, ground - 0.5), base + Vec3(0, 0, ground + height * 0.7), trunk_r);
      add_sphere(base + Vec3(0, 0, ground + height * 0.75), rng.uniform(3.0, 6.0));
    }
  }
  // Crowns closing over the water in the canopy stretches, 10-25 m up.
  for (const auto& [x0, x1] : canopy_spans_) {
    for (double x = std::max(0.0, x0); x < std::min(L, x1); x += rng.uniform(4.0, 7.0)) {
      const double r = std::max(4.0, width_m(x) / 2 + rng.uniform(0.0, 3.0));
      const double bottom = rng.uniform(kCanopyBottomMin_m, kCanopyBottomMax_m);
      add_sphere(at_lateral(x, rng.uniform(-2.0, 2.0), bottom + r), r);
    }
  }
  // Thin obstacles: a branch or a vine every 20-40 m.
  for (double x = rng.uniform(10, 30); x < L - 5; x += rng.uniform(20, 40)) {
    const int side = rng.uniform() < 0.5 ? -1 : 1;
    const double bank = side * (width_m(x) / 2 + 0.5);
    const double tip = side * (kPathClearance_m + rng.uniform(0.0, 2.0));
    if (rng.uniform() < 0.6) {
      const double z = rng.uniform(2.0, 8.0);
      add_capsule(msg::OBSTACLE_BRANCH, at_lateral(x, bank, z), at_lateral(x, tip, z + rng.uniform(-0.5, 0.5)),
                  rng.uniform(0.01, 0.025));
    } else {
      const double top = rng.uniform(9.0, 14.0);
      const double bottom = rng.uniform(1.0, 3.0);
      add_capsule(msg::OBSTACLE_VINE, at_lateral(x, tip, bottom), at_lateral(x, tip, top), rng.uniform(0.005, 0.015));
    }
  }
  // The steel bridge: deck and two girders across the river.
  {
    const double c = centerline_y(bridge_x_);
    const double half = width_m(bridge_x_) / 2 + 6;
    add_box(msg::OBSTACLE_BRIDGE, Vec3(bridge_x_ - kBridgeHalfLength_m, c - half, kBridgeDeckBottom_m + 0.6),
            Vec3(bridge_x_ + kBridgeHalfLength_m, c + half, kBridgeDeckBottom_m + 1.2));
    for (double gx : {-kBridgeHalfLength_m + 0.3, kBridgeHalfLength_m - 0.6}) {
      add_box(msg::OBSTACLE_BRIDGE, Vec3(bridge_x_ + gx, c - half, kBridgeDeckBottom_m),
              Vec3(bridge_x_ + gx + 0.3, c + half, kBridgeDeckBottom_m + 0.6));
    }
  }
  // Pier and two moored boats on the left bank, below the horizon.
  {
    const double px = L * 0.3;
    const double c = centerline_y(px);
    const double edge = c + width_m(px) / 2;
    const double reach = std::min(6.0, width_m(px) / 2 - 3.0);
    add_box(msg::OBSTACLE_PIER, Vec3(px - 1, edge - reach, 0.0), Vec3(px + 1, edge + 1, 0.9));
    add_box(msg::OBSTACLE_BOAT, Vec3(px + 2, edge - 2.5, 0.0), Vec3(px + 7, edge - 0.5, 0.8));
    add_box(msg::OBSTACLE_BOAT, Vec3(px - 7, edge - 2.2, 0.0), Vec3(px - 2.5, edge - 0.4, 0.7));
  }
  std::sort(prims_.begin(), prims_.end(), [](const Primitive& a, const Primitive& b) { return a.min_x < b.min_x; });
}

Vec3 World::at_lateral(double x, double lateral_m, double z) const {
  const double cd = centerline_dy(x), k = 1.0 / std::sqrt(1.0 + cd * cd);
  return Vec3(x - cd * k * lateral_m, centerline_y(x) + k * lateral_m, z);
}

void World::add_capsule(msg::ObstacleKind kind, const Vec3& a, const Vec3& b, double r) {
  prims_.push_back({kind, a, b, r, std::min(a.x(), b.x()) - r, std::max(a.x(), b.x()) + r});
}
void World::add_thin_obstacle(msg::ObstacleKind kind, const Vec3& a, const Vec3& b, double radius_m) {
  const Primitive p{kind, a, b, radius_m, std::min(a.x(), b.x()) - radius_m, std::max(a.x(), b.x()) + radius_m};
  prims_.insert(std::upper_bound(prims_.begin(), prims_.end(), p,
                                 [](const Primitive& l, const Primitive& r) { return l.min_x < r.min_x; }),
                p);
}
void World::add_sphere(const Vec3& c, double r) {
  prims_.push_back({msg::OBSTACLE_CANOPY, c, c, r, c.x() - r, c.x() + r});
}
void World::add_box(msg::ObstacleKind kind, const Vec3& lo, const Vec3& hi) {
  prims_.push_back({kind, lo, hi, 0.0, lo.x(), hi.x()});
}

double World::centerline_y(double x) const {
  return a1_ * std::sin(kTwoPi * x / l1_ + ph1_) + a2_ * std::sin(kTwoPi * x / l2_ + ph2_);
}
double World::centerline_dy(double x) const {
  return a1_ * kTwoPi / l1_ * std::cos(kTwoPi * x / l1_ + ph1_) + a2_ * kTwoPi / l2_ * std::cos(kTwoPi * x / l2_ + ph2_);
}
double World::centerline_ddy(double x) const {
  const double k1 = kTwoPi / l1_, k2 = kTwoPi / l2_;
  return -a1_ * k1 * k1 * std::sin(k1 * x + ph1_) - a2_ * k2 * k2 * std::sin(k2 * x + ph2_);
}
double World::width_m(double x) const { return w0_ + wa_ * std::sin(kTwoPi * x / lw_ + phw_); }

double World::lateral_m(double x, double y) const {
  const double dy = centerline_dy(x);
  return (y - centerline_y(x)) / std::sqrt(1.0 + dy * dy);
}

bool World::over_water(double x, double y) const { return std::fabs(lateral_m(x, y)) < width_m(x) / 2; }

double World::terrain_height_m(double x, double y) const {
  const double d = std::fabs(lateral_m(x, y)) - width_m(x) / 2;
  if (d <= 0) return 0.0;
  // Grass and brush: small bumps on the bank and beyond.
  const double brush = 0.15 * std::sin(1.7 * x + 0.3 * y) * std::sin(2.3 * y - 0.7 * x) + 0.1 * std::sin(0.9 * x * 0.5 + y);
  return std::min(bank_top_m_, kBankSlope * d) + std::max(0.0, brush) * std::min(1.0, d);
}

bool World::canopy_closed(double x) const {
  for (const auto& [x0, x1] : canopy_spans_) {
    if (x >= x0 && x <= x1) return true;
  }
  return false;
}

bool World::gps_denied(double x) const { return canopy_closed(x) || std::fabs(x - bridge_x_) < kGpsBridgeShadow_m; }

double World::terrain_hit(const Vec3& o, const Vec3& d, double max_range_m) const {
  auto above = [&](double t) {
    const Vec3 p = o + t * d;
    return p.z() > terrain_height_m(p.x(), p.y());
  };
  if (!above(0.0)) return kInf;
  double prev = 0.0;
  for (double t = kTerrainStep_m; t <= max_range_m + kTerrainStep_m; t += kTerrainStep_m) {
    const double tt = std::min(t, max_range_m);
    if (!above(tt)) {
      double lo = prev, hi = tt;
      for (int i = 0; i < kBisections; ++i) {
        const double mid = 0.5 * (lo + hi);
        (above(mid) ? lo : hi) = mid;
      }
      return hi;
    }
    prev = tt;
    if (tt == max_range_m) break;
  }
  return kInf;
}

Hit World::raycast(const Vec3& o, const Vec3& d, double max_range_m) const {
  Hit best;
  double best_t = kInf;
  // Water plane (exact) and terrain (marched).
  const double t_ground = terrain_hit(o, d, max_range_m);
  if (t_ground < best_t) {
    best_t = t_ground;
    const Vec3 p = o + t_ground * d;
    if (over_water(p.x(), p.y())) {
      best.surface = Surface::kWater;
      best.normal = Vec3::UnitZ();
    } else {
      best.surface = Surface::kTerrain;
      const double e = 0.05;
      const double hx = terrain_height_m(p.x() + e, p.y()) - terrain_height_m(p.x() - e, p.y());
      const double hy = terrain_height_m(p.x(), p.y() + e) - terrain_height_m(p.x(), p.y() - e);
      best.normal = Vec3(-hx / (2 * e), -hy / (2 * e), 1.0).normalized();
    }
  }
  const double x_lo = o.x() - max_range_m, x_hi = o.x() + max_range_m;
  // Primitives are sorted by min_x; none starting after x_hi can be hit.
  for (const Primitive& pr : prims_) {
    if (pr.min_x > x_hi) break;
    if (pr.max_x < x_lo) continue;
    Vec3 n;
    double t = kInf;
    switch (pr.kind) {
      case msg::OBSTACLE_CANOPY: t = ray_sphere(o, d, pr.p0, pr.radius_m, n); break;
      case msg::OBSTACLE_BRIDGE:
      case msg::OBSTACLE_PIER:
      case msg::OBSTACLE_BOAT: t = ray_box(o, d, pr.p0, pr.p1, n); break;
      default: t = ray_capsule(o, d, pr.p0, pr.p1, pr.radius_m, n); break;
    }
    if (t < best_t && t <= max_range_m) {
      best_t = t;
      best.surface = Surface::kObject;
      best.normal = n;
    }
  }
  if (best_t > max_range_m) return Hit{};
  best.range_m = best_t;
  return best;
}

}  // namespace rivermap::sim
