// The estimator's whitened factors (see estimator_factors.hpp).
#include "modules/state_estimator/estimator_factors.hpp"

#include <cmath>

#include "modules/state_estimator/pose_graph.hpp"

namespace rivermap::state_estimator {
namespace {

constexpr int kPoseTangent = Se3Manifold::kTangent;
constexpr int kPoseAmbient = Se3Manifold::kAmbient;
constexpr int kBiasDim = 3;

bool all_finite(const double* p, int n) {
  for (int k = 0; k < n; ++k) {
    if (!std::isfinite(p[k])) return false;
  }
  return true;
}

bool wants(double* const* jacobians, int k) { return jacobians != nullptr && jacobians[k] != nullptr; }

// Writes an M x N Jacobian row-major into the solver's buffer (Eigen's
// default storage is column-major). Returns whether it is finite.
template <int M, int N>
bool write_jacobian(double* out, const Eigen::Matrix<double, M, N>& j) {
  Eigen::Map<Eigen::Matrix<double, M, N, Eigen::RowMajor>>{out} = j;
  return j.allFinite();
}

template <int M>
bool write_residual(double* out, const Eigen::Matrix<double, M, 1>& r) {
  Eigen::Map<Eigen::Matrix<double, M, 1>>{out} = r;
  return r.allFinite();
}

// An inactive factor: zero residual (m) and zero Jacobians (m x tangent[k]).
void write_inactive(int m, const int* tangents, int variable_count, double* residual, double* const* jacobians) {
  for (int i = 0; i < m; ++i) residual[i] = 0.0;
  for (int k = 0; k < variable_count; ++k) {
    if (!wants(jacobians, k)) continue;
    for (int i = 0; i < m * tangents[k]; ++i) jacobians[k][i] = 0.0;
  }
}

// The pose's rotation with the stored quaternion normalized (the manifold
// keeps it unit; this guards against drift in externally set values).
// False if the parameters are not finite or the quaternion is zero.
bool read_pose(const double* p, Se3& pose) {
  if (!all_finite(p, kPoseAmbient)) return false;
  pose = se3_from_params(p);
  const double norm = pose.q.norm();
  if (!(norm > 0.0)) return false;
  pose.q.coeffs() /= norm;
  return true;
}

}  // namespace

bool sqrt_information_from_covariance(const Eigen::Ref<const Eigen::MatrixXd>& cov,
                                      Eigen::Ref<Eigen::MatrixXd> sqrt_info) {
  if (sqrt_info.rows() != cov.rows() || sqrt_info.cols() != cov.cols()) return false;
  const Eigen::MatrixXd c = cov;
  Eigen::MatrixXd s;
  if (!sqrt_information_from_covariance<Eigen::Dynamic>(c, s)) return false;
  sqrt_info = s;
  return true;
}

// --- 1. VO relative pose -----------------------------------------------------

bool VoRelativePoseFactor::evaluate(const double* const* params, double* residual, double* const* jacobians) const {
  if (!m_.active) {
    constexpr int kTangents[2] = {kPoseTangent, kPoseTangent};
    write_inactive(kResidualDim, kTangents, 2, residual, jacobians);
    return true;
  }
  Se3 t_i;
  Se3 t_j;
  if (!read_pose(params[0], t_i) || !read_pose(params[1], t_j)) return false;
  const Se3 z{m_.rotation.normalized(), m_.translation_m};
  Matrix6d j_i;
  Matrix6d j_j;
  const bool want_i = wants(jacobians, 0);
  const bool want_j = wants(jacobians, 1);
  const Vector6d r = pose_graph_residual(t_i, t_j, z, want_i ? &j_i : nullptr, want_j ? &j_j : nullptr);
  bool ok = write_residual<kResidualDim>(residual, m_.sqrt_information * r);
  if (want_i) ok = write_jacobian<kResidualDim, kPoseTangent>(jacobians[0], m_.sqrt_information * j_i) && ok;
  if (want_j) ok = write_jacobian<kResidualDim, kPoseTangent>(jacobians[1], m_.sqrt_information * j_j) && ok;
  return ok;
}

// --- 2. Preintegrated gyro rotation ----------------------------------------------

bool GyroRotationFactor::evaluate(const double* const* params, double* residual, double* const* jacobians) const {
  if (!m_.active) {
    constexpr int kTangents[3] = {kPoseTangent, kPoseTangent, kBiasDim};
    write_inactive(kResidualDim, kTangents, 3, residual, jacobians);
    return true;
  }
  Se3 t_i;
  Se3 t_j;
  if (!read_pose(params[0], t_i) || !read_pose(params[1], t_j) || !all_finite(params[2], kBiasDim)) return false;
  const Eigen::Vector3d bias(params[2][0], params[2][1], params[2][2]);
  const Eigen::Vector3d phi_b = m_.d_rotation_d_bias * (bias - m_.bias_hat_rad_s);
  const Eigen::Quaterniond delta_corrected = m_.delta_q.normalized() * so3_exp(phi_b);
  const Eigen::Quaterniond q_ij = t_i.q.conjugate() * t_j.q;
  const Eigen::Quaterniond e = delta_corrected.conjugate() * q_ij;
  const Eigen::Vector3d r = so3_log(e);
  bool ok = write_residual<kResidualDim>(residual, m_.sqrt_information * r);
  if (!wants(jacobians, 0) && !wants(jacobians, 1) && !wants(jacobians, 2)) return ok;
  const Eigen::Matrix3d jr_inv = so3_right_jacobian_inverse(r);
  if (wants(jacobians, 0)) {
    Eigen::Matrix<double, kResidualDim, kPoseTangent> j = Eigen::Matrix<double, kResidualDim, kPoseTangent>::Zero();
    j.rightCols<3>() = -m_.sqrt_information * jr_inv * q_ij.conjugate().toRotationMatrix();
    ok = write_jacobian(jacobians[0], j) && ok;
  }
  if (wants(jacobians, 1)) {
    Eigen::Matrix<double, kResidualDim, kPoseTangent> j = Eigen::Matrix<double, kResidualDim, kPoseTangent>::Zero();
    j.rightCols<3>() = m_.sqrt_information * jr_inv;
    ok = write_jacobian(jacobians[1], j) && ok;
  }
  if (wants(jacobians, 2)) {
    const Eigen::Matrix3d j = -m_.sqrt_information * jr_inv * e.conjugate().toRotationMatrix() *
                              so3_right_jacobian(phi_b) * m_.d_rotation_d_bias;
    ok = write_jacobian(jacobians[2], j) && ok;
  }
  return ok;
}

// --- 3. Bias random walk -----------------------------------------------------

bool BiasRandomWalkFactor::evaluate(const double* const* params, double* residual, double* const* jacobians) const {
  if (!m_.active) {
    constexpr int kTangents[2] = {kBiasDim, kBiasDim};
    write_inactive(kResidualDim, kTangents, 2, residual, jacobians);
    return true;
  }
  if (!all_finite(params[0], kBiasDim) || !all_finite(params[1], kBiasDim)) return false;
  const Eigen::Vector3d b_i(params[0][0], params[0][1], params[0][2]);
  const Eigen::Vector3d b_j(params[1][0], params[1][1], params[1][2]);
  bool ok = write_residual<kResidualDim>(residual, m_.sqrt_information * (b_j - b_i));
  if (wants(jacobians, 0)) ok = write_jacobian<3, 3>(jacobians[0], -m_.sqrt_information) && ok;
  if (wants(jacobians, 1)) ok = write_jacobian<3, 3>(jacobians[1], m_.sqrt_information) && ok;
  return ok;
}

// --- 4. Inclinometer ---------------------------------------------------------

bool InclinometerMeasurement::set_gravity_direction(const Eigen::Vector3d& direction_body) {
  if (!direction_body.allFinite()) return false;
  const double norm = direction_body.norm();
  if (!(norm >= kMinGravityNorm)) return false;
  const Eigen::Vector3d u = direction_body / norm;
  // Cross with the coordinate axis least aligned with u: |u x e_k| >= sqrt(2/3).
  Eigen::Index k_min = 0;
  u.cwiseAbs().minCoeff(&k_min);
  const Eigen::Vector3d b1 = u.cross(Eigen::Vector3d::Unit(k_min)).normalized();
  const Eigen::Vector3d b2 = u.cross(b1);
  direction_ = u;
  basis_.col(0) = b1;
  basis_.col(1) = b2;
  return true;
}

bool InclinometerFactor::evaluate(const double* const* params, double* residual, double* const* jacobians) const {
  if (!m_.active) {
    constexpr int kTangents[1] = {kPoseTangent};
    write_inactive(kResidualDim, kTangents, 1, residual, jacobians);
    return true;
  }
  Se3 pose;
  if (!read_pose(params[0], pose)) return false;
  // g_b = R^T (0, 0, -1): the world "down" unit vector seen in body.
  const Eigen::Vector3d g_b = pose.q.conjugate() * (-Eigen::Vector3d::UnitZ());
  const Eigen::Matrix<double, kResidualDim, 3> sbt = m_.sqrt_information * m_.basis().transpose();
  bool ok = write_residual<kResidualDim>(residual, sbt * g_b);
  if (wants(jacobians, 0)) {
    // R Exp(dtheta): g_b' = Exp(-dtheta) g_b ~ g_b + [g_b]x dtheta.
    Eigen::Matrix<double, kResidualDim, kPoseTangent> j = Eigen::Matrix<double, kResidualDim, kPoseTangent>::Zero();
    j.rightCols<3>() = sbt * skew(g_b);
    ok = write_jacobian(jacobians[0], j) && ok;
  }
  return ok;
}

// --- 5. GPS position ---------------------------------------------------------

bool GpsPositionFactor::evaluate(const double* const* params, double* residual, double* const* jacobians) const {
  if (!m_.active) {
    constexpr int kTangents[1] = {kPoseTangent};
    write_inactive(kResidualDim, kTangents, 1, residual, jacobians);
    return true;
  }
  Se3 pose;
  if (!read_pose(params[0], pose)) return false;
  const Eigen::Matrix3d rot = pose.rotation();
  const Eigen::Vector3d predicted = pose.t_m + rot * m_.lever_arm_body_m;
  bool ok = write_residual<kResidualDim>(residual, m_.sqrt_information * (predicted - m_.antenna_position_world_m));
  if (wants(jacobians, 0)) {
    Eigen::Matrix<double, kResidualDim, kPoseTangent> j;
    j.leftCols<3>() = m_.sqrt_information * rot;
    j.rightCols<3>() = -m_.sqrt_information * rot * skew(m_.lever_arm_body_m);
    ok = write_jacobian(jacobians[0], j) && ok;
  }
  return ok;
}

// --- 6. Altimeter ------------------------------------------------------------

bool AltimeterFactor::evaluate(const double* const* params, double* residual, double* const* jacobians) const {
  if (!m_.active) {
    constexpr int kTangents[1] = {kPoseTangent};
    write_inactive(kResidualDim, kTangents, 1, residual, jacobians);
    return true;
  }
  Se3 pose;
  if (!read_pose(params[0], pose)) return false;
  const Eigen::Matrix3d rot = pose.rotation();
  const double sensor_z_m = pose.t_m.z() + rot.row(2).dot(m_.lever_arm_body_m);
  const double s = m_.sqrt_information;
  residual[0] = s * (sensor_z_m - m_.water_level_z_m - m_.height_above_water_m);
  bool ok = std::isfinite(residual[0]);
  if (wants(jacobians, 0)) {
    // The z row of the GPS-style Jacobian [R, -R [l]x].
    Eigen::Matrix<double, kResidualDim, kPoseTangent> j;
    j.leftCols<3>() = s * rot.row(2);
    j.rightCols<3>() = -s * rot.row(2) * skew(m_.lever_arm_body_m);
    ok = write_jacobian(jacobians[0], j) && ok;
  }
  return ok;
}

// --- 7. Pose + bias prior ----------------------------------------------------

bool PosePriorFactor::evaluate(const double* const* params, double* residual, double* const* jacobians) const {
  if (!m_.active) {
    constexpr int kTangents[2] = {kPoseTangent, kBiasDim};
    write_inactive(kResidualDim, kTangents, 2, residual, jacobians);
    return true;
  }
  Se3 pose;
  if (!read_pose(params[0], pose) || !all_finite(params[1], kBiasDim)) return false;
  const Eigen::Vector3d bias(params[1][0], params[1][1], params[1][2]);
  const Eigen::Quaterniond q_lin = m_.q_lin.normalized();
  const Eigen::Quaterniond q_lin_inv = q_lin.conjugate();
  const Eigen::Quaterniond q_rel = q_lin_inv * pose.q;  // R_lin^T R
  Vector9d d;
  d.head<3>() = q_lin_inv * (pose.t_m - m_.t_lin_m);
  d.segment<3>(3) = so3_log(q_rel);
  d.tail<3>() = bias - m_.bias_lin_rad_s;
  bool ok = write_residual<kResidualDim>(residual, m_.sqrt_information * d + m_.r0);
  if (wants(jacobians, 0)) {
    Eigen::Matrix<double, kResidualDim, kPoseTangent> j;
    j.leftCols<3>() = m_.sqrt_information.leftCols<3>() * q_rel.toRotationMatrix();
    j.rightCols<3>() = m_.sqrt_information.middleCols<3>(3) * so3_right_jacobian_inverse(d.segment<3>(3));
    ok = write_jacobian(jacobians[0], j) && ok;
  }
  if (wants(jacobians, 1)) {
    const Eigen::Matrix<double, kResidualDim, kBiasDim> j = m_.sqrt_information.rightCols<3>();
    ok = write_jacobian(jacobians[1], j) && ok;
  }
  return ok;
}

}  // namespace rivermap::state_estimator
