// rivermap::state_estimator — minimal SE(3) / SO(3) helpers on Eigen for the
// graph estimator (header only).
//
// Conventions:
//   - A pose T_a_b = (q, t) maps points of frame b into frame a:
//     p_a = R(q) p_b + t, with t [m] and q a unit quaternion (Eigen order
//     w, x, y, z internally; the g2o files store qx qy qz qw).
//   - Rotation vectors phi [rad] (axis * angle), Exp / Log of SO(3).
//   - The local (tangent) coordinates of a pose used by the optimizer are
//     delta = [dt (3, m); dtheta (3, rad)] (translation first), applied on the
//     RIGHT:  T (+) delta = T * D(delta),  D(delta) = (Exp(dtheta), dt), i.e.
//       R' = R Exp(dtheta),  t' = t + R dt.
//     This is the product retraction of SO(3) x R^3 expressed in the body
//     frame; it equals T * Exp_SE3(delta) to first order (it is not the
//     coupled SE(3) exponential, which would multiply dt by V(dtheta)). Any
//     retraction with identity first derivative gives the same optimum.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>

namespace rivermap::state_estimator {

using Vector6d = Eigen::Matrix<double, 6, 1>;
using Matrix6d = Eigen::Matrix<double, 6, 6>;

// Below this rotation angle [rad] Exp / Log / Jacobians use Taylor series
// (the closed forms divide by theta or theta^2).
inline constexpr double kSmallAngleRad = 1e-5;

inline Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0.0, -v.z(), v.y(), v.z(), 0.0, -v.x(), -v.y(), v.x(), 0.0;
  return m;
}

// Exp: rotation vector [rad] -> unit quaternion.
inline Eigen::Quaterniond so3_exp(const Eigen::Vector3d& phi_rad) {
  const double theta2 = phi_rad.squaredNorm();
  const double theta = std::sqrt(theta2);
  double w = 0.0;
  double k = 0.0;  // sin(theta/2) / theta
  if (theta < kSmallAngleRad) {
    // cos(x/2) = 1 - x^2/8 + ..., sin(x/2)/x = 1/2 - x^2/48 + ...
    w = 1.0 - theta2 / 8.0;
    k = 0.5 - theta2 / 48.0;
  } else {
    w = std::cos(0.5 * theta);
    k = std::sin(0.5 * theta) / theta;
  }
  Eigen::Quaterniond q(w, k * phi_rad.x(), k * phi_rad.y(), k * phi_rad.z());
  q.normalize();
  return q;
}

// Log: unit quaternion -> rotation vector [rad], angle in [0, pi]
// (q and -q give the same result).
inline Eigen::Vector3d so3_log(const Eigen::Quaterniond& q_in) {
  Eigen::Quaterniond q = q_in;
  if (q.w() < 0.0) q.coeffs() = -q.coeffs();
  const Eigen::Vector3d v = q.vec();
  const double s = v.norm();  // sin(theta/2)
  const double w = q.w();     // cos(theta/2) >= 0
  if (s < 0.5 * kSmallAngleRad) {
    // theta = 2 atan2(s, w) ~ 2 s / w (1 - s^2 / (3 w^2)); phi = theta v / s.
    return (2.0 / w) * (1.0 - s * s / (3.0 * w * w)) * v;
  }
  // atan2 stays accurate near pi (w -> 0), unlike acos(w).
  const double theta = 2.0 * std::atan2(s, w);
  return (theta / s) * v;
}

// Right Jacobian of SO(3): Exp(phi + d) ~ Exp(phi) Exp(Jr(phi) d).
inline Eigen::Matrix3d so3_right_jacobian(const Eigen::Vector3d& phi_rad) {
  const double theta2 = phi_rad.squaredNorm();
  const Eigen::Matrix3d k = skew(phi_rad);
  if (theta2 < kSmallAngleRad * kSmallAngleRad) {
    return Eigen::Matrix3d::Identity() - 0.5 * k + (1.0 / 6.0) * k * k;
  }
  const double theta = std::sqrt(theta2);
  return Eigen::Matrix3d::Identity() - ((1.0 - std::cos(theta)) / theta2) * k +
         ((theta - std::sin(theta)) / (theta2 * theta)) * k * k;
}

// Inverse of the right Jacobian of SO(3).
inline Eigen::Matrix3d so3_right_jacobian_inverse(const Eigen::Vector3d& phi_rad) {
  const double theta2 = phi_rad.squaredNorm();
  const Eigen::Matrix3d k = skew(phi_rad);
  if (theta2 < kSmallAngleRad * kSmallAngleRad) {
    return Eigen::Matrix3d::Identity() + 0.5 * k + (1.0 / 12.0) * k * k;
  }
  const double theta = std::sqrt(theta2);
  // (1 + cos x) / (x sin x) written as cot(x/2) / x: finite at x = pi.
  const double c = 1.0 / theta2 - std::cos(0.5 * theta) / (2.0 * theta * std::sin(0.5 * theta));
  return Eigen::Matrix3d::Identity() + 0.5 * k + c * k * k;
}

// A rigid transform T_a_b (see the conventions above).
struct Se3 {
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();
  Eigen::Vector3d t_m = Eigen::Vector3d::Zero();

  static Se3 identity() { return Se3{}; }
  Eigen::Matrix3d rotation() const { return q.toRotationMatrix(); }
  Se3 inverse() const {
    const Eigen::Quaterniond qi = q.conjugate();
    return Se3{qi, -(qi * t_m)};
  }
  Se3 operator*(const Se3& o) const { return Se3{(q * o.q).normalized(), q * o.t_m + t_m}; }
  Eigen::Vector3d operator*(const Eigen::Vector3d& p) const { return q * p + t_m; }
};

// T (+) delta, delta = [dt (m); dtheta (rad)] on the right (see above).
inline Se3 se3_plus(const Se3& t, const Vector6d& delta) {
  return Se3{(t.q * so3_exp(delta.tail<3>())).normalized(), t.t_m + t.q * delta.head<3>()};
}

// The inverse of se3_plus: delta such that a (+) delta = b.
inline Vector6d se3_minus(const Se3& b, const Se3& a) {
  const Se3 d = a.inverse() * b;
  Vector6d out;
  out.head<3>() = d.t_m;
  out.tail<3>() = so3_log(d.q);
  return out;
}

// The coupled SE(3) exponential on [rho (m); phi (rad)]:
// Exp(xi) = (Exp(phi), V(phi) rho), V = Jl(phi) = Jr(-phi).
inline Se3 se3_exp(const Vector6d& xi) {
  const Eigen::Vector3d phi = xi.tail<3>();
  return Se3{so3_exp(phi), so3_right_jacobian(-phi) * xi.head<3>()};
}

// The SE(3) logarithm, inverse of se3_exp (rotation angle in [0, pi]).
inline Vector6d se3_log(const Se3& t) {
  const Eigen::Vector3d phi = so3_log(t.q);
  Vector6d xi;
  xi.head<3>() = so3_right_jacobian_inverse(-phi) * t.t_m;
  xi.tail<3>() = phi;
  return xi;
}

}  // namespace rivermap::state_estimator
