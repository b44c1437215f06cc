// Collision check of the vehicle against the local map, with UNKNOWN SPACE
// TREATED AS OCCUPIED (FCL's OcTree treats unknown as free; this check must
// not). The vehicle is a sphere of radius L_C; a straight move is the swept
// sphere (a capsule between the two positions); a trajectory is a polyline.
//
// The map seen here is the FINE tree only (LocalMap::fine_state()): the
// coarse free map does not make space free for the collision check.
// Occupied yes/no: FCL (fcl::OcTree<double> over the map's octomap tree,
// fcl::collide with fcl::Sphere / fcl::Capsule; early exit on the first
// occupied box), run first; if it collides the answer is {true, 0}.
// Distance (occupied and unknown): an own branch-and-bound descent of the
// octree, nearest children first, restricted to the query box (shape AABB +
// the current best distance, which starts at max_distance_m: the cap). A
// missing child is an unknown cube, handled as one box; an occupied leaf is
// its box; the outside of the window is unknown. Distances to boxes are exact
// (point/segment to AABB, piecewise-quadratic minimisation), so the distance
// is exact for the voxelised map up to the cap. FCL's octree distance has no
// cap (it searches the whole tree): it is kept for tests only
// (occupied_distance_fcl). Both agree with brute force in collision_test.
// collides = FCL collides || distance <= 0.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <span>

#include "modules/velocity_limits/local_map.hpp"

namespace fcl {
template <typename S>
class CollisionObject;
}

namespace rivermap::velocity_limits {

struct CollisionResult {
  bool collides = false;
  double distance_m = 0;  // to occupied-or-unknown space, clamped to [0, max_distance_m]
};

// Exact distances to an axis-aligned box (0 inside).
double point_box_distance(const Eigen::Vector3d& p, const Eigen::Vector3d& lo, const Eigen::Vector3d& hi);
double segment_box_distance(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& lo, const Eigen::Vector3d& hi);

class CollisionChecker {
 public:
  enum class Occupied { kFcl, kOwnTraversal };  // kOwnTraversal: cross-check without FCL
  // max_distance_m: distances are exact up to this cap (beyond: the cap). The
  // cost grows with the cap (the searched box); 1 m beyond the radius is enough
  // for the velocity limits.
  static constexpr double kDefaultMaxDistanceM = 1.0;
  explicit CollisionChecker(const LocalMap& map, double max_distance_m = kDefaultMaxDistanceM, Occupied occupied = Occupied::kFcl);
  ~CollisionChecker();
  CollisionChecker(const CollisionChecker&) = delete;
  CollisionChecker& operator=(const CollisionChecker&) = delete;

  CollisionResult sphere(const Eigen::Vector3d& centre_m, double radius_m);
  // Swept sphere from a to b = capsule.
  CollisionResult segment(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m);
  // Polyline through points (min over its segments; stops at the first collision).
  CollisionResult trajectory(std::span<const Eigen::Vector3d> points_m, double radius_m);

  // The parts, for tests: unknown space + window outside only (capped);
  // occupied only via FCL (uncapped fcl::distance: slow, tests only); FCL's
  // occupied-only collide.
  double unknown_distance(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m) const;
  double occupied_distance_fcl(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m);
  bool occupied_collides_fcl(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m);

  double max_distance_m() const { return max_distance_m_; }

 private:
  struct Query;
  struct Fcl;
  fcl::CollisionObject<double>* place_shape(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m);
  double traverse(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m, double radius_m, bool include_occupied) const;

  const LocalMap& map_;
  double max_distance_m_;
  Occupied occupied_;
  // FCL objects and reused result buffers (their vectors keep capacity).
  std::unique_ptr<Fcl> fcl_;
};

}  // namespace rivermap::velocity_limits
