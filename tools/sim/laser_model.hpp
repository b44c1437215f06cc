// Geometry of the spinning Hokuyo (paper eq. 1): P_b = T_w T_m T_s P_r, then
// the fixed sweep base into the body. Header-only; tested analytically.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <numbers>

namespace rivermap::sim {

struct LaserMount {
  Eigen::Vector3d t_body_base;        // [m] sweep base origin in FRAME_BODY_FRD
  Eigen::Quaterniond q_body_base;     // body <- base; the sweep axis is base +x
  Eigen::Vector3d t_m;                // [m] T_m translation: laser origin in the base (at sweep 0)
  Eigen::Quaterniond q_m;             // T_m rotation: base <- laser
};

// T_s: the mirror at angle mirror_rad sends the beam along laser (cos, sin, 0).
// T_w: rotation about base +x by sweep_rad.
inline void laser_beam_body(const LaserMount& m, double sweep_rad, double mirror_rad, Eigen::Vector3d& origin,
                            Eigen::Vector3d& dir) {
  const Eigen::AngleAxisd t_w(sweep_rad, Eigen::Vector3d::UnitX());
  const Eigen::Vector3d d_laser(std::cos(mirror_rad), std::sin(mirror_rad), 0.0);
  origin = m.t_body_base + m.q_body_base * (t_w * m.t_m);
  dir = m.q_body_base * (t_w * (m.q_m * d_laser));
}

// The nominal ("hand-measured") mount: base 15 cm ahead of and 10 cm above
// the body origin, the sweep axis vertical (base +x = body up), the scan plane
// normal tilted 45 deg from the sweep axis. Every beam then lies 45-135 deg
// from the axis: the hatched pattern of the paper's Fig. 3 covers the full
// 360 deg around the vehicle within +-45 deg of the horizon, where eq. 2's
// gap holds, and the blind cones (45 deg half-angle) point straight up and
// down. (With the axis along body +x, the blind cone would point forward.)
inline Eigen::Quaterniond nominal_body_base_rotation() {
  return Eigen::Quaterniond(Eigen::AngleAxisd(std::numbers::pi / 2, Eigen::Vector3d::UnitY()));
}
inline LaserMount nominal_laser_mount() {
  LaserMount m;
  m.t_body_base = Eigen::Vector3d(0.15, 0.0, -0.10);
  m.q_body_base = nominal_body_base_rotation();
  m.t_m = Eigen::Vector3d(0.02, 0.0, 0.04);
  m.q_m = Eigen::Quaterniond(Eigen::AngleAxisd(std::numbers::pi / 4, Eigen::Vector3d::UnitY()));
  return m;
}

}  // namespace rivermap::sim
