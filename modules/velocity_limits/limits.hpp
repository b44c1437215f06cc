// The velocity-limit arithmetic of the velocity_limits module, separate from
// the module so that it is tested on its own: eq. 6's physics for a known
// distance, the detection-confidence envelope, and the world -> body sector
// mapping.
#pragma once

#include <array>
#include <cstddef>
#include <vector>

#include "modules/velocity_limits/detection_confidence.hpp"
#include "modules/velocity_limits/local_map.hpp"
#include "platform/core/status.hpp"

namespace rivermap::velocity_limits {

// [m/s] The largest v with distance_m - cspace_m >= delay_s * v + v^2 / accel_m_s2
// (eq. 6 without the detection term, braking term as printed: v^2 / a); 0 when
// the distance is within the C-space margin or not a number.
double braking_limit_m_s(double distance_m, double cspace_m, double delay_s, double accel_m_s2);

// DetectionModel::safe_velocity(distance) tabulated at step_m over [0, max
// range], built once (configure). lookup_m_s(d) = min of the two entries
// around d (d rounded down and up to the grid): the model is not monotone in
// range between grid points (detection_confidence.hpp), so a single entry is
// no bound; with a 1-2 cm grid the neighbour envelope is well inside the map's
// 0.1 m voxel uncertainty of d itself. No allocation after build().
class DetectionEnvelope {
 public:
  static Result<DetectionEnvelope> build(const DetectionParams& p, double step_m);
  double lookup_m_s(double distance_m) const noexcept;
  double confidence() const { return confidence_; }
  std::size_t size() const { return v_m_s_.size(); }

 private:
  double step_m_ = 0;
  double max_range_m_ = 0;
  double confidence_ = 0;
  std::vector<double> v_m_s_;
};

// Body sector j of the published layout is centred at j * 5 deg CLOCKWISE
// from body +x seen from above (FRD, obstacle.idl, angle_offset 0) and spans
// +-2.5 deg. LocalMap's sector i spans [i * 5, (i + 1) * 5) deg
// COUNTER-CLOCKWISE from world +x (east). With yaw psi (body +x azimuth, CCW
// from east) a body direction beta (CW) points at world azimuth psi - beta.
// Writes the 1 or 2 world sectors the body sector overlaps (a touching
// boundary counts: conservative) and returns how many.
std::size_t world_sectors_of_body_sector(double yaw_rad, std::size_t body_sector, std::array<std::size_t, 2>& out);

// Yaw [rad] of a world <- FRD body quaternion (w, x, y, z): the azimuth of the
// body +x axis projected on the horizontal, CCW from east.
double yaw_of_rad(double w, double x, double y, double z);

}  // namespace rivermap::velocity_limits
