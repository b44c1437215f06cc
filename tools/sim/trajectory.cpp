#include "tools/sim/trajectory.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "tools/sim/rng.hpp"

namespace rivermap::sim {

namespace {
constexpr double kTwoPi = 2.0 * std::numbers::pi;
constexpr double kGravity = 9.80665;
constexpr double kTableStep = 0.001;   // [s] leg distance table resolution
constexpr double kRamp_s = 4.0;        // quintic ramp at each end of a leg
constexpr double kCruise = 3.0, kCruiseAmp = 1.5, kCruisePeriod = 40.0;   // [m/s], [s]
constexpr double kHeight = 4.0, kHeightAmp = 1.5, kHeightPeriod = 55.0;   // [m], [s]
constexpr double kRateStep = 5e-4;     // [s] half-step for the angular rate
constexpr double kEndMargin = 5.0;     // [m] legs stop this far from the world's ends
constexpr double kArcStep = 0.05;      // [m] arc-length table resolution

double smoother(double u) {
  u = std::clamp(u, 0.0, 1.0);
  return u * u * u * (u * (u * 6 - 15) + 10);
}
double smoother_d(double u) {
  if (u <= 0 || u >= 1) return 0.0;
  return 30 * u * u * (u - 1) * (u - 1);
}
double smoother_dd(double u) {
  if (u <= 0 || u >= 1) return 0.0;
  return 60 * u * (1 - u) * (1 - 2 * u);
}
}  // namespace

Trajectory::Trajectory(const World& world, bool out_and_back, std::uint64_t seed, double sway_s)
    : world_(world), out_and_back_(out_and_back), sway_s_(std::max(sway_s, 0.0)), start_s_(hover_s_ + sway_s_) {
  Rng rng(seed * 31 + 7);
  phase_v_ = rng.uniform(0, kTwoPi);
  phase_h_ = rng.uniform(0, kTwoPi);
  x1_ = world.length_m() - kEndMargin;
  // Arc length along the centerline from x0_ to x1_, tabulated x(s).
  x_of_s_.push_back(x0_);
  {
    double x = x0_;
    while (x < x1_) {
      // dx/ds = 1/sqrt(1 + c'^2), midpoint rule
      const double xm = x + 0.5 * kArcStep / std::sqrt(1.0 + std::pow(world.centerline_dy(x), 2));
      x += kArcStep / std::sqrt(1.0 + std::pow(world.centerline_dy(xm), 2));
      x_of_s_.push_back(x);  // the last step may pass x1_ by < kArcStep: the table stays uniform in s
    }
  }
  const double distance = static_cast<double>(x_of_s_.size() - 1) * kArcStep;
  // Leg duration: the T whose ramped speed integrates to the distance.
  auto flown = [&](double T) {
    leg_s_ = T;
    double d = 0.0;
    for (double t = 0; t < T; t += kTableStep) d += leg_speed(t + kTableStep / 2) * kTableStep;
    return d;
  };
  double lo = distance / (kCruise + kCruiseAmp), hi = distance / (kCruise - kCruiseAmp) + 2 * kRamp_s;
  for (int i = 0; i < 40; ++i) {
    const double mid = 0.5 * (lo + hi);
    (flown(mid) < distance ? lo : hi) = mid;
  }
  leg_s_ = hi;
  // Distance table, renormalised so that the leg ends exactly at x1_.
  const std::size_t n = static_cast<std::size_t>(std::ceil(leg_s_ / kTableStep)) + 2;
  leg_s_table_.resize(n);
  double d = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    leg_s_table_[i] = d;
    d += leg_speed((static_cast<double>(i) + 0.5) * kTableStep) * kTableStep;
  }
  // Scale so that the interpolated distance at the leg's end is exactly the
  // arc length (no jump into the turn or the final hover).
  const double f_end = leg_s_ / kTableStep;
  const std::size_t i_end = std::min(n - 2, static_cast<std::size_t>(f_end));
  const double d_end = leg_s_table_[i_end] + (f_end - static_cast<double>(i_end)) * (leg_s_table_[i_end + 1] - leg_s_table_[i_end]);
  const double scale = distance / d_end;
  for (double& v : leg_s_table_) v *= scale;
  duration_s_ = start_s_ + leg_s_ + (out_and_back_ ? turn_s_ + leg_s_ : 0.0) + hover_s_;
  path_length_m_ = distance * (out_and_back_ ? 2 : 1);
}

double Trajectory::leg_speed(double tau) const {
  const double cruise = kCruise + kCruiseAmp * std::sin(kTwoPi * tau / kCruisePeriod + phase_v_);
  return cruise * smoother(tau / kRamp_s) * smoother((leg_s_ - tau) / kRamp_s);
}

double Trajectory::leg_accel(double tau) const {
  const double w = kTwoPi / kCruisePeriod;
  const double cruise = kCruise + kCruiseAmp * std::sin(w * tau + phase_v_);
  const double cruise_d = kCruiseAmp * w * std::cos(w * tau + phase_v_);
  const double r1 = smoother(tau / kRamp_s), r2 = smoother((leg_s_ - tau) / kRamp_s);
  const double r1d = smoother_d(tau / kRamp_s) / kRamp_s, r2d = -smoother_d((leg_s_ - tau) / kRamp_s) / kRamp_s;
  return cruise_d * r1 * r2 + cruise * (r1d * r2 + r1 * r2d);
}

double Trajectory::x_at_arc(double s) const {
  const double f = std::clamp(s / kArcStep, 0.0, static_cast<double>(x_of_s_.size() - 1));
  const std::size_t i = std::min(x_of_s_.size() - 2, static_cast<std::size_t>(f));
  const double u = f - static_cast<double>(i);
  return x_of_s_[i] + u * (x_of_s_[i + 1] - x_of_s_[i]);
}

Trajectory::Kin Trajectory::kin(double t) const {
  auto leg_distance = [&](double tau) {
    const double f = std::clamp(tau, 0.0, leg_s_) / kTableStep;
    const std::size_t i = std::min(leg_s_table_.size() - 2, static_cast<std::size_t>(f));
    const double u = f - static_cast<double>(i);
    return leg_s_table_[i] + u * (leg_s_table_[i + 1] - leg_s_table_[i]);
  };
  // Arc-length speed v and acceleration a to east-coordinate derivatives.
  auto along = [&](double x, double v, double a, double yaw_off) {
    const double cd = world_.centerline_dy(x), cdd = world_.centerline_ddy(x);
    const double k = 1.0 / std::sqrt(1.0 + cd * cd);
    const double xd = v * k;
    const double xdd = a * k - v * cd * cdd * xd * k * k * k;
    return Kin{x, xd, xdd, yaw_off, 0};
  };
  const double total_arc = static_cast<double>(x_of_s_.size() - 1) * kArcStep;
  double tau = t - start_s_;
  if (tau < 0) return {x0_, 0, 0, 0, 0};
  if (tau < leg_s_) return along(x_at_arc(leg_distance(tau)), leg_speed(tau), leg_accel(tau), 0);
  tau -= leg_s_;
  if (!out_and_back_) return {x1_, 0, 0, 0, 0};
  if (tau < turn_s_) {
    const double u = tau / turn_s_;
    return {x1_, 0, 0, std::numbers::pi * smoother(u), std::numbers::pi * smoother_d(u) / turn_s_};
  }
  tau -= turn_s_;
  if (tau < leg_s_) {
    return along(x_at_arc(total_arc - leg_distance(tau)), -leg_speed(tau), -leg_accel(tau), std::numbers::pi);
  }
  return {x0_, 0, 0, std::numbers::pi, 0};
}

void Trajectory::full(double t, Vec3& p, Vec3& v, Vec3& a, Eigen::Quaterniond& q) const {
  const Kin k = kin(t);
  const double c = world_.centerline_y(k.x), cd = world_.centerline_dy(k.x), cdd = world_.centerline_ddy(k.x);
  const double wh = kTwoPi / kHeightPeriod;
  const double h = kHeight + kHeightAmp * std::sin(wh * t + phase_h_);
  const double hd = kHeightAmp * wh * std::cos(wh * t + phase_h_);
  const double hdd = -kHeightAmp * wh * wh * std::sin(wh * t + phase_h_);
  p = Vec3(k.x, c, h);
  v = Vec3(k.xd, cd * k.xd, hd);
  a = Vec3(k.xdd, cdd * k.xd * k.xd + cd * k.xdd, hdd);
  if (sway_s_ > 0) {
    Vec3 d, dd, ddd;
    sway(t, d, dd, ddd);
    p += d, v += dd, a += ddd;
  }
  // Yaw along the course (ENU heading), roll/pitch from the thrust direction.
  const double yaw = std::atan(cd) + k.yaw_offset;
  const Vec3 thrust = (a + Vec3(0, 0, kGravity)).normalized();  // body up (FLU z)
  const Vec3 heading(std::cos(yaw), std::sin(yaw), 0.0);
  const Vec3 left = thrust.cross(heading).normalized();
  const Vec3 fwd = left.cross(thrust);
  Eigen::Matrix3d r_flu;
  r_flu.col(0) = fwd;
  r_flu.col(1) = left;
  r_flu.col(2) = thrust;
  // FRD body = FLU with y and z flipped.
  const Eigen::Matrix3d r_frd = r_flu * Eigen::Vector3d(1, -1, -1).asDiagonal();
  q = Eigen::Quaterniond(r_frd).normalized();
}

void Trajectory::sway(double t, Vec3& d, Vec3& dd, Vec3& ddd) const {
  d = dd = ddd = Vec3::Zero();
  const double tau = t - hover_s_;
  if (sway_s_ <= 0 || tau <= 0 || tau >= sway_s_) return;
  // Envelope e(u) = r(u / f) r((1 - u) / f), r = smoother, u = tau / sway_s_.
  const double f = kSwayRampFraction, u = tau / sway_s_;
  const double a = u / f, b = (1 - u) / f;
  const double ra = smoother(a), rb = smoother(b), rad = smoother_d(a), rbd = smoother_d(b);
  const double e = ra * rb;
  const double e1 = (rad * rb - ra * rbd) / (f * sway_s_);                                              // de/dtau
  const double e2 = (smoother_dd(a) * rb - 2 * rad * rbd + ra * smoother_dd(b)) / (f * f * sway_s_ * sway_s_);  // d2e/dtau2
  // The hover heads about downstream (+x): roll from north, pitch from east.
  const auto axis = [&](double amp, double period, double& s0, double& s1, double& s2) {
    const double w = kTwoPi / period, sn = std::sin(w * tau), cs = std::cos(w * tau);
    s0 = amp * e * sn;
    s1 = amp * (e1 * sn + e * w * cs);
    s2 = amp * (e2 * sn + 2 * e1 * w * cs - e * w * w * sn);
  };
  axis(kSwayPitchAmp_m, kSwayPitchPeriod_s, d.x(), dd.x(), ddd.x());
  axis(kSwayRollAmp_m, kSwayRollPeriod_s, d.y(), dd.y(), ddd.y());
}

void Trajectory::pose(double t, Vec3& p, Eigen::Quaterniond& q) const {
  Vec3 v, a;
  full(t, p, v, a, q);
}

VehicleState Trajectory::state(double t) const {
  VehicleState s;
  full(t, s.p, s.v, s.a, s.q);
  Vec3 p0, v0, a0, p1, v1, a1;
  Eigen::Quaterniond q0, q1;
  full(t - kRateStep, p0, v0, a0, q0);
  full(t + kRateStep, p1, v1, a1, q1);
  const Eigen::AngleAxisd d(q0.conjugate() * q1);  // body-frame rotation over 2*kRateStep
  s.w_body = d.axis() * d.angle() / (2 * kRateStep);
  return s;
}

}  // namespace rivermap::sim
