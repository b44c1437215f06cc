// Gyro preintegration (see gyro_preintegration.hpp).
#include "modules/state_estimator/gyro_preintegration.hpp"

#include <cmath>

#include "modules/state_estimator/se3.hpp"

namespace rivermap::state_estimator {

Status GyroPreintegrator::validate(const GyroPreintegrationConfig& config) {
  if (!std::isfinite(config.gyro_noise_density_rad_s_sqrt_hz) || config.gyro_noise_density_rad_s_sqrt_hz < 0.0) {
    return Status(ErrorCode::kInvalidArgument, "gyro noise density must be finite and >= 0");
  }
  if (!std::isfinite(config.max_dt_s) || !(config.max_dt_s > 0.0)) {
    return Status(ErrorCode::kInvalidArgument, "max_dt_s must be finite and > 0");
  }
  return Status();
}

void GyroPreintegrator::reset(const Eigen::Vector3d& bias_hat_rad_s) {
  delta_q_ = Eigen::Quaterniond::Identity();
  d_rotation_d_bias_.setZero();
  covariance_.setZero();
  bias_hat_rad_s_ = bias_hat_rad_s;
  integrated_time_s_ = 0.0;
  sample_count_ = 0;
}

bool GyroPreintegrator::add(const Eigen::Vector3d& omega_body_rad_s, double dt_s) {
  if (!omega_body_rad_s.allFinite() || !std::isfinite(dt_s) || !(dt_s > 0.0) || !(dt_s <= config_.max_dt_s)) {
    return false;
  }
  const Eigen::Vector3d w = (omega_body_rad_s - bias_hat_rad_s_) * dt_s;
  if (!w.allFinite()) return false;  // reset() takes bias_hat as given: keep a bad one out of the state
  const Eigen::Quaterniond q_w = so3_exp(w);
  const Eigen::Matrix3d r_w_t = q_w.toRotationMatrix().transpose();
  const Eigen::Matrix3d jr = so3_right_jacobian(w);
  const double sigma_g = config_.gyro_noise_density_rad_s_sqrt_hz;
  // Jr Sigma_eta Jr^T dt^2 with Sigma_eta = sigma_g^2 / dt I.
  const double noise_rad2 = sigma_g * sigma_g * dt_s;
  d_rotation_d_bias_ = r_w_t * d_rotation_d_bias_ - jr * dt_s;
  covariance_ = r_w_t * covariance_ * r_w_t.transpose() + noise_rad2 * jr * jr.transpose();
  delta_q_ = (delta_q_ * q_w).normalized();
  integrated_time_s_ += dt_s;
  ++sample_count_;
  return true;
}

bool GyroPreintegrator::fill_measurement(GyroRotationMeasurement& measurement) const {
  measurement.delta_q = delta_q_;
  measurement.bias_hat_rad_s = bias_hat_rad_s_;
  measurement.d_rotation_d_bias = d_rotation_d_bias_;
  measurement.active = sample_count_ > 0 &&
                       sqrt_information_from_covariance<3>(covariance_, measurement.sqrt_information);
  if (!measurement.active) measurement.sqrt_information.setIdentity();
  return measurement.active;
}

}  // namespace rivermap::state_estimator
