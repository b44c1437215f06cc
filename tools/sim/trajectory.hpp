// The vehicle's flight along the river: hover 2 s, fly the centerline
// downstream (+x), and for river2km turn on the spot and fly back. Speed
// 1.5-4.5 m/s with quintic ramps, height 2.5-5.5 m above the water, yaw along
// the course, roll and pitch from the commanded acceleration (a multirotor's
// thrust points along a + g). Speed is along the centerline's arc length.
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

class Trajectory {
 public:
  Trajectory(const World& world, bool out_and_back, std::uint64_t seed);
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
