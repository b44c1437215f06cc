// Gyro preintegration: constant-rate closed form, the bias Jacobian against
// re-integration with a perturbed bias, the covariance at rest, sample
// rejection, the factor measurement and allocation-free add().
#include "modules/state_estimator/gyro_preintegration.hpp"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>

#include <cmath>
#include <limits>

#include "modules/state_estimator/se3.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::state_estimator {
namespace {

constexpr double kRateHz = 200.0;
constexpr double kDtS = 1.0 / kRateHz;
constexpr double kSigmaG = 1.7e-3;  // rad/s/sqrt(Hz)
constexpr double kMaxDtS = 0.02;
constexpr double kNan = std::numeric_limits<double>::quiet_NaN();
constexpr double kFdStepRadS = 1e-6;

GyroPreintegrationConfig config() {
  return GyroPreintegrationConfig{.gyro_noise_density_rad_s_sqrt_hz = kSigmaG, .max_dt_s = kMaxDtS};
}

int samples_for(double duration_s) { return static_cast<int>(std::lround(duration_s * kRateHz)); }

// A time-varying rate (rad/s) to exercise the non-commuting products.
Eigen::Vector3d varying_rate(double t_s) {
  return Eigen::Vector3d(0.6 * std::sin(1.3 * t_s), 0.4 * std::cos(2.0 * t_s), 0.9 - 0.2 * t_s);
}

GyroPreintegrator integrate_varying(const Eigen::Vector3d& bias_hat, double duration_s) {
  GyroPreintegrator p(config());
  p.reset(bias_hat);
  for (int k = 0; k < samples_for(duration_s); ++k) EXPECT_TRUE(p.add(varying_rate(k * kDtS), kDtS));
  return p;
}

TEST(GyroPreintegration, ConfigValidation) {
  EXPECT_TRUE(GyroPreintegrator::validate(config()).is_ok());
  EXPECT_FALSE(GyroPreintegrator::validate({.gyro_noise_density_rad_s_sqrt_hz = -1.0, .max_dt_s = 0.1}).is_ok());
  EXPECT_FALSE(GyroPreintegrator::validate({.gyro_noise_density_rad_s_sqrt_hz = kNan, .max_dt_s = 0.1}).is_ok());
  EXPECT_FALSE(GyroPreintegrator::validate({.gyro_noise_density_rad_s_sqrt_hz = 1e-3, .max_dt_s = 0.0}).is_ok());
  EXPECT_FALSE(GyroPreintegrator::validate({.gyro_noise_density_rad_s_sqrt_hz = 1e-3, .max_dt_s = kNan}).is_ok());
}

TEST(GyroPreintegration, ConstantRateMatchesExponential) {
  constexpr double kDurationS = 2.0;
  const Eigen::Vector3d omega_rad_s(0.3, -0.2, 0.5);
  const Eigen::Vector3d bias_rad_s(0.01, 0.02, -0.03);
  GyroPreintegrator p(config());
  p.reset(bias_rad_s);
  const int n = samples_for(kDurationS);
  for (int k = 0; k < n; ++k) ASSERT_TRUE(p.add(omega_rad_s + bias_rad_s, kDtS));
  EXPECT_LT(so3_log(so3_exp(omega_rad_s * kDurationS).conjugate() * p.delta_q()).norm(), 1e-9);
  EXPECT_EQ(p.sample_count(), n);
  EXPECT_NEAR(p.integrated_time_s(), kDurationS, 1e-12);
  // For a constant rate the bias Jacobian has the closed form
  // J_b = -Jr(omega T) T (d/db Exp((omega - b) T)).
  EXPECT_LT((p.d_rotation_d_bias() + so3_right_jacobian(omega_rad_s * kDurationS) * kDurationS).norm(), 1e-9);
}

TEST(GyroPreintegration, BiasJacobianMatchesReintegration) {
  constexpr double kDurationS = 1.5;
  const Eigen::Vector3d bias_hat(0.02, -0.01, 0.015);
  const GyroPreintegrator base = integrate_varying(bias_hat, kDurationS);
  Eigen::Matrix3d num;
  for (int c = 0; c < 3; ++c) {
    const Eigen::Vector3d h = kFdStepRadS * Eigen::Vector3d::Unit(c);
    const GyroPreintegrator plus = integrate_varying(bias_hat + h, kDurationS);
    const GyroPreintegrator minus = integrate_varying(bias_hat - h, kDurationS);
    // dR(b + h) = dR(b) Exp(J_b h).
    num.col(c) = (so3_log(base.delta_q().conjugate() * plus.delta_q()) -
                  so3_log(base.delta_q().conjugate() * minus.delta_q())) /
                 (2.0 * kFdStepRadS);
  }
  EXPECT_LT((base.d_rotation_d_bias() - num).cwiseAbs().maxCoeff(), 1e-6) << base.d_rotation_d_bias() << "\n\n" << num;
  // Not trivially small: about -T I.
  EXPECT_GT(base.d_rotation_d_bias().norm(), 0.5 * kDurationS);
}

TEST(GyroPreintegration, CovarianceAtRestIsSigmaSquaredTime) {
  constexpr double kDurationS = 3.0;
  const Eigen::Vector3d bias_rad_s(0.01, -0.02, 0.004);
  GyroPreintegrator p(config());
  p.reset(bias_rad_s);
  for (int k = 0; k < samples_for(kDurationS); ++k) ASSERT_TRUE(p.add(bias_rad_s, kDtS));
  const Eigen::Matrix3d expected = kSigmaG * kSigmaG * p.integrated_time_s() * Eigen::Matrix3d::Identity();
  EXPECT_LT((p.covariance() - expected).cwiseAbs().maxCoeff(), 1e-12 * expected(0, 0));
  EXPECT_NEAR(p.integrated_time_s(), kDurationS, 1e-12);
  // The noise does not depend on the sample rate (continuous density model).
  GyroPreintegrator slow(config());
  slow.reset(bias_rad_s);
  for (int k = 0; k < samples_for(kDurationS) / 2; ++k) ASSERT_TRUE(slow.add(bias_rad_s, 2.0 * kDtS));
  EXPECT_LT((slow.covariance() - expected).cwiseAbs().maxCoeff(), 1e-12 * expected(0, 0));
}

TEST(GyroPreintegration, CovarianceWhileRotatingStaysSymmetricPositiveDefinite) {
  const GyroPreintegrator p = integrate_varying(Eigen::Vector3d::Zero(), 2.0);
  EXPECT_LT((p.covariance() - p.covariance().transpose()).norm(), 1e-18);
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(p.covariance());
  EXPECT_GT(es.eigenvalues().minCoeff(), 0.0);
  // The trace grows by sigma^2 dt tr(Jr Jr^T) <= 3 sigma^2 dt per sample.
  EXPECT_LE(p.covariance().trace(), 3.0 * kSigmaG * kSigmaG * p.integrated_time_s() * (1.0 + 1e-12));
}

void expect_same_state(const GyroPreintegrator& a, const GyroPreintegrator& b) {
  EXPECT_EQ(a.delta_q().coeffs(), b.delta_q().coeffs());
  EXPECT_EQ(a.d_rotation_d_bias(), b.d_rotation_d_bias());
  EXPECT_EQ(a.covariance(), b.covariance());
  EXPECT_EQ(a.integrated_time_s(), b.integrated_time_s());
  EXPECT_EQ(a.sample_count(), b.sample_count());
}

TEST(GyroPreintegration, RejectsBadSamplesWithoutChangingState) {
  GyroPreintegrator p = integrate_varying(Eigen::Vector3d(0.01, 0.0, 0.0), 0.5);
  const GyroPreintegrator before = p;
  const Eigen::Vector3d ok_rate(0.1, 0.2, 0.3);
  EXPECT_FALSE(p.add(Eigen::Vector3d(kNan, 0.0, 0.0), kDtS));
  EXPECT_FALSE(p.add(Eigen::Vector3d(0.0, std::numeric_limits<double>::infinity(), 0.0), kDtS));
  EXPECT_FALSE(p.add(ok_rate, 0.0));
  EXPECT_FALSE(p.add(ok_rate, -kDtS));
  EXPECT_FALSE(p.add(ok_rate, kNan));
  EXPECT_FALSE(p.add(ok_rate, std::numeric_limits<double>::infinity()));
  EXPECT_FALSE(p.add(ok_rate, 2.0 * kMaxDtS));
  expect_same_state(p, before);
  EXPECT_TRUE(p.add(ok_rate, kMaxDtS));  // the limit itself is accepted
  EXPECT_EQ(p.sample_count(), before.sample_count() + 1);
}

TEST(GyroPreintegration, ResetStartsAnEmptyInterval) {
  GyroPreintegrator p = integrate_varying(Eigen::Vector3d::Zero(), 0.5);
  const Eigen::Vector3d bias(0.1, 0.2, 0.3);
  p.reset(bias);
  EXPECT_EQ(p.sample_count(), 0);
  EXPECT_EQ(p.integrated_time_s(), 0.0);
  EXPECT_EQ(p.delta_q().coeffs(), Eigen::Quaterniond::Identity().coeffs());
  EXPECT_EQ(p.d_rotation_d_bias(), Eigen::Matrix3d::Zero());
  EXPECT_EQ(p.covariance(), Eigen::Matrix3d::Zero());
  EXPECT_EQ(p.bias_hat_rad_s(), bias);
}

TEST(GyroPreintegration, FillsFactorMeasurement) {
  GyroPreintegrator p(config());
  p.reset(Eigen::Vector3d::Zero());
  GyroRotationMeasurement m;
  m.active = true;
  EXPECT_FALSE(p.fill_measurement(m));  // no samples: zero covariance
  EXPECT_FALSE(m.active);

  p = integrate_varying(Eigen::Vector3d(0.01, 0.02, 0.03), 1.0);
  ASSERT_TRUE(p.fill_measurement(m));
  EXPECT_TRUE(m.active);
  EXPECT_EQ(m.delta_q.coeffs(), p.delta_q().coeffs());
  EXPECT_EQ(m.bias_hat_rad_s, p.bias_hat_rad_s());
  EXPECT_EQ(m.d_rotation_d_bias, p.d_rotation_d_bias());
  EXPECT_LT((m.sqrt_information.transpose() * m.sqrt_information * p.covariance() - Eigen::Matrix3d::Identity())
                .cwiseAbs()
                .maxCoeff(),
            1e-8);
  EXPECT_EQ(m.sqrt_information(1, 0), 0.0);

  // sigma_g = 0: samples but a zero covariance (infinite information).
  GyroPreintegrator noiseless({.gyro_noise_density_rad_s_sqrt_hz = 0.0, .max_dt_s = kMaxDtS});
  noiseless.reset(Eigen::Vector3d::Zero());
  ASSERT_TRUE(noiseless.add(Eigen::Vector3d(0.1, 0.0, 0.0), kDtS));
  EXPECT_FALSE(noiseless.fill_measurement(m));
  EXPECT_FALSE(m.active);
}

TEST(GyroPreintegration, AddAndFillDoNotAllocate) {
  GyroPreintegrator p(config());
  GyroRotationMeasurement m;
  bool ok = true;
  std::uint64_t allocations = 0;
  {
    rivermap::test::AllocationScope scope;
    p.reset(Eigen::Vector3d(0.01, 0.0, 0.0));
    for (int k = 0; k < samples_for(1.0); ++k) ok = p.add(varying_rate(k * kDtS), kDtS) && ok;
    ok = !p.add(Eigen::Vector3d(kNan, 0.0, 0.0), kDtS) && ok;
    ok = p.fill_measurement(m) && ok;
    allocations = scope.allocations();
  }
  EXPECT_TRUE(ok);
  EXPECT_EQ(allocations, 0u);
}

}  // namespace
}  // namespace rivermap::state_estimator
