// The SE(3) relative-pose factor: residual definition and analytic
// Jacobians against central finite differences on random poses, including
// near-identity and near-pi rotations of the error and of the poses.
#include "modules/state_estimator/pose_graph.hpp"

#include <gtest/gtest.h>

#include <numbers>
#include <random>

#include "modules/state_estimator/test/test_graphs.hpp"

namespace rivermap::state_estimator {
namespace {

// Central differences with step h have truncation error O(h^2 |r'''|) and
// round-off O(eps / h): h = 1e-6 gives ~1e-10; the tolerance on each entry
// is kJacobianTol (absolute; the entries are O(1) to O(10) here).
constexpr double kFdStep = 1e-6;
constexpr double kJacobianTol = 1e-6;

Matrix6d numeric_jacobian(const Se3& t_i, const Se3& t_j, const Se3& z, bool wrt_i) {
  Matrix6d num;
  for (int k = 0; k < 6; ++k) {
    const Vector6d h = kFdStep * Vector6d::Unit(k);
    const Se3 ip = wrt_i ? se3_plus(t_i, h) : t_i;
    const Se3 im = wrt_i ? se3_plus(t_i, -h) : t_i;
    const Se3 jp = wrt_i ? t_j : se3_plus(t_j, h);
    const Se3 jm = wrt_i ? t_j : se3_plus(t_j, -h);
    num.col(k) = (pose_graph_residual(ip, jp, z, nullptr, nullptr) - pose_graph_residual(im, jm, z, nullptr, nullptr)) /
                 (2.0 * kFdStep);
  }
  return num;
}

void expect_jacobians_match(const Se3& t_i, const Se3& t_j, const Se3& z, const char* what, int seed) {
  Matrix6d ji;
  Matrix6d jj;
  (void)pose_graph_residual(t_i, t_j, z, &ji, &jj);
  const Matrix6d ni = numeric_jacobian(t_i, t_j, z, true);
  const Matrix6d nj = numeric_jacobian(t_i, t_j, z, false);
  EXPECT_LT((ji - ni).cwiseAbs().maxCoeff(), kJacobianTol) << what << " seed " << seed << "\n" << ji << "\n\n" << ni;
  EXPECT_LT((jj - nj).cwiseAbs().maxCoeff(), kJacobianTol) << what << " seed " << seed << "\n" << jj << "\n\n" << nj;
}

Eigen::Vector3d random_axis(std::mt19937_64& rng) {
  return test::random_delta(rng, 1.0, 1.0).tail<3>().normalized();
}

TEST(PoseGraphFactor, ResidualIsZeroForExactMeasurementAndMatchesDefinition) {
  std::mt19937_64 rng(1);
  for (int k = 0; k < 20; ++k) {
    const Se3 ti = test::random_pose(rng, 10.0, std::numbers::pi);
    const Se3 tj = test::random_pose(rng, 10.0, std::numbers::pi);
    EXPECT_LT(pose_graph_residual(ti, tj, ti.inverse() * tj, nullptr, nullptr).norm(), 1e-12);
    // A known error: Z = A Exp(-d) (right perturbation) gives E = D(d) to first order.
    const Se3 z = test::random_pose(rng, 10.0, std::numbers::pi);
    const Vector6d r = pose_graph_residual(ti, tj, z, nullptr, nullptr);
    Se3 e = z.inverse() * (ti.inverse() * tj);
    if (e.q.w() < 0) e.q.coeffs() = -e.q.coeffs();
    EXPECT_LT((r.head<3>() - e.t_m).norm(), 1e-12);
    EXPECT_LT((r.tail<3>() - 2.0 * e.q.vec()).norm(), 1e-12);
    EXPECT_GE(e.q.w(), 0.0);
  }
}

TEST(PoseGraphFactor, JacobiansMatchFiniteDifferencesOnRandomPoses) {
  for (int seed = 1; seed <= 10; ++seed) {
    std::mt19937_64 rng(static_cast<std::uint64_t>(seed));
    for (int k = 0; k < 20; ++k) {
      const Se3 ti = test::random_pose(rng, 10.0, std::numbers::pi * 0.99);
      const Se3 tj = test::random_pose(rng, 10.0, std::numbers::pi * 0.99);
      // Error angle below ~2.9 rad so that +-h never crosses w = 0.
      const Se3 z = se3_plus(ti.inverse() * tj, test::random_delta(rng, 1.0, 0.4));
      expect_jacobians_match(ti, tj, z, "random", seed);
    }
  }
}

TEST(PoseGraphFactor, JacobiansMatchNearIdentityError) {
  for (int seed = 1; seed <= 5; ++seed) {
    std::mt19937_64 rng(static_cast<std::uint64_t>(seed));
    for (double angle : {0.0, 1e-9, 1e-6, 1e-4}) {
      const Se3 ti = test::random_pose(rng, 10.0, std::numbers::pi);
      const Se3 tj = test::random_pose(rng, 10.0, std::numbers::pi);
      const Se3 z = (ti.inverse() * tj) * Se3{so3_exp(angle * random_axis(rng)), Eigen::Vector3d(1e-6, 0, 0)};
      expect_jacobians_match(ti, tj, z, "near identity", seed);
      // Identical poses and identity measurement.
      expect_jacobians_match(ti, ti, Se3::identity(), "identity", seed);
    }
  }
}

TEST(PoseGraphFactor, JacobiansMatchNearPiError) {
  for (int seed = 1; seed <= 5; ++seed) {
    std::mt19937_64 rng(static_cast<std::uint64_t>(seed));
    // The error angle stays >= 1e-3 away from pi: there q_E.w = 5e-4 >> the
    // finite-difference step, so +-h does not cross the w >= 0 sign switch.
    for (double angle : {std::numbers::pi - 1e-2, std::numbers::pi - 1e-3}) {
      const Se3 ti = test::random_pose(rng, 10.0, std::numbers::pi);
      const Se3 tj = test::random_pose(rng, 10.0, std::numbers::pi);
      const Se3 z = (ti.inverse() * tj) * Se3{so3_exp(angle * random_axis(rng)), Eigen::Vector3d(0.5, -0.2, 1.0)};
      expect_jacobians_match(ti, tj, z, "near pi error", seed);
    }
  }
}

TEST(PoseGraphFactor, JacobiansMatchWithNearPiPoses) {
  for (int seed = 1; seed <= 5; ++seed) {
    std::mt19937_64 rng(static_cast<std::uint64_t>(seed));
    const Se3 ti{so3_exp((std::numbers::pi - 1e-7) * random_axis(rng)), Eigen::Vector3d(1, 2, 3)};
    const Se3 tj{so3_exp((std::numbers::pi - 1e-5) * random_axis(rng)), Eigen::Vector3d(-1, 0, 2)};
    const Se3 z = se3_plus(ti.inverse() * tj, test::random_delta(rng, 0.1, 0.1));
    expect_jacobians_match(ti, tj, z, "near pi poses", seed);
  }
}

TEST(PoseGraphFactor, FactorWritesRowMajorJacobians) {
  std::mt19937_64 rng(9);
  const Se3 ti = test::random_pose(rng, 3.0, 2.0);
  const Se3 tj = test::random_pose(rng, 3.0, 2.0);
  const Se3 z = test::random_pose(rng, 3.0, 0.5);
  Matrix6d ji;
  Matrix6d jj;
  const Vector6d r = pose_graph_residual(ti, tj, z, &ji, &jj);
  const RelativePoseFactor f(z);
  const auto pi = se3_to_params(ti);
  const auto pj = se3_to_params(tj);
  const double* params[2] = {pi.data(), pj.data()};
  double res[6];
  double bi[36];
  double bj[36];
  double* jacs[2] = {bi, bj};
  ASSERT_TRUE(f.evaluate(params, res, jacs));
  for (int rr = 0; rr < 6; ++rr) {
    EXPECT_DOUBLE_EQ(res[rr], r[rr]);
    for (int c = 0; c < 6; ++c) {
      EXPECT_DOUBLE_EQ(bi[rr * 6 + c], ji(rr, c));
      EXPECT_DOUBLE_EQ(bj[rr * 6 + c], jj(rr, c));
    }
  }
}

}  // namespace
}  // namespace rivermap::state_estimator
