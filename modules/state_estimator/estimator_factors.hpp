// rivermap::state_estimator — the sliding-window estimator's factors for the
// sparse LM (sparse_lm.hpp): visual-odometry relative pose, preintegrated
// gyro rotation, gyro-bias random walk, accelerometer-as-inclinometer, GPS
// position, altimeter height above the water, and the pose + bias prior
// (start prior / marginalization prior).
//
// Frames: world = local ENU (z up, gravity (0, 0, -9.80665) m/s^2), body =
// FRD. A pose variable is T_world_body (Se3Manifold, [tx ty tz qx qy qz qw],
// tangent [dt; dtheta] on the right: R' = R Exp(dtheta), t' = t + R dt). A
// gyro bias variable is EuclideanManifold(3) [rad/s], body frame.
//
// Whitening: every factor whitens internally. Its measurement holds an
// upper-triangular sqrt_information S (S^T S = information) and the residual
// and Jacobians it returns are S * raw; add these factors to the Problem with
// IDENTITY information.
//
// Fixed sparsity: every measurement has `bool active`. An inactive factor
// writes a zero residual and zero Jacobians and returns true, so that a
// sliding-window slot without a measurement keeps its place in the pattern.
// Measurements default to inactive (an empty slot); filling one sets
// active = true. measurement() gives in-place access (no allocation).
//
// evaluate() never allocates (fixed-size Eigen only) and returns false if a
// parameter, the residual or a Jacobian is not finite.
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Geometry>

#include "modules/state_estimator/se3.hpp"
#include "modules/state_estimator/sparse_lm.hpp"

namespace rivermap::state_estimator {

using Matrix9d = Eigen::Matrix<double, 9, 9>;
using Vector9d = Eigen::Matrix<double, 9, 1>;

// Relative asymmetry |C - C^T| / max|C| tolerated in a covariance (round-off
// of covariance propagation); beyond it the input is rejected.
inline constexpr double kCovarianceSymmetryTol = 1e-9;

// S (upper triangular) with S^T S = cov^-1, for a symmetric positive-definite
// covariance. Returns false (sqrt_info untouched) if cov is empty, not square,
// not finite, not symmetric or not positive definite. The fixed-size
// instantiation does not allocate.
//
// Method: with P the exchange (reversal) matrix, P cov P = L L^T (Cholesky),
// so cov = U U^T with U = P L P upper triangular, and S = U^-1 is upper
// triangular with S^T S = (U U^T)^-1 = cov^-1 (one factorization, no explicit
// inverse of cov).
template <int N>
bool sqrt_information_from_covariance(const Eigen::Matrix<double, N, N>& cov, Eigen::Matrix<double, N, N>& sqrt_info) {
  using Mat = Eigen::Matrix<double, N, N>;
  if (cov.rows() == 0 || cov.rows() != cov.cols() || !cov.allFinite()) return false;
  const double scale = cov.cwiseAbs().maxCoeff();
  if (!((cov - cov.transpose()).cwiseAbs().maxCoeff() <= kCovarianceSymmetryTol * scale)) return false;
  const Mat reversed = cov.reverse();
  const Eigen::LLT<Mat> llt(reversed);
  if (llt.info() != Eigen::Success) return false;
  const Mat lower = llt.matrixL();
  const Mat upper = lower.reverse();
  const Mat s = upper.template triangularView<Eigen::Upper>().solve(Mat::Identity(cov.rows(), cov.cols()));
  if (!s.allFinite()) return false;
  sqrt_info = s;
  return true;
}

// The same for any dense matrix expression (allocates: not for hot paths).
// sqrt_info must already have cov's size.
bool sqrt_information_from_covariance(const Eigen::Ref<const Eigen::MatrixXd>& cov,
                                      Eigen::Ref<Eigen::MatrixXd> sqrt_info);

// ---------------------------------------------------------------------------
// 1. Visual-odometry relative pose. Variables (pose_i, pose_j).
// Z = T_body_i_body_j; residual (6) = S * pose_graph_residual(T_i, T_j, Z)
// (pose_graph.hpp: E = Z^-1 T_i^-1 T_j, r = [t_E; 2 vec(q_E)], w >= 0).
// (Named Vo...: pose_graph.hpp already defines RelativePoseFactor, the
// unwhitened g2o edge, in this namespace.)
struct RelativePoseMeasurement {
  Eigen::Vector3d translation_m = Eigen::Vector3d::Zero();         // of body_j in body_i
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();     // body_i <- body_j
  Matrix6d sqrt_information = Matrix6d::Identity();                 // (translation, rotation)
  bool active = false;
};

class VoRelativePoseFactor final : public Factor {
 public:
  static constexpr int kResidualDim = 6;
  VoRelativePoseFactor() = default;
  explicit VoRelativePoseFactor(const RelativePoseMeasurement& m) : m_(m) {}
  int residual_dim() const override { return kResidualDim; }
  bool evaluate(const double* const* params, double* residual, double* const* jacobians) const override;
  RelativePoseMeasurement& measurement() { return m_; }
  const RelativePoseMeasurement& measurement() const { return m_; }

 private:
  RelativePoseMeasurement m_;
};

// ---------------------------------------------------------------------------
// 2. Preintegrated gyro rotation (gyro_preintegration.hpp fills it).
// Variables (pose_i, pose_j, bias_i). With the first-order bias correction
// dR(b) = dR(b_hat) Exp(J_b (b - b_hat)):
//   r = S Log( dR(b_i)^T R_i^T R_j )   (3, rad).
// Jacobians (E = dR(b_i)^T R_i^T R_j, phi_b = J_b (b_i - b_hat), r_raw = Log E):
//   d/dtheta_i = -Jr^-1(r_raw) R_j^T R_i,  d/dtheta_j = Jr^-1(r_raw),
//   d/db_i     = -Jr^-1(r_raw) E^T Jr(phi_b) J_b,  translations: 0.
struct GyroRotationMeasurement {
  Eigen::Quaterniond delta_q = Eigen::Quaterniond::Identity();  // body_i <- body_j at bias_hat
  Eigen::Vector3d bias_hat_rad_s = Eigen::Vector3d::Zero();     // linearization bias
  Eigen::Matrix3d d_rotation_d_bias = Eigen::Matrix3d::Zero();  // J_b [rad / (rad/s)] = [s]
  Eigen::Matrix3d sqrt_information = Eigen::Matrix3d::Identity();
  bool active = false;
};

class GyroRotationFactor final : public Factor {
 public:
  static constexpr int kResidualDim = 3;
  GyroRotationFactor() = default;
  explicit GyroRotationFactor(const GyroRotationMeasurement& m) : m_(m) {}
  int residual_dim() const override { return kResidualDim; }
  bool evaluate(const double* const* params, double* residual, double* const* jacobians) const override;
  GyroRotationMeasurement& measurement() { return m_; }
  const GyroRotationMeasurement& measurement() const { return m_; }

 private:
  GyroRotationMeasurement m_;
};

// ---------------------------------------------------------------------------
// 3. Gyro-bias random walk. Variables (bias_i, bias_j): r = S (b_j - b_i).
// For a random walk of density sigma_bw [rad/s^2/sqrt(Hz)] over dt seconds,
// S = I / (sigma_bw sqrt(dt)).
struct BiasRandomWalkMeasurement {
  Eigen::Matrix3d sqrt_information = Eigen::Matrix3d::Identity();
  bool active = false;
};

class BiasRandomWalkFactor final : public Factor {
 public:
  static constexpr int kResidualDim = 3;
  BiasRandomWalkFactor() = default;
  explicit BiasRandomWalkFactor(const BiasRandomWalkMeasurement& m) : m_(m) {}
  int residual_dim() const override { return kResidualDim; }
  bool evaluate(const double* const* params, double* residual, double* const* jacobians) const override;
  BiasRandomWalkMeasurement& measurement() { return m_; }
  const BiasRandomWalkMeasurement& measurement() const { return m_; }

 private:
  BiasRandomWalkMeasurement m_;
};

// ---------------------------------------------------------------------------
// 4. Accelerometer as inclinometer (roll and pitch; yaw unobservable).
// Variable (pose). An unaccelerated accelerometer reads f = -R^T g_world, so
// the measured gravity direction in body is u = -f / |f|. Predicted
// g_b = R^T (0, 0, -1); r = S B^T g_b (2), B (3x2) an orthonormal basis of
// the plane orthogonal to u (computed by set_gravity_direction()).
// d r / d theta = S B^T [g_b]x; translation: 0. Rotations about world z
// (body direction -g_b) leave r unchanged. Note r = 0 also at g_b = -u (the
// antipodal, upside-down solution): initialize the attitude within 90 deg.
class InclinometerMeasurement {
 public:
  Eigen::Matrix2d sqrt_information = Eigen::Matrix2d::Identity();
  bool active = false;

  // Sets u = direction / |direction| and B. Returns false (unchanged) if the
  // input is not finite or its norm is below kMinGravityNorm.
  bool set_gravity_direction(const Eigen::Vector3d& direction_body);
  // From an accelerometer specific force [m/s^2] in body: u = -f / |f|.
  bool set_from_specific_force(const Eigen::Vector3d& specific_force_body_m_s2) {
    return set_gravity_direction(-specific_force_body_m_s2);
  }
  const Eigen::Vector3d& gravity_direction_body() const { return direction_; }
  const Eigen::Matrix<double, 3, 2>& basis() const { return basis_; }

  static constexpr double kMinGravityNorm = 1e-9;

 private:
  Eigen::Vector3d direction_ = -Eigen::Vector3d::UnitZ();
  Eigen::Matrix<double, 3, 2> basis_ = Eigen::Matrix<double, 3, 2>::Identity();
};

class InclinometerFactor final : public Factor {
 public:
  static constexpr int kResidualDim = 2;
  InclinometerFactor() = default;
  explicit InclinometerFactor(const InclinometerMeasurement& m) : m_(m) {}
  int residual_dim() const override { return kResidualDim; }
  bool evaluate(const double* const* params, double* residual, double* const* jacobians) const override;
  InclinometerMeasurement& measurement() { return m_; }
  const InclinometerMeasurement& measurement() const { return m_; }

 private:
  InclinometerMeasurement m_;
};

// ---------------------------------------------------------------------------
// 5. GPS antenna position. Variable (pose): r = S (t + R l - p) (3, m).
// d r / d dt = S R,  d r / d theta = -S R [l]x.
struct GpsPositionMeasurement {
  Eigen::Vector3d antenna_position_world_m = Eigen::Vector3d::Zero();  // p
  Eigen::Vector3d lever_arm_body_m = Eigen::Vector3d::Zero();          // l
  Eigen::Matrix3d sqrt_information = Eigen::Matrix3d::Identity();
  bool active = false;
};

class GpsPositionFactor final : public Factor {
 public:
  static constexpr int kResidualDim = 3;
  GpsPositionFactor() = default;
  explicit GpsPositionFactor(const GpsPositionMeasurement& m) : m_(m) {}
  int residual_dim() const override { return kResidualDim; }
  bool evaluate(const double* const* params, double* residual, double* const* jacobians) const override;
  GpsPositionMeasurement& measurement() { return m_; }
  const GpsPositionMeasurement& measurement() const { return m_; }

 private:
  GpsPositionMeasurement m_;
};

// ---------------------------------------------------------------------------
// 6. Altimeter (height of the sensor above the water surface). Variable
// (pose): r = s ((t + R l).z - water_level_z - h) (1, m).
struct AltimeterMeasurement {
  double height_above_water_m = 0.0;                            // h
  double water_level_z_m = 0.0;                                 // world z of the surface
  Eigen::Vector3d lever_arm_body_m = Eigen::Vector3d::Zero();   // l
  double sqrt_information = 1.0;                                // s = 1 / sigma [1/m]
  bool active = false;
};

class AltimeterFactor final : public Factor {
 public:
  static constexpr int kResidualDim = 1;
  AltimeterFactor() = default;
  explicit AltimeterFactor(const AltimeterMeasurement& m) : m_(m) {}
  int residual_dim() const override { return kResidualDim; }
  bool evaluate(const double* const* params, double* residual, double* const* jacobians) const override;
  AltimeterMeasurement& measurement() { return m_; }
  const AltimeterMeasurement& measurement() const { return m_; }

 private:
  AltimeterMeasurement m_;
};

// ---------------------------------------------------------------------------
// 7. Prior over one pose and one bias (start prior, or the marginalization
// prior of a sliding window). Variables (pose, bias):
//   d = [R_lin^T (t - t_lin); Log(R_lin^T R); b - b_lin]   (9),
//   r = S d + r0.
// S is any square root of the prior information (upper triangular from a
// Cholesky, or not). Exact Jacobians: d d_t / d dt = R_lin^T R,
// d d_theta / d theta = Jr^-1(Log(R_lin^T R)), d d_b / d b = I.
struct PosePriorMeasurement {
  Eigen::Vector3d t_lin_m = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q_lin = Eigen::Quaterniond::Identity();
  Eigen::Vector3d bias_lin_rad_s = Eigen::Vector3d::Zero();
  Matrix9d sqrt_information = Matrix9d::Identity();
  Vector9d r0 = Vector9d::Zero();
  bool active = false;
};

class PosePriorFactor final : public Factor {
 public:
  static constexpr int kResidualDim = 9;
  PosePriorFactor() = default;
  explicit PosePriorFactor(const PosePriorMeasurement& m) : m_(m) {}
  int residual_dim() const override { return kResidualDim; }
  bool evaluate(const double* const* params, double* residual, double* const* jacobians) const override;
  PosePriorMeasurement& measurement() { return m_; }
  const PosePriorMeasurement& measurement() const { return m_; }

 private:
  PosePriorMeasurement m_;
};

}  // namespace rivermap::state_estimator
