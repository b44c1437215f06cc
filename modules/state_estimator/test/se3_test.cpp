// SE(3) helpers: Exp/Log round trips (incl. the small-angle and near-pi
// branches), right Jacobians against finite differences.
#include "modules/state_estimator/se3.hpp"

#include <gtest/gtest.h>

#include <numbers>
#include <random>

#include "modules/state_estimator/test/test_graphs.hpp"

namespace rivermap::state_estimator {
namespace {

constexpr double kRoundTripTol = 1e-12;

TEST(Se3, So3ExpLogRoundTripAcrossAngles) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  // Angles through both Taylor branches, the generic range and up to pi.
  for (double angle : {0.0, 1e-12, 1e-8, 1e-6, 9e-6, 1.1e-5, 1e-3, 0.5, 1.0, 2.0, 3.0, std::numbers::pi - 1e-6,
                       std::numbers::pi - 1e-9}) {
    for (int k = 0; k < 20; ++k) {
      Eigen::Vector3d axis(u(rng), u(rng), u(rng));
      axis.normalize();
      const Eigen::Vector3d phi = angle * axis;
      const Eigen::Quaterniond q = so3_exp(phi);
      EXPECT_NEAR(q.norm(), 1.0, 1e-15);
      const Eigen::Vector3d back = so3_log(q);
      EXPECT_LT((back - phi).norm(), kRoundTripTol) << "angle " << angle;
      // Log(Exp) of the quaternion again (q and -q).
      Eigen::Quaterniond neg = q;
      neg.coeffs() = -neg.coeffs();
      EXPECT_LT((so3_log(neg) - phi).norm(), kRoundTripTol) << "angle " << angle;
    }
  }
}

TEST(Se3, So3ExpMatchesAngleAxis) {
  std::mt19937_64 rng(3);
  for (int k = 0; k < 100; ++k) {
    const Se3 t = test::random_pose(rng, 1.0, std::numbers::pi);
    const Eigen::Vector3d phi = so3_log(t.q);
    const Eigen::AngleAxisd aa(phi.norm(), phi.norm() > 0 ? phi.normalized() : Eigen::Vector3d::UnitX());
    EXPECT_LT((so3_exp(phi).toRotationMatrix() - aa.toRotationMatrix()).norm(), 1e-12);
    EXPECT_LE(phi.norm(), std::numbers::pi + 1e-12);
  }
}

TEST(Se3, Se3ExpLogRoundTrip) {
  std::mt19937_64 rng(11);
  for (double max_angle : {1e-9, 1e-6, 0.3, 2.0, std::numbers::pi - 1e-4}) {
    for (int k = 0; k < 50; ++k) {
      Vector6d xi = test::random_delta(rng, 2.0, 1.0);
      xi.tail<3>() = max_angle * xi.tail<3>().normalized();
      const Vector6d back = se3_log(se3_exp(xi));
      EXPECT_LT((back - xi).norm(), 1e-9) << "angle " << max_angle;
      const Se3 t = test::random_pose(rng, 5.0, max_angle);
      const Se3 t2 = se3_exp(se3_log(t));
      EXPECT_LT((t2.t_m - t.t_m).norm(), 1e-9);
      EXPECT_LT(so3_log(t.q.conjugate() * t2.q).norm(), 1e-12);
    }
  }
}

TEST(Se3, PlusMinusRoundTrip) {
  std::mt19937_64 rng(5);
  for (int k = 0; k < 100; ++k) {
    const Se3 a = test::random_pose(rng, 10.0, std::numbers::pi);
    const Vector6d d = test::random_delta(rng, 1.0, 0.5);
    EXPECT_LT((se3_minus(se3_plus(a, d), a) - d).norm(), 1e-12);
  }
}

TEST(Se3, RightJacobianMatchesFiniteDifferences) {
  std::mt19937_64 rng(13);
  constexpr double kStep = 1e-6;
  for (double angle : {0.0, 1e-7, 0.2, 1.5, 3.0}) {
    for (int k = 0; k < 10; ++k) {
      Eigen::Vector3d phi = test::random_delta(rng, 1.0, 1.0).tail<3>();
      phi = angle * phi.normalized();
      const Eigen::Matrix3d jr = so3_right_jacobian(phi);
      Eigen::Matrix3d num;
      for (int c = 0; c < 3; ++c) {
        const Eigen::Vector3d h = kStep * Eigen::Vector3d::Unit(c);
        // Exp(phi)^-1 Exp(phi + h) ~ Exp(Jr h).
        const Eigen::Vector3d plus = so3_log(so3_exp(phi).conjugate() * so3_exp(phi + h));
        const Eigen::Vector3d minus = so3_log(so3_exp(phi).conjugate() * so3_exp(phi - h));
        num.col(c) = (plus - minus) / (2.0 * kStep);
      }
      EXPECT_LT((jr - num).norm(), 1e-7) << "angle " << angle;
      EXPECT_LT((so3_right_jacobian_inverse(phi) * jr - Eigen::Matrix3d::Identity()).norm(), 1e-10);
    }
  }
}

}  // namespace
}  // namespace rivermap::state_estimator
