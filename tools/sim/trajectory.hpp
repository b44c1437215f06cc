// The vehicle's flight along the river: hover 2 s, fly the centerline
// downstream (+x), and for river2km turn on the spot and fly back. Speed
// 1.5-4.5 m/s with quintic ramps, height 2.5-5.5 m above the water, yaw along
// the course, roll and pitch from the commanded acceleration (a multirotor's
// thrust points along a + g). Speed is along the centerline's arc length.
// With a calibration sway (sway_s > 0) the first hover is followed by sway_s
// of hovering while swaying sideways and fore-aft (kSway*: +-20 deg of roll,
// +-16 deg of pitch), the excitation the laser mount's translation along the
// sweep axis needs to be observable (tools/calibrate_laser); then the legs.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <vector>

#include "tools/sim/world.hpp"

namespace rivermap::sim {

struct VehicleState {
  Vec3 p;                  // [m] FRAME_WORLD_ENU
  Vec3 v;                  // [m/s]
  Vec3 a;                  // [m/s^2]
  Eigen::Quaterniond q;    // world(ENU) <- body(FRD)
  Vec3 w_body;             // [rad/s] FRAME_BODY_FRD
};

// The calibration sway: sinusoids in north (sideways at the start's heading:
// roll) and east (fore-aft: pitch) position under an envelope that ramps in
// and out over kSwayRampFraction of it. Amplitudes give the tilt: a = A w^2 =
// g tan(tilt). After +-10 / 8 deg the mount estimate was 0.41-3.08 mm off
// over seeds 1-6, after +-20 / 16 deg 0.52-2.46 mm (calibrate_laser.hpp).
inline constexpr double kSwayRollPeriod_s = 2.0;
inline constexpr double kSwayRollAmp_m = 0.3616;   // 3.569 m/s^2: 20.0 deg of roll
inline constexpr double kSwayPitchPeriod_s = 2.6;
inline constexpr double kSwayPitchAmp_m = 0.4815;  // 2.812 m/s^2: 16.0 deg of pitch
inline constexpr double kSwayRampFraction = 0.15;

class Trajectory {
 public:
  Trajectory(const World& world, bool out_and_back, std::uint64_t seed, double sway_s = 0.0);
  double duration_s() const { return duration_s_; }
  double path_length_m() const { return path_length_m_; }
  // Position and attitude only (cheap; used per laser step).
  void pose(double t, Vec3& p, Eigen::Quaterniond& q) const;
  VehicleState state(double t) const;

 private:
  struct Kin {
    double x, xd, xdd;  // along-river (east) coordinate and its time derivatives
    double yaw_offset;  // [rad] 0 downstream, pi upstream, blended in the turn
    double yaw_offset_rate;
  };
  Kin kin(double t) const;
  void full(double t, Vec3& p, Vec3& v, Vec3& a, Eigen::Quaterniond& q) const;
  double leg_speed(double tau) const;       // xdot magnitude in a leg
  double leg_accel(double tau) const;

  const World& world_;
  bool out_and_back_;
  double phase_v_, phase_h_;
  double hover_s_ = 2.0;
  double sway_s_ = 0.0;       // calibration sway after the first hover (0: none)
  double start_s_ = 2.0;      // the first leg starts: hover_s_ + sway_s_
  // Sway displacement (east, north, 0) at t and its first two derivatives; zero outside the sway.
  void sway(double t, Vec3& d, Vec3& dd, Vec3& ddd) const;
  double leg_s_ = 0.0;        // duration of one leg
  double turn_s_ = 8.0;
  double x0_ = 5.0, x1_ = 0.0;
  double duration_s_ = 0.0;
  double path_length_m_ = 0.0;
  std::vector<double> leg_s_table_;  // arc length flown in a leg, every kTableStep
  std::vector<double> x_of_s_;       // centerline x at every kArcStep of arc length from x0_
  double x_at_arc(double s) const;
};

}  // namespace rivermap::sim
