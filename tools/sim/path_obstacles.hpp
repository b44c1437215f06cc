// Thin obstacles on the flight path, for the issue-4 stopping-distance check.
//
// The world's own branches and vines end at least 2 m from the centerline,
// so the vehicle never comes within stopping distance of one. This adds
// thicker branches (5-10 cm) where it does: one every spacing_min_m to
// spacing_max_m along x, alternating between
//   - an overhead branch across the path, from one bank to past the
//     centerline, overhead_clearance_m above the highest pass under it;
//   - a bank branch at the height of the outbound pass, whose tip ends
//     side_tip_m from the centerline.
// Both leave the vehicle (flying the centerline) clear of them by more than
// a vehicle radius, since the simulated flight does not avoid anything.
// They are drawn from their own random stream, so the rest of the world is
// unchanged; `rivermap sim --path-obstacles` turns them on.
#pragma once

#include <cstdint>

#include "tools/sim/trajectory.hpp"
#include "tools/sim/world.hpp"

namespace rivermap::sim {

struct PathObstacleParams {
  double spacing_min_m = 80.0;             // [m] along x between two obstacles
  double spacing_max_m = 140.0;
  double radius_min_m = 0.025;             // [m] 5-10 cm thick
  double radius_max_m = 0.05;
  double overhead_clearance_min_m = 1.0;   // [m] above the highest pass, to the surface
  double overhead_clearance_max_m = 1.6;
  double side_tip_min_m = 0.9;             // [m] tip's surface from the centerline
  double side_tip_max_m = 1.4;
  double keep_off_bridge_m = 20.0;         // [m] none this close to the bridge along x
  double keep_off_ends_m = 30.0;           // [m] nor this close to the world's ends
};

// Adds the obstacles to world; returns how many. traj must fly over world.
int add_path_obstacles(World& world, const Trajectory& traj, std::uint64_t seed,
                       const PathObstacleParams& params = {});

}  // namespace rivermap::sim
