// Procedural river world for the simulator (seeded, deterministic).
//
// Frame: FRAME_WORLD_ENU, x east along the river's general course, z up,
// water surface at z = 0. The centerline is y = c(x), a sum of two meanders;
// the water width w(x) stays in [8, 40] m. Banks rise from the water's edge
// with a slope to a brush-covered terrain. Trees stand on both banks
// (capsule trunk, sphere crown); in canopy stretches extra crowns close over
// the river at 10-25 m. Thin obstacles: horizontal branches (2-5 cm thick)
// over the water and vertical vines, all ending 2 m or more from the
// centerline (path_obstacles.hpp adds thicker ones nearer). A steel bridge crosses the river (GPS
// is lost near it), and a pier with moored boats stands at one bank.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "idl/topics.hpp"

namespace rivermap::sim {

using Vec3 = Eigen::Vector3d;

enum class Surface : std::uint8_t { kNone, kWater, kTerrain, kObject };

struct Hit {
  double range_m = 0.0;
  Surface surface = Surface::kNone;
  Vec3 normal = Vec3::UnitZ();
};

struct Primitive {
  msg::ObstacleKind kind;
  Vec3 p0, p1;        // capsule segment / sphere centre (p0) / box min-max
  double radius_m;    // capsules and spheres
  double min_x, max_x;  // [m] bounds along x, for culling
};

struct WorldParams {
  double length_m = 300.0;       // [m] river length along x
  std::uint64_t seed = 1;
};

class World {
 public:
  explicit World(const WorldParams& params);

  double centerline_y(double x) const;
  double centerline_dy(double x) const;   // dc/dx
  double centerline_ddy(double x) const;  // d2c/dx2
  double width_m(double x) const;
  // Signed distance from the centerline, perpendicular (approximation exact
  // to first order in the curvature).
  double lateral_m(double x, double y) const;
  bool over_water(double x, double y) const;
  // The point at signed perpendicular offset lateral_m from the centerline at x.
  Vec3 at_lateral(double x, double lateral_m, double z) const;
  double terrain_height_m(double x, double y) const;  // 0 on the water
  // True where crowns close over the river (GPS lost) or near the bridge.
  bool gps_denied(double x) const;
  bool canopy_closed(double x) const;

  // Nearest surface along origin + t*dir, t in (0, max_range]; dir unit.
  Hit raycast(const Vec3& origin, const Vec3& dir, double max_range_m) const;

  const std::vector<Primitive>& primitives() const { return prims_; }
  double length_m() const { return params_.length_m; }
  double bridge_x() const { return bridge_x_; }
  // [m] height of the brush-covered terrain above the water, before the brush bumps.
  double bank_top_m() const { return bank_top_m_; }

  // Adds a branch or vine capsule after construction (path_obstacles.hpp),
  // keeping primitives() sorted for the ray cast.
  void add_thin_obstacle(msg::ObstacleKind kind, const Vec3& a, const Vec3& b, double radius_m);

 private:
  void add_capsule(msg::ObstacleKind kind, const Vec3& a, const Vec3& b, double r);
  void add_sphere(const Vec3& c, double r);
  void add_box(msg::ObstacleKind kind, const Vec3& lo, const Vec3& hi);
  double terrain_hit(const Vec3& o, const Vec3& d, double max_range_m) const;

  WorldParams params_;
  double a1_, l1_, ph1_, a2_, l2_, ph2_;  // meanders
  double w0_, wa_, lw_, phw_;             // width
  double bank_top_m_;
  std::vector<std::pair<double, double>> canopy_spans_;  // [x0, x1]
  double bridge_x_ = 0.0;
  std::vector<Primitive> prims_;  // sorted by min_x
};

}  // namespace rivermap::sim
