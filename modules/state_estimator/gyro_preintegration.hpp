// rivermap::state_estimator — gyro preintegration between two keyframes
// (rotation part of Forster et al., "On-Manifold Preintegration for Real-Time
// Visual-Inertial Odometry", IEEE T-RO 2017), producing the measurement of a
// GyroRotationFactor (estimator_factors.hpp).
//
// Model: omega_meas = omega_true + b + eta, b the (slowly varying) body-frame
// bias, eta white noise of continuous density sigma_g [rad/s/sqrt(Hz)]. A
// sample held for dt seconds averages eta over dt: its discrete covariance is
// Sigma_eta = sigma_g^2 / dt I [(rad/s)^2] per axis.
//
// Propagation per sample (right perturbation), w = (omega - b_hat) dt:
//   dR    <- dR Exp(w)
//   J_b   <- Exp(w)^T J_b - Jr(w) dt                 (d dR / d b, Exp(J_b db))
//   Sigma <- Exp(w)^T Sigma Exp(w) + Jr(w) Sigma_eta Jr(w)^T dt^2
// (the last term is sigma_g^2 dt Jr Jr^T: a sample of zero rotation adds
// sigma_g^2 dt per axis, so Sigma = sigma_g^2 T I after T seconds at rest).
// Fixed memory; add() does not allocate.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>

#include "modules/state_estimator/estimator_factors.hpp"
#include "platform/core/status.hpp"

namespace rivermap::state_estimator {

struct GyroPreintegrationConfig {
  double gyro_noise_density_rad_s_sqrt_hz = 1e-3;  // sigma_g, continuous
  double max_dt_s = 0.05;                          // longer sample gaps are rejected
};

class GyroPreintegrator {
 public:
  // The config must pass validate() (a non-positive or NaN max_dt_s rejects
  // every sample).
  explicit GyroPreintegrator(const GyroPreintegrationConfig& config = {}) : config_(config) {}

  // kInvalidArgument unless sigma_g is finite and >= 0 and max_dt_s finite and > 0.
  static Status validate(const GyroPreintegrationConfig& config);

  // Starts a new interval at the linearization bias b_hat [rad/s] (body).
  void reset(const Eigen::Vector3d& bias_hat_rad_s);
  // Integrates one sample of body rate [rad/s] held for dt_s. Returns false
  // and leaves the state unchanged if omega is not finite or dt_s is not
  // finite, <= 0 or > max_dt_s.
  bool add(const Eigen::Vector3d& omega_body_rad_s, double dt_s);

  const Eigen::Quaterniond& delta_q() const { return delta_q_; }             // body_i <- body_j
  const Eigen::Matrix3d& d_rotation_d_bias() const { return d_rotation_d_bias_; }  // J_b [s]
  const Eigen::Matrix3d& covariance() const { return covariance_; }          // of Log(dR) [rad^2]
  const Eigen::Vector3d& bias_hat_rad_s() const { return bias_hat_rad_s_; }
  double integrated_time_s() const { return integrated_time_s_; }
  std::int64_t sample_count() const { return sample_count_; }
  const GyroPreintegrationConfig& config() const { return config_; }

  // Writes the current interval into a factor measurement in place: delta_q,
  // bias_hat, J_b and sqrt_information from the covariance. Without samples
  // (or with sigma_g = 0, i.e. a zero covariance that cannot be whitened) the
  // measurement is set inactive. Returns the resulting `active`. No allocation.
  bool fill_measurement(GyroRotationMeasurement& measurement) const;

 private:
  GyroPreintegrationConfig config_;
  Eigen::Quaterniond delta_q_ = Eigen::Quaterniond::Identity();
  Eigen::Matrix3d d_rotation_d_bias_ = Eigen::Matrix3d::Zero();
  Eigen::Matrix3d covariance_ = Eigen::Matrix3d::Zero();
  Eigen::Vector3d bias_hat_rad_s_ = Eigen::Vector3d::Zero();
  double integrated_time_s_ = 0.0;
  std::int64_t sample_count_ = 0;
};

}  // namespace rivermap::state_estimator
