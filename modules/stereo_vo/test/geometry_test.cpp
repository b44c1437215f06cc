// Triangulation, projection and reprojection Jacobians against finite
// differences; RANSAC on synthetic correspondences with injected outliers;
// the framing Kalman filter on known velocity sequences.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "modules/stereo_vo/stereo_odometry.hpp"
#include "modules/stereo_vo/test/synthetic_scene.hpp"

namespace rivermap::vo {
namespace {

constexpr double kFdStep = 1e-6;

Rigid motion(const Eigen::Vector3d& w, const Eigen::Vector3d& t) { return Rigid{so3_exp(w), t}; }

TEST(StereoGeometry, TriangulationInvertsProjection) {
  const Intrinsics k = test::sim_like_camera();
  for (const Eigen::Vector3d& p : {Eigen::Vector3d(0.3, -0.2, 4.0), Eigen::Vector3d(-3, 1.5, 20), Eigen::Vector3d(0, 0, 1)}) {
    Eigen::Vector4d uv;
    ASSERT_TRUE(project_stereo(k, p, uv, nullptr));
    EXPECT_DOUBLE_EQ(uv[1], uv[3]);  // rectified: same row
    // Z = f b / d
    EXPECT_NEAR(k.fx_px * k.baseline_m / (uv[0] - uv[2]), p.z(), 1e-12 * p.z());
    Eigen::Vector3d q;
    ASSERT_TRUE(triangulate(k, uv[0], uv[1], uv[2], 0.5, q));
    EXPECT_LT((q - p).norm(), 1e-9);
  }
  Eigen::Vector3d q;
  EXPECT_FALSE(triangulate(k, 100, 100, 100.2, 0.5, q));  // disparity below the minimum
  Eigen::Vector4d uv;
  EXPECT_FALSE(project_stereo(k, Eigen::Vector3d(0, 0, -1), uv, nullptr));
}

TEST(StereoGeometry, ProjectionJacobianMatchesFiniteDifferences) {
  const Intrinsics k = test::sim_like_camera();
  const Eigen::Vector3d p(0.7, -0.4, 3.2);
  Eigen::Vector4d uv;
  Eigen::Matrix<double, 4, 3> j;
  ASSERT_TRUE(project_stereo(k, p, uv, &j));
  for (int c = 0; c < 3; ++c) {
    Eigen::Vector3d a = p, b = p;
    a[c] += kFdStep, b[c] -= kFdStep;
    Eigen::Vector4d ua, ub;
    ASSERT_TRUE(project_stereo(k, a, ua, nullptr));
    ASSERT_TRUE(project_stereo(k, b, ub, nullptr));
    const Eigen::Vector4d fd = (ua - ub) / (2 * kFdStep);
    EXPECT_LT((fd - j.col(c)).norm(), 1e-5 * (1 + j.col(c).norm())) << "column " << c;
  }
}

TEST(StereoGeometry, ReprojectionJacobianMatchesFiniteDifferences) {
  const Intrinsics k = test::sim_like_camera();
  const Rigid t = motion(Eigen::Vector3d(0.02, -0.05, 0.01), Eigen::Vector3d(0.1, -0.02, -0.6));
  const Eigen::Vector3d p(-1.2, 0.5, 6.0);
  Eigen::Vector4d uv;
  Eigen::Matrix<double, 4, 6> j;
  ASSERT_TRUE(reproject(k, t, p, uv, &j));
  for (int c = 0; c < 6; ++c) {
    Vector6d d = Vector6d::Zero();
    d[c] = kFdStep;
    // Left perturbation T <- Exp(d) T, d = (translation, rotation).
    const auto perturbed = [&](double s) {
      const Eigen::Matrix3d dr = so3_exp(s * d.tail<3>());
      return Rigid{dr * t.r, dr * t.t + s * d.head<3>()};
    };
    Eigen::Vector4d ua, ub;
    ASSERT_TRUE(reproject(k, perturbed(1), p, ua, nullptr));
    ASSERT_TRUE(reproject(k, perturbed(-1), p, ub, nullptr));
    const Eigen::Vector4d fd = (ua - ub) / (2 * kFdStep);
    EXPECT_LT((fd - j.col(c)).norm(), 1e-4 * (1 + j.col(c).norm())) << "column " << c;
  }
}

TEST(StereoGeometry, AdjointMapsLeftPerturbations) {
  const Rigid t = motion(Eigen::Vector3d(0.3, -0.1, 0.2), Eigen::Vector3d(1, 2, -0.5));
  Vector6d d;
  d << 0.01, -0.02, 0.005, 0.003, -0.004, 0.002;
  d *= 1e-4;  // first order: the residual is O(|d|^2)
  // T Exp(d) = Exp(Ad_T d) T (to first order).
  const Rigid e{so3_exp(d.tail<3>()), d.head<3>()};
  const Vector6d a = adjoint(t) * d;
  const Rigid ea{so3_exp(a.tail<3>()), a.head<3>()};
  const Rigid lhs = t * e, rhs = ea * t;
  EXPECT_LT((lhs.r - rhs.r).norm(), 1e-3 * d.norm());
  EXPECT_LT((lhs.t - rhs.t).norm(), 1e-3 * d.norm());
}

// Exact correspondences of a random cloud; a third replaced by outliers.
TEST(StereoRansac, RecoversTheMotionAndRejectsInjectedOutliers) {
  const Intrinsics k = test::sim_like_camera();
  const Rigid truth = motion(Eigen::Vector3d(0.01, 0.04, -0.005), Eigen::Vector3d(0.05, 0.02, -0.8));
  constexpr int kN = 300;
  std::vector<StereoObservation> obs;
  std::vector<bool> outlier;
  std::uint64_t s = 9;
  const auto uni = [&] {
    s = s * 6364136223846793005ull + 1442695040888963407ull;
    return static_cast<double>(s >> 11) * (1.0 / 9007199254740992.0);
  };
  while (static_cast<int>(obs.size()) < kN) {
    const Eigen::Vector3d p((uni() - 0.5) * 16, (uni() - 0.5) * 8, 2 + 25 * uni());
    Eigen::Vector4d uv;
    if (!project_stereo(k, truth * p, uv, nullptr) || uv[0] < 0 || uv[0] > k.width_px || uv[1] < 0 || uv[1] > k.height_px) continue;
    const bool out = obs.size() % 3 == 0;
    if (out) {
      const double du = 20 + 80 * uni();
      uv[0] += du, uv[2] += du, uv[1] += 30 * (uni() - 0.5), uv[3] = uv[1];
    }
    obs.push_back({p, uv});
    outlier.push_back(out);
  }
  Params p;
  std::uint64_t rng = 1;
  std::vector<int> scratch(kN);
  std::vector<std::uint8_t> mask(kN);
  const MotionEstimate e = estimate_motion(k, p, obs.data(), kN, Rigid{}, rng, scratch.data(), mask.data());
  ASSERT_TRUE(e.ok);
  EXPECT_EQ(e.inliers, kN - kN / 3);
  for (int i = 0; i < kN; ++i) EXPECT_EQ(mask[static_cast<std::size_t>(i)] != 0, !outlier[static_cast<std::size_t>(i)]) << i;
  EXPECT_LT((e.cur_prev.t - truth.t).norm(), 1e-8);
  EXPECT_LT(so3_log(e.cur_prev.r * truth.r.transpose()).norm(), 1e-9);
  EXPECT_LT(e.rms_px, 1e-6);
  // Noise floor sigma: the covariance is positive definite and small.
  EXPECT_GT(e.covariance(2, 2), 0.0);
  EXPECT_LT(std::sqrt(e.covariance(2, 2)), 0.01);
}

TEST(StereoRansac, FailsCleanlyOnPureNoise) {
  const Intrinsics k = test::sim_like_camera();
  std::vector<StereoObservation> obs;
  std::uint64_t s = 3;
  const auto uni = [&] {
    s = s * 6364136223846793005ull + 1442695040888963407ull;
    return static_cast<double>(s >> 11) * (1.0 / 9007199254740992.0);
  };
  for (int i = 0; i < 60; ++i) {
    const double u = uni() * 1000, v = uni() * 700;
    obs.push_back({Eigen::Vector3d((uni() - 0.5) * 10, (uni() - 0.5) * 5, 3 + 20 * uni()), Eigen::Vector4d(u, v, u - 5, v)});
  }
  Params p;
  p.min_inliers = 20;
  std::uint64_t rng = 1;
  std::vector<int> scratch(obs.size());
  std::vector<std::uint8_t> mask(obs.size());
  const MotionEstimate e = estimate_motion(k, p, obs.data(), static_cast<int>(obs.size()), Rigid{}, rng, scratch.data(), mask.data());
  EXPECT_FALSE(e.ok);
  EXPECT_TRUE(e.covariance.allFinite());
}

TEST(MotionFilter, TracksAConstantAccelerationAndGivesGrowingPredictionCovariance) {
  MotionFilter f;
  f.configure(1.0, 1.0);
  constexpr double kDt = 0.2;
  Matrix6d cov = Matrix6d::Identity() * 1e-4;
  for (int i = 0; i < 40; ++i) {
    const double v = 1.0 + 0.5 * (i * kDt);  // m/s, 0.5 m/s^2 forward
    const Rigid m{so3_exp(Eigen::Vector3d(0, 0.1 * kDt, 0)), Eigen::Vector3d(0, 0, v * kDt)};
    f.update(kDt, &m, &cov);
  }
  Rigid out;
  Matrix6d out_cov;
  f.output(kDt, out, out_cov);
  EXPECT_NEAR(out.t.z() / kDt, 1.0 + 0.5 * 39 * kDt, 0.02);
  EXPECT_NEAR(so3_log(out.r).y() / kDt, 0.1, 1e-3);
  Rigid pred;
  Matrix6d p1, p2;
  f.predict(kDt, pred, p1);
  EXPECT_NEAR(pred.t.z() / kDt, 1.0 + 0.5 * 40 * kDt, 0.03);  // extrapolates the acceleration
  f.update(kDt, nullptr, nullptr);
  f.predict(kDt, pred, p2);
  EXPECT_GT(p2(2, 2), p1(2, 2));  // no measurement: the covariance grows
  EXPECT_TRUE(p2.allFinite());
}

}  // namespace
}  // namespace rivermap::vo
