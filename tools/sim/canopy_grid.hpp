// Ground truth of the vegetation over the world on a regular grid
// (rt/gt/canopy_grid): canopy top and clearance, computed exactly from the
// world's primitives, not from a sensor. It grades the mission's canopy
// height and clearance products (issue 8).
#pragma once

#include "idl/topics.hpp"
#include "platform/core/status.hpp"
#include "tools/sim/world.hpp"

namespace rivermap::sim {

inline constexpr double kCanopyGridResolution_m = 1.0;

// Fills every field except the timestamps. The grid covers every primitive
// and the water; fails (kCapacity) if that exceeds GT_CANOPY_MAX_CELLS.
Status make_canopy_grid(const World& world, double resolution_m, msg::GtCanopyGrid& out);

}  // namespace rivermap::sim
