#include "tools/sim/path_obstacles.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "tools/sim/rng.hpp"

namespace rivermap::sim {

namespace {
constexpr double kSampleStep_s = 0.02;     // trajectory sampling for the pass heights
constexpr double kPassRadius_m = 1.5;      // a sample this close (in plan) to a branch passes under it
constexpr double kBankInset_m = 0.5;       // branches start this far inside the bank's edge
constexpr double kOverheadPastMin_m = 0.5; // overhead branches end this far past the centerline
constexpr double kOverheadPastMax_m = 1.5;
constexpr double kSideTilt_m = 0.3;        // [m] up or down over a bank branch's length
constexpr std::uint64_t kStreamTag = 0x70617468ULL;  // "path": its own random stream

double plan_distance(const Vec3& p, const Vec3& a, const Vec3& b) {
  const Eigen::Vector2d ab = (b - a).head<2>(), ap = (p - a).head<2>();
  const double u = std::clamp(ap.dot(ab) / ab.squaredNorm(), 0.0, 1.0);
  return (ap - u * ab).norm();
}

double segment_distance(const Vec3& p, const Vec3& a, const Vec3& b) {
  const Vec3 ab = b - a;
  const double u = std::clamp((p - a).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
  return (p - (a + u * ab)).norm();
}
}  // namespace

int add_path_obstacles(World& world, const Trajectory& traj, std::uint64_t seed, const PathObstacleParams& prm) {
  std::vector<Vec3> path;
  path.reserve(static_cast<std::size_t>(traj.duration_s() / kSampleStep_s) + 2);
  for (double t = 0.0; t <= traj.duration_s(); t += kSampleStep_s) {
    Vec3 p;
    Eigen::Quaterniond q;
    traj.pose(t, p, q);
    path.push_back(p);
  }
  Rng rng(seed ^ kStreamTag);
  const double L = world.length_m();
  int added = 0;
  bool overhead = rng.uniform() < 0.5;
  for (double x = prm.keep_off_ends_m + rng.uniform(0.0, prm.spacing_min_m); x < L - prm.keep_off_ends_m;
       x += rng.uniform(prm.spacing_min_m, prm.spacing_max_m), overhead = !overhead) {
    const int side = rng.uniform() < 0.5 ? -1 : 1;
    const double r = rng.uniform(prm.radius_min_m, prm.radius_max_m);
    const double clearance = overhead ? rng.uniform(prm.overhead_clearance_min_m, prm.overhead_clearance_max_m)
                                      : rng.uniform(prm.side_tip_min_m, prm.side_tip_max_m);
    const double past = rng.uniform(kOverheadPastMin_m, kOverheadPastMax_m);
    const double tilt = rng.uniform(-kSideTilt_m, kSideTilt_m);
    if (std::fabs(x - world.bridge_x()) < prm.keep_off_bridge_m) continue;
    const double bank = side * (world.width_m(x) / 2 - kBankInset_m);
    Vec3 a = world.at_lateral(x, bank, 0.0), b;
    if (overhead) {
      b = world.at_lateral(x, -side * past, 0.0);
      double z_top = -std::numeric_limits<double>::infinity();
      for (const Vec3& p : path) {
        if (plan_distance(p, a, b) <= kPassRadius_m) z_top = std::max(z_top, p.z());
      }
      if (!std::isfinite(z_top)) continue;  // the flight never passes under it
      a.z() = b.z() = z_top + clearance + r;
    } else {
      b = world.at_lateral(x, side * (clearance + r), 0.0);
      // The outbound pass's height where it passes the tip (it flies +x).
      const auto it = std::find_if(path.begin(), path.end(), [&](const Vec3& p) { return p.x() >= b.x(); });
      if (it == path.end()) continue;
      b.z() = it->z();
      a.z() = b.z() + tilt;
    }
    // Whatever the geometry, the flight stays this clear of the surface.
    double closest_m = std::numeric_limits<double>::infinity();
    for (const Vec3& p : path) closest_m = std::min(closest_m, segment_distance(p, a, b) - r);
    if (closest_m < std::min(prm.overhead_clearance_min_m, prm.side_tip_min_m)) continue;
    world.add_thin_obstacle(msg::OBSTACLE_BRANCH, a, b, r);
    ++added;
  }
  return added;
}

}  // namespace rivermap::sim
