#include "modules/velocity_limits/collision.hpp"

#include <fcl/geometry/octree/octree.h>
#include <fcl/geometry/shape/capsule.h>
#include <fcl/geometry/shape/sphere.h>
#include <fcl/narrowphase/collision.h>
#include <fcl/narrowphase/collision_object.h>
#include <fcl/narrowphase/distance.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

namespace rivermap::velocity_limits {
namespace {
constexpr unsigned kTreeDepth = 16;
constexpr double kKeyCentre = 32768.0;
constexpr double kDegenerateSegmentM = 1e-9;

double aabb_distance(const Eigen::Vector3d& alo, const Eigen::Vector3d& ahi, const Eigen::Vector3d& blo, const Eigen::Vector3d& bhi) {
  double sq = 0;
  for (int i = 0; i < 3; ++i) {
    const double gap = std::max({0.0, blo(i) - ahi(i), alo(i) - bhi(i)});
    sq += gap * gap;
  }
  return std::sqrt(sq);
}
}  // namespace

double point_box_distance(const Eigen::Vector3d& p, const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  return (p - p.cwiseMax(lo).cwiseMin(hi)).norm();
}

// dist^2(p(t), box) is convex and piecewise quadratic in t, with breaks where
// a coordinate crosses a face plane: minimise each piece in closed form.
double segment_box_distance(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  const Eigen::Vector3d d = b - a;
  std::array<double, 8> ts{};
  std::size_t n = 0;
  ts[n++] = 0.0;
  ts[n++] = 1.0;
  for (int i = 0; i < 3; ++i) {
    if (d(i) == 0) continue;
    for (double plane : {lo(i), hi(i)}) {
      const double t = (plane - a(i)) / d(i);
      if (t > 0 && t < 1) ts[n++] = t;
    }
  }
  for (std::size_t i = 1; i < n; ++i)  // insertion sort of <= 8 (std::sort trips -Warray-bounds here)
    for (std::size_t j = i; j > 0 && ts[j - 1] > ts[j]; --j) std::swap(ts[j - 1], ts[j]);
  double best_sq = std::numeric_limits<double>::infinity();
  for (std::size_t k = 0; k + 1 < n; ++k) {
    const double t0 = ts[k];
    const double t1 = ts[k + 1];
    const double tm = 0.5 * (t0 + t1);
    double qa = 0;  // g(t) = qa t^2 + qb t + qc on this piece
    double qb = 0;
    for (int i = 0; i < 3; ++i) {
      const double x = a(i) + tm * d(i);
      double c = 0;
      if (x < lo(i)) c = a(i) - lo(i);
      else if (x > hi(i)) c = a(i) - hi(i);
      else continue;
      qa += d(i) * d(i);
      qb += 2 * c * d(i);
    }
    double t = t0;
    if (qa > 0) t = std::clamp(-qb / (2 * qa), t0, t1);
    const Eigen::Vector3d p = a + t * d;
    best_sq = std::min(best_sq, (p - p.cwiseMax(lo).cwiseMin(hi)).squaredNorm());
    for (double te : {t0, t1}) {
      const Eigen::Vector3d q = a + te * d;
      best_sq = std::min(best_sq, (q - q.cwiseMax(lo).cwiseMin(hi)).squaredNorm());
    }
  }
  return std::sqrt(best_sq);
}

struct CollisionChecker::Fcl {
  std::shared_ptr<fcl::OcTree<double>> tree;
  std::shared_ptr<fcl::Sphere<double>> sphere;
  std::shared_ptr<fcl::Capsule<double>> capsule;
  std::unique_ptr<fcl::CollisionObject<double>> tree_object;
  std::unique_ptr<fcl::CollisionObject<double>> sphere_object;
  std::unique_ptr<fcl::CollisionObject<double>> capsule_object;
  fcl::CollisionRequest<double> collision_request;
  fcl::CollisionResult<double> collision_result;
  fcl::DistanceRequest<double> distance_request;
  fcl::DistanceResult<double> distance_result;
};

// The branch-and-bound state: the capsule (a, b, r) in map coordinates.
struct CollisionChecker::Query {
  Eigen::Vector3d a;
  Eigen::Vector3d b;
  Eigen::Vector3d lo;  // segment AABB
  Eigen::Vector3d hi;
  Eigen::Vector3d win_lo;
  Eigen::Vector3d win_hi;
  double r = 0;
  double res = 0;
  double best = 0;
  bool occupied = false;
  const octomap::OcTree* tree = nullptr;

  void visit(const octomap::OcTreeNode* node, const std::array<unsigned, 3>& k0, unsigned span) {
    Eigen::Vector3d clo;
    Eigen::Vector3d chi;
    for (int i = 0; i < 3; ++i) {
      const double mn = (k0[i] - kKeyCentre) * res;
      clo(i) = std::max(mn, win_lo(i));  // outside the window is the exterior term's job
      chi(i) = std::min(mn + span * res, win_hi(i));
      if (clo(i) >= chi(i)) return;
    }
    if (aabb_distance(lo, hi, clo, chi) - r >= best) return;
    const bool leaf = node != nullptr && !tree->nodeHasChildren(node);
    if (node == nullptr || (leaf && occupied && tree->isNodeOccupied(node))) {
      best = std::min(best, segment_box_distance(a, b, clo, chi) - r);
      return;
    }
    if (leaf) return;  // free
    const unsigned half = span / 2;
    std::array<std::pair<double, unsigned>, 8> order{};
    for (unsigned i = 0; i < 8; ++i) {
      Eigen::Vector3d l;
      for (int ax = 0; ax < 3; ++ax) l(ax) = (k0[ax] + (((i >> ax) & 1u) ? half : 0) - kKeyCentre) * res;
      order[i] = {aabb_distance(lo, hi, l, l + Eigen::Vector3d::Constant(half * res)), i};
    }
    std::sort(order.begin(), order.end());
    for (const auto& [lb, i] : order) {
      if (lb - r >= best) break;
      const std::array<unsigned, 3> c = {k0[0] + ((i & 1u) ? half : 0), k0[1] + ((i & 2u) ? half : 0), k0[2] + ((i & 4u) ? half : 0)};
      visit(tree->nodeChildExists(node, i) ? tree->getNodeChild(node, i) : nullptr, c, half);
    }
  }
};

CollisionChecker::CollisionChecker(const LocalMap& map, double max_distance_m, Occupied occupied)
    : map_(map), max_distance_m_(max_distance_m), occupied_(occupied), fcl_(std::make_unique<Fcl>()) {
  fcl_->tree = std::make_shared<fcl::OcTree<double>>(map.shared_tree());
  fcl_->sphere = std::make_shared<fcl::Sphere<double>>(1.0);
  fcl_->capsule = std::make_shared<fcl::Capsule<double>>(1.0, 1.0);
  fcl_->tree_object = std::make_unique<fcl::CollisionObject<double>>(fcl_->tree);
  fcl_->sphere_object = std::make_unique<fcl::CollisionObject<double>>(fcl_->sphere);
  fcl_->capsule_object = std::make_unique<fcl::CollisionObject<double>>(fcl_->capsule);
  fcl_->collision_result.clear();
}

CollisionChecker::~CollisionChecker() = default;

double CollisionChecker::traverse(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m, bool include_occupied) const {
  Query q;
  q.a = a_m - map_.anchor();
  q.b = b_m - map_.anchor();
  q.lo = q.a.cwiseMin(q.b);
  q.hi = q.a.cwiseMax(q.b);
  q.win_lo = map_.window_min() - map_.anchor();
  q.win_hi = map_.window_max() - map_.anchor();
  q.r = radius_m;
  q.res = map_.tree().getResolution();
  q.occupied = include_occupied;
  q.tree = &map_.tree();
  // The window's outside is unknown: distance to it from inside is linear
  // along the segment, so the endpoints give the minimum.
  double exterior = std::numeric_limits<double>::infinity();
  for (const Eigen::Vector3d& p : {q.a, q.b}) {
    const double inside = std::min((p - q.win_lo).minCoeff(), (q.win_hi - p).minCoeff());
    exterior = std::min(exterior, std::max(0.0, inside));
  }
  q.best = std::min(max_distance_m_, exterior - radius_m);
  if (q.best <= 0) return q.best;
  q.visit(q.tree->getRoot(), {0, 0, 0}, 1u << kTreeDepth);
  return q.best;
}

double CollisionChecker::unknown_distance(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m) const {
  return traverse(a_m, b_m, radius_m, false);
}

fcl::CollisionObject<double>* CollisionChecker::place_shape(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m) {
  const Eigen::Vector3d a = a_m - map_.anchor();
  const Eigen::Vector3d b = b_m - map_.anchor();
  const Eigen::Vector3d d = b - a;
  const double len = d.norm();
  fcl::CollisionObject<double>* shape = nullptr;
  if (len < kDegenerateSegmentM) {
    fcl_->sphere->radius = radius_m;
    fcl_->sphere->computeLocalAABB();
    shape = fcl_->sphere_object.get();
    shape->setTransform(Eigen::Matrix3d::Identity(), a);
  } else {
    fcl_->capsule->radius = radius_m;
    fcl_->capsule->lz = len;
    fcl_->capsule->computeLocalAABB();
    shape = fcl_->capsule_object.get();
    // FCL's capsule runs along its local z axis, centred.
    const Eigen::Quaterniond rot = Eigen::Quaterniond::FromTwoVectors(Eigen::Vector3d::UnitZ(), d / len);
    shape->setTransform(rot.toRotationMatrix(), 0.5 * (a + b));
  }
  shape->computeAABB();
  return shape;
}

double CollisionChecker::occupied_distance_fcl(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m) {
  runtime::PoolScope scope(map_.scratch_pool());
  if (occupied_collides_fcl(a_m, b_m, radius_m)) return 0.0;
  fcl::CollisionObject<double>* shape = place_shape(a_m, b_m, radius_m);
  fcl_->distance_result.clear();
  fcl::distance(shape, fcl_->tree_object.get(), fcl_->distance_request, fcl_->distance_result);
  return std::max(0.0, fcl_->distance_result.min_distance);
}

bool CollisionChecker::occupied_collides_fcl(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m) {
  fcl::CollisionObject<double>* shape = place_shape(a_m, b_m, radius_m);
  fcl_->collision_result.clear();
  fcl::collide(shape, fcl_->tree_object.get(), fcl_->collision_request, fcl_->collision_result);
  return fcl_->collision_result.isCollision();
}

CollisionResult CollisionChecker::segment(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m) {
  runtime::PoolScope scope(map_.scratch_pool());  // FCL's and libccd's small scratch allocations
  CollisionResult r;
  // FCL first (early exit on the first occupied box it finds) ...
  if (occupied_ == Occupied::kFcl && occupied_collides_fcl(a_m, b_m, radius_m)) {
    r.collides = true;
    r.distance_m = 0;
    return r;
  }
  // ... then the capped own traversal: occupied and unknown distance, exact.
  const double dist = traverse(a_m, b_m, radius_m, true);
  r.distance_m = std::clamp(dist, 0.0, max_distance_m_);
  r.collides = dist <= 0;
  return r;
}

CollisionResult CollisionChecker::sphere(const Eigen::Vector3d& centre_m, double radius_m) { return segment(centre_m, centre_m, radius_m); }

CollisionResult CollisionChecker::trajectory(std::span<const Eigen::Vector3d> points_m, double radius_m) {
  CollisionResult out;
  out.distance_m = max_distance_m_;
  if (points_m.empty()) return out;
  if (points_m.size() == 1) return sphere(points_m[0], radius_m);
  for (std::size_t i = 0; i + 1 < points_m.size(); ++i) {
    const CollisionResult r = segment(points_m[i], points_m[i + 1], radius_m);
    out.distance_m = std::min(out.distance_m, r.distance_m);
    if (r.collides) {
      out.collides = true;
      break;
    }
  }
  return out;
}

}  // namespace rivermap::velocity_limits
