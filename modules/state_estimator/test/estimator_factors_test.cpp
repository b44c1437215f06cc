// The estimator's whitened factors: analytic Jacobians against central
// finite differences through the manifolds' plus(), zero residuals at states
// built from known trajectories, known residual values, inactive slots,
// non-finite inputs, allocation-free evaluate(), and the covariance to
// square-root-information helper.
#include "modules/state_estimator/estimator_factors.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <numbers>
#include <random>
#include <vector>

#include "modules/state_estimator/gyro_preintegration.hpp"
#include "modules/state_estimator/pose_graph.hpp"
#include "modules/state_estimator/test/test_graphs.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::state_estimator {
namespace {

// Central differences with step h: truncation O(h^2), round-off O(eps / h),
// ~1e-10 for h = 1e-6; entries are O(1)..O(10) (whitened by S ~ 0.5..2).
constexpr double kFdStep = 1e-6;
constexpr double kJacobianTol = 1e-6;  // relative to max(1, |entry|max)
constexpr double kZeroTol = 1e-9;
constexpr double kExactTol = 1e-12;
constexpr int kRandomStates = 25;
constexpr double kNan = std::numeric_limits<double>::quiet_NaN();
const Eigen::Vector3d kGravityWorld_m_s2(0.0, 0.0, -9.80665);

const Se3Manifold kSe3;
const EuclideanManifold kBias(3);

struct Var {
  const Manifold* manifold;
  std::vector<double> x;
};

Var pose_var(const Se3& t) {
  const auto p = se3_to_params(t);
  return Var{&kSe3, std::vector<double>(p.begin(), p.end())};
}

Var bias_var(const Eigen::Vector3d& b) { return Var{&kBias, {b.x(), b.y(), b.z()}}; }

// Evaluates f at the given values; jacobians (row-major) resized per variable.
bool eval(const Factor& f, const std::vector<Var>& vars, std::vector<double>& r,
          std::vector<std::vector<double>>* jac) {
  std::vector<const double*> params;
  for (const Var& v : vars) params.push_back(v.x.data());
  r.assign(static_cast<std::size_t>(f.residual_dim()), 0.0);
  std::vector<double*> jp;
  if (jac != nullptr) {
    jac->resize(vars.size());
    for (std::size_t k = 0; k < vars.size(); ++k) {
      (*jac)[k].assign(static_cast<std::size_t>(f.residual_dim() * vars[k].manifold->tangent_size()), 0.0);
      jp.push_back((*jac)[k].data());
    }
  }
  return f.evaluate(params.data(), r.data(), jac != nullptr ? jp.data() : nullptr);
}

std::vector<double> residual_of(const Factor& f, const std::vector<Var>& vars) {
  std::vector<double> r;
  EXPECT_TRUE(eval(f, vars, r, nullptr));
  return r;
}

Eigen::VectorXd residual_vec(const Factor& f, const std::vector<Var>& vars) {
  const std::vector<double> r = residual_of(f, vars);
  return Eigen::Map<const Eigen::VectorXd>(r.data(), static_cast<Eigen::Index>(r.size()));
}

// Analytic vs central finite differences for every variable.
void expect_jacobians_match(const Factor& f, const std::vector<Var>& vars, const char* what, int state) {
  std::vector<double> r;
  std::vector<std::vector<double>> jac;
  ASSERT_TRUE(eval(f, vars, r, &jac)) << what;
  const int m = f.residual_dim();
  for (std::size_t k = 0; k < vars.size(); ++k) {
    const int n = vars[k].manifold->tangent_size();
    Eigen::MatrixXd num(m, n);
    for (int c = 0; c < n; ++c) {
      std::vector<double> delta(static_cast<std::size_t>(n), 0.0);
      std::vector<Var> plus = vars;
      std::vector<Var> minus = vars;
      delta[static_cast<std::size_t>(c)] = kFdStep;
      vars[k].manifold->plus(vars[k].x.data(), delta.data(), plus[k].x.data());
      delta[static_cast<std::size_t>(c)] = -kFdStep;
      vars[k].manifold->plus(vars[k].x.data(), delta.data(), minus[k].x.data());
      num.col(c) = (residual_vec(f, plus) - residual_vec(f, minus)) / (2.0 * kFdStep);
    }
    const Eigen::MatrixXd ana =
        Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(jac[k].data(), m, n);
    const double scale = std::max(1.0, num.cwiseAbs().maxCoeff());
    EXPECT_LT((ana - num).cwiseAbs().maxCoeff(), kJacobianTol * scale)
        << what << " state " << state << " variable " << k << "\nanalytic\n" << ana << "\nnumeric\n" << num;
  }
}

// A well-conditioned random upper-triangular square root of an information.
template <int N>
Eigen::Matrix<double, N, N> random_sqrt_info(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> diag(0.5, 2.0);
  std::uniform_real_distribution<double> off(-0.5, 0.5);
  Eigen::Matrix<double, N, N> s = Eigen::Matrix<double, N, N>::Zero();
  for (int i = 0; i < N; ++i) {
    s(i, i) = diag(rng);
    for (int j = i + 1; j < N; ++j) s(i, j) = off(rng);
  }
  return s;
}

Eigen::Vector3d random_vec(std::mt19937_64& rng, double scale) { return test::random_delta(rng, scale, 0.0).head<3>(); }

Se3 random_pose(std::mt19937_64& rng) { return test::random_pose(rng, 20.0, std::numbers::pi * 0.95); }

// ---------------------------------------------------------------------------
// Measurements for every factor at a random, roughly consistent state.

struct AllFactors {
  VoRelativePoseFactor vo;
  GyroRotationFactor gyro;
  BiasRandomWalkFactor bias_rw;
  InclinometerFactor incl;
  GpsPositionFactor gps;
  AltimeterFactor alt;
  PosePriorFactor prior;
  Se3 t_i;
  Se3 t_j;
  Eigen::Vector3d b_i;
  Eigen::Vector3d b_j;
};

AllFactors make_all(std::mt19937_64& rng) {
  AllFactors a;
  a.t_i = random_pose(rng);
  a.t_j = random_pose(rng);
  a.b_i = random_vec(rng, 0.05);
  a.b_j = random_vec(rng, 0.05);

  RelativePoseMeasurement& vo = a.vo.measurement();
  const Se3 z = se3_plus(a.t_i.inverse() * a.t_j, test::random_delta(rng, 0.5, 0.3));
  vo.translation_m = z.t_m;
  vo.rotation = z.q;
  vo.sqrt_information = random_sqrt_info<6>(rng);
  vo.active = true;

  GyroRotationMeasurement& g = a.gyro.measurement();
  g.bias_hat_rad_s = a.b_i + random_vec(rng, 0.02);
  g.d_rotation_d_bias = -Eigen::Matrix3d::Identity() + 0.3 * Eigen::Matrix3d::Random();
  g.delta_q = (a.t_i.q.conjugate() * a.t_j.q) * so3_exp(test::random_delta(rng, 0.0, 0.3).tail<3>());
  g.sqrt_information = random_sqrt_info<3>(rng);
  g.active = true;

  a.bias_rw.measurement().sqrt_information = random_sqrt_info<3>(rng);
  a.bias_rw.measurement().active = true;

  InclinometerMeasurement& in = a.incl.measurement();
  const Eigen::Vector3d g_b_true = a.t_i.q.conjugate() * (-Eigen::Vector3d::UnitZ());
  EXPECT_TRUE(in.set_gravity_direction(so3_exp(test::random_delta(rng, 0.0, 0.2).tail<3>()) * g_b_true));
  in.sqrt_information = random_sqrt_info<2>(rng);
  in.active = true;

  GpsPositionMeasurement& gps = a.gps.measurement();
  gps.lever_arm_body_m = Eigen::Vector3d(0.3, -0.1, -0.25);
  gps.antenna_position_world_m = a.t_i * gps.lever_arm_body_m + random_vec(rng, 2.0);
  gps.sqrt_information = random_sqrt_info<3>(rng);
  gps.active = true;

  AltimeterMeasurement& alt = a.alt.measurement();
  alt.lever_arm_body_m = Eigen::Vector3d(0.1, 0.05, 0.2);
  alt.water_level_z_m = -3.0;
  alt.height_above_water_m = (a.t_i * alt.lever_arm_body_m).z() - alt.water_level_z_m + 0.3;
  alt.sqrt_information = 2.5;
  alt.active = true;

  PosePriorMeasurement& pr = a.prior.measurement();
  const Se3 lin = se3_plus(a.t_i, test::random_delta(rng, 1.0, 0.8));
  pr.t_lin_m = lin.t_m;
  pr.q_lin = lin.q;
  pr.bias_lin_rad_s = a.b_i + random_vec(rng, 0.01);
  pr.sqrt_information = random_sqrt_info<9>(rng);
  pr.r0 = Vector9d::Random();
  pr.active = true;
  return a;
}

struct Bound {
  const Factor* factor;
  std::vector<Var> vars;
  const char* name;
};

std::vector<Bound> bind_all(const AllFactors& a) {
  return {
      {&a.vo, {pose_var(a.t_i), pose_var(a.t_j)}, "vo"},
      {&a.gyro, {pose_var(a.t_i), pose_var(a.t_j), bias_var(a.b_i)}, "gyro"},
      {&a.bias_rw, {bias_var(a.b_i), bias_var(a.b_j)}, "bias random walk"},
      {&a.incl, {pose_var(a.t_i)}, "inclinometer"},
      {&a.gps, {pose_var(a.t_i)}, "gps"},
      {&a.alt, {pose_var(a.t_i)}, "altimeter"},
      {&a.prior, {pose_var(a.t_i), bias_var(a.b_i)}, "pose prior"},
  };
}

TEST(EstimatorFactors, JacobiansMatchFiniteDifferencesAtRandomStates) {
  std::mt19937_64 rng(42);
  for (int s = 0; s < kRandomStates; ++s) {
    const AllFactors a = make_all(rng);
    for (const Bound& b : bind_all(a)) expect_jacobians_match(*b.factor, b.vars, b.name, s);
  }
}

TEST(EstimatorFactors, JacobiansMatchFiniteDifferencesNearSmallAngles) {
  // Residual rotations near zero (the Taylor branches of Log and Jr^-1).
  std::mt19937_64 rng(7);
  for (int s = 0; s < kRandomStates; ++s) {
    AllFactors a = make_all(rng);
    a.gyro.measurement().delta_q = a.t_i.q.conjugate() * a.t_j.q;
    a.gyro.measurement().bias_hat_rad_s = a.b_i;
    a.prior.measurement().q_lin = a.t_i.q * so3_exp(Eigen::Vector3d(1e-7, -2e-7, 0.0));
    for (const Bound& b : bind_all(a)) expect_jacobians_match(*b.factor, b.vars, b.name, s);
  }
}

TEST(EstimatorFactors, InactiveFactorsWriteZerosAndSucceed) {
  std::mt19937_64 rng(3);
  AllFactors a = make_all(rng);
  a.vo.measurement().active = false;
  a.gyro.measurement().active = false;
  a.bias_rw.measurement().active = false;
  a.incl.measurement().active = false;
  a.gps.measurement().active = false;
  a.alt.measurement().active = false;
  a.prior.measurement().active = false;
  constexpr double kGarbage = 7.0;
  for (Bound& b : bind_all(a)) {
    // Even at a non-finite state: an empty slot must never fail the solve.
    b.vars[0].x[0] = kNan;
    std::vector<const double*> params;
    for (const Var& v : b.vars) params.push_back(v.x.data());
    std::vector<double> r(static_cast<std::size_t>(b.factor->residual_dim()), kGarbage);
    std::vector<std::vector<double>> jac;
    std::vector<double*> jp;
    for (const Var& v : b.vars) {
      jac.emplace_back(static_cast<std::size_t>(b.factor->residual_dim() * v.manifold->tangent_size()), kGarbage);
    }
    for (auto& j : jac) jp.push_back(j.data());
    ASSERT_TRUE(b.factor->evaluate(params.data(), r.data(), jp.data())) << b.name;
    for (double v : r) EXPECT_EQ(v, 0.0) << b.name;
    for (const auto& j : jac) {
      for (double v : j) EXPECT_EQ(v, 0.0) << b.name;
    }
    // Without Jacobians too.
    ASSERT_TRUE(b.factor->evaluate(params.data(), r.data(), nullptr)) << b.name;
  }
}

TEST(EstimatorFactors, DefaultMeasurementsAreInactive) {
  EXPECT_FALSE(RelativePoseMeasurement{}.active);
  EXPECT_FALSE(GyroRotationMeasurement{}.active);
  EXPECT_FALSE(BiasRandomWalkMeasurement{}.active);
  EXPECT_FALSE(InclinometerMeasurement{}.active);
  EXPECT_FALSE(GpsPositionMeasurement{}.active);
  EXPECT_FALSE(AltimeterMeasurement{}.active);
  EXPECT_FALSE(PosePriorMeasurement{}.active);
}

TEST(EstimatorFactors, NonFiniteParametersFail) {
  std::mt19937_64 rng(5);
  const AllFactors a = make_all(rng);
  for (const Bound& b : bind_all(a)) {
    for (std::size_t k = 0; k < b.vars.size(); ++k) {
      for (std::size_t c = 0; c < b.vars[k].x.size(); ++c) {
        for (double bad : {kNan, std::numeric_limits<double>::infinity()}) {
          std::vector<Var> vars = b.vars;
          vars[k].x[c] = bad;
          std::vector<double> r;
          std::vector<std::vector<double>> jac;
          EXPECT_FALSE(eval(*b.factor, vars, r, &jac)) << b.name << " variable " << k << " entry " << c;
          EXPECT_FALSE(eval(*b.factor, vars, r, nullptr)) << b.name << " variable " << k << " entry " << c;
        }
      }
    }
    // The finite state itself evaluates.
    std::vector<double> r;
    EXPECT_TRUE(eval(*b.factor, b.vars, r, nullptr)) << b.name;
  }
}

TEST(EstimatorFactors, NonFiniteMeasurementsFail) {
  std::mt19937_64 rng(6);
  AllFactors a = make_all(rng);
  a.vo.measurement().translation_m.x() = kNan;
  a.gyro.measurement().d_rotation_d_bias(1, 2) = kNan;
  a.bias_rw.measurement().sqrt_information(0, 1) = kNan;
  a.incl.measurement().sqrt_information(1, 1) = kNan;
  a.gps.measurement().antenna_position_world_m.z() = kNan;
  a.alt.measurement().height_above_water_m = kNan;
  a.prior.measurement().r0[8] = kNan;
  for (const Bound& b : bind_all(a)) {
    std::vector<double> r;
    std::vector<std::vector<double>> jac;
    EXPECT_FALSE(eval(*b.factor, b.vars, r, &jac)) << b.name;
  }
}

TEST(EstimatorFactors, EvaluateDoesNotAllocate) {
  std::mt19937_64 rng(8);
  AllFactors a = make_all(rng);
  const std::vector<Bound> bound = bind_all(a);
  // Buffers prepared outside the counted scope.
  struct Buffers {
    std::vector<const double*> params;
    std::vector<double> r;
    std::vector<std::vector<double>> jac;
    std::vector<double*> jp;
  };
  std::vector<Buffers> bufs(bound.size());
  for (std::size_t i = 0; i < bound.size(); ++i) {
    for (const Var& v : bound[i].vars) {
      bufs[i].params.push_back(v.x.data());
      bufs[i].jac.emplace_back(
          static_cast<std::size_t>(bound[i].factor->residual_dim() * v.manifold->tangent_size()), 0.0);
    }
    for (auto& j : bufs[i].jac) bufs[i].jp.push_back(j.data());
    bufs[i].r.assign(static_cast<std::size_t>(bound[i].factor->residual_dim()), 0.0);
  }
  bool all_ok = true;
  std::uint64_t allocations = 0;
  {
    rivermap::test::AllocationScope scope;
    for (int pass = 0; pass < 2; ++pass) {
      for (std::size_t i = 0; i < bound.size(); ++i) {
        all_ok = bound[i].factor->evaluate(bufs[i].params.data(), bufs[i].r.data(), bufs[i].jp.data()) && all_ok;
      }
      // Mutating a measurement in place, and the inactive path.
      a.gps.measurement().antenna_position_world_m.x() += 1.0;
      a.incl.measurement().set_gravity_direction(Eigen::Vector3d(0.1, 0.2, 0.9));
      a.alt.measurement().active = pass == 0;
    }
    allocations = scope.allocations();
  }
  EXPECT_TRUE(all_ok);
  EXPECT_EQ(allocations, 0u);
}

// ---------------------------------------------------------------------------
// Known answers per factor.

TEST(RelativePose, ZeroAtTruthAndWhitenedPoseGraphResidual) {
  std::mt19937_64 rng(11);
  for (int s = 0; s < kRandomStates; ++s) {
    const Se3 ti = random_pose(rng);
    const Se3 tj = random_pose(rng);
    const Se3 z = ti.inverse() * tj;
    VoRelativePoseFactor f;
    f.measurement() = {z.t_m, z.q, random_sqrt_info<6>(rng), true};
    EXPECT_LT(residual_vec(f, {pose_var(ti), pose_var(tj)}).norm(), kZeroTol);
    // Another measurement: exactly S times the pose-graph edge residual.
    const Se3 z2 = random_pose(rng);
    f.measurement().translation_m = z2.t_m;
    f.measurement().rotation = z2.q;
    const Vector6d expected = f.measurement().sqrt_information * pose_graph_residual(ti, tj, z2, nullptr, nullptr);
    EXPECT_LT((residual_vec(f, {pose_var(ti), pose_var(tj)}) - expected).norm(), kExactTol);
  }
}

TEST(GyroRotation, ZeroAtTruthFromPreintegratedConstantRate) {
  constexpr double kRateHz = 200.0;
  constexpr double kDurationS = 1.5;
  const int samples = static_cast<int>(std::lround(kRateHz * kDurationS));
  const Eigen::Vector3d omega_rad_s(0.4, -0.3, 0.7);
  const Eigen::Vector3d bias_true_rad_s(0.01, -0.02, 0.005);
  std::mt19937_64 rng(12);
  const Se3 t_i = random_pose(rng);
  const Se3 t_j{t_i.q * so3_exp(omega_rad_s * kDurationS), t_i.t_m + Eigen::Vector3d(1.0, 2.0, 0.5)};
  GyroPreintegrator pre({.gyro_noise_density_rad_s_sqrt_hz = 2e-3, .max_dt_s = 0.02});
  pre.reset(bias_true_rad_s);
  for (int k = 0; k < samples; ++k) ASSERT_TRUE(pre.add(omega_rad_s + bias_true_rad_s, 1.0 / kRateHz));
  GyroRotationFactor f;
  ASSERT_TRUE(pre.fill_measurement(f.measurement()));
  EXPECT_LT(residual_vec(f, {pose_var(t_i), pose_var(t_j), bias_var(bias_true_rad_s)}).norm(), kZeroTol);

  // Integrated at a wrong bias_hat: the first-order bias correction at the
  // true bias removes most of the error (what remains is second order).
  const Eigen::Vector3d bias_error_rad_s(0.02, 0.01, -0.015);
  pre.reset(bias_true_rad_s + bias_error_rad_s);
  for (int k = 0; k < samples; ++k) ASSERT_TRUE(pre.add(omega_rad_s + bias_true_rad_s, 1.0 / kRateHz));
  ASSERT_TRUE(pre.fill_measurement(f.measurement()));
  f.measurement().sqrt_information.setIdentity();
  const double r_uncorrected =
      residual_vec(f, {pose_var(t_i), pose_var(t_j), bias_var(bias_true_rad_s + bias_error_rad_s)}).norm();
  const double r_corrected = residual_vec(f, {pose_var(t_i), pose_var(t_j), bias_var(bias_true_rad_s)}).norm();
  EXPECT_NEAR(r_uncorrected, bias_error_rad_s.norm() * kDurationS, 0.2 * bias_error_rad_s.norm() * kDurationS);
  constexpr double kSecondOrderRatio = 0.02;
  EXPECT_LT(r_corrected, kSecondOrderRatio * r_uncorrected) << r_corrected << " vs " << r_uncorrected;
}

TEST(GyroRotation, KnownResidualIsLogOfRotationError) {
  std::mt19937_64 rng(13);
  const Se3 t_i = random_pose(rng);
  const Eigen::Vector3d err_rad(0.05, -0.1, 0.02);
  GyroRotationFactor f;
  GyroRotationMeasurement& m = f.measurement();
  m.delta_q = so3_exp(Eigen::Vector3d(0.3, 0.2, -0.1));
  m.bias_hat_rad_s.setZero();
  m.d_rotation_d_bias.setZero();
  m.sqrt_information = random_sqrt_info<3>(rng);
  m.active = true;
  // R_j = R_i dR Exp(err): r = S err.
  const Se3 t_j{t_i.q * m.delta_q * so3_exp(err_rad), Eigen::Vector3d::Zero()};
  const Eigen::VectorXd r = residual_vec(f, {pose_var(t_i), pose_var(t_j), bias_var(Eigen::Vector3d::Zero())});
  EXPECT_LT((r - m.sqrt_information * err_rad).norm(), kExactTol);
}

TEST(BiasRandomWalk, KnownResidual) {
  std::mt19937_64 rng(14);
  BiasRandomWalkFactor f;
  f.measurement().sqrt_information = random_sqrt_info<3>(rng);
  f.measurement().active = true;
  const Eigen::Vector3d b_i(0.01, 0.02, -0.03);
  const Eigen::Vector3d b_j(0.015, 0.0, -0.01);
  EXPECT_LT(residual_vec(f, {bias_var(b_i), bias_var(b_i)}).norm(), kExactTol);
  EXPECT_LT((residual_vec(f, {bias_var(b_i), bias_var(b_j)}) - f.measurement().sqrt_information * (b_j - b_i)).norm(),
            kExactTol);
}

TEST(Inclinometer, ZeroAtTruthFromSpecificForce) {
  std::mt19937_64 rng(15);
  for (int s = 0; s < kRandomStates; ++s) {
    const Se3 t = random_pose(rng);
    const Eigen::Vector3d f_body_m_s2 = -(t.q.conjugate() * kGravityWorld_m_s2);  // at rest
    InclinometerFactor f;
    ASSERT_TRUE(f.measurement().set_from_specific_force(f_body_m_s2));
    f.measurement().sqrt_information = random_sqrt_info<2>(rng);
    f.measurement().active = true;
    EXPECT_LT(residual_vec(f, {pose_var(t)}).norm(), kZeroTol);
    // Level body (FRD: z down): the accelerometer reads (0, 0, -g), gravity points +z in body.
    ASSERT_TRUE(f.measurement().set_from_specific_force(Eigen::Vector3d(0.0, 0.0, -9.80665)));
    EXPECT_LT((f.measurement().gravity_direction_body() - Eigen::Vector3d::UnitZ()).norm(), kExactTol);
  }
}

TEST(Inclinometer, BasisIsOrthonormalAndOrthogonalToDirection) {
  std::mt19937_64 rng(16);
  InclinometerMeasurement m;
  for (int s = 0; s < 100; ++s) {
    Eigen::Vector3d d = random_vec(rng, 1.0);
    if (s < 3) d = Eigen::Vector3d::Unit(s);  // axis-aligned
    ASSERT_TRUE(m.set_gravity_direction(3.0 * d));
    const Eigen::Matrix<double, 3, 2>& b = m.basis();
    EXPECT_LT((b.transpose() * b - Eigen::Matrix2d::Identity()).norm(), kExactTol);
    EXPECT_LT((b.transpose() * m.gravity_direction_body()).norm(), kExactTol);
    EXPECT_NEAR(m.gravity_direction_body().norm(), 1.0, kExactTol);
  }
  const InclinometerMeasurement before = m;
  EXPECT_FALSE(m.set_gravity_direction(Eigen::Vector3d::Zero()));
  EXPECT_FALSE(m.set_gravity_direction(Eigen::Vector3d(kNan, 0.0, 1.0)));
  EXPECT_EQ(m.gravity_direction_body(), before.gravity_direction_body());
  EXPECT_EQ(m.basis(), before.basis());
}

TEST(Inclinometer, YawIsUnobservable) {
  std::mt19937_64 rng(17);
  for (int s = 0; s < kRandomStates; ++s) {
    AllFactors a = make_all(rng);
    const Se3& t = a.t_i;
    // Rotating about world z (any angle) leaves the residual unchanged.
    const Eigen::VectorXd r0 = residual_vec(a.incl, {pose_var(t)});
    for (double yaw_rad : {0.3, -1.2, 2.5}) {
      const Se3 yawed{so3_exp(yaw_rad * Eigen::Vector3d::UnitZ()) * t.q, t.t_m};
      EXPECT_LT((residual_vec(a.incl, {pose_var(yawed)}) - r0).norm(), kExactTol);
    }
    // The Jacobian along the body-frame world-z axis (the yaw direction of
    // the right perturbation) is zero; the translation columns too.
    std::vector<double> r;
    std::vector<std::vector<double>> jac;
    ASSERT_TRUE(eval(a.incl, {pose_var(t)}, r, &jac));
    const Eigen::Map<const Eigen::Matrix<double, 2, 6, Eigen::RowMajor>> j(jac[0].data());
    const Eigen::Vector3d yaw_axis_body = t.q.conjugate() * Eigen::Vector3d::UnitZ();
    EXPECT_LT((j.rightCols<3>() * yaw_axis_body).norm(), kExactTol);
    EXPECT_EQ(j.leftCols<3>().cwiseAbs().maxCoeff(), 0.0);
    // Roll and pitch are observable: the rotation block has rank 2.
    const Eigen::Matrix<double, 2, 3> j_rot = j.rightCols<3>();
    constexpr double kMinGramDeterminant = 1e-3;  // prod of squared singular values
    EXPECT_GT((j_rot * j_rot.transpose()).determinant(), kMinGramDeterminant);
  }
}

TEST(GpsPosition, ZeroAtTruthAndKnownResidual) {
  std::mt19937_64 rng(18);
  for (int s = 0; s < kRandomStates; ++s) {
    const Se3 t = random_pose(rng);
    GpsPositionFactor f;
    GpsPositionMeasurement& m = f.measurement();
    m.lever_arm_body_m = Eigen::Vector3d(0.2, -0.4, -0.3);
    m.antenna_position_world_m = t.t_m + t.rotation() * m.lever_arm_body_m;
    m.sqrt_information = random_sqrt_info<3>(rng);
    m.active = true;
    EXPECT_LT(residual_vec(f, {pose_var(t)}).norm(), kZeroTol);
    const Eigen::Vector3d offset_m(1.0, -2.0, 0.5);
    m.antenna_position_world_m -= offset_m;
    EXPECT_LT((residual_vec(f, {pose_var(t)}) - m.sqrt_information * offset_m).norm(), kZeroTol);
  }
}

TEST(Altimeter, ZeroAtTruthAndKnownResidual) {
  std::mt19937_64 rng(19);
  for (int s = 0; s < kRandomStates; ++s) {
    const Se3 t = random_pose(rng);
    AltimeterFactor f;
    AltimeterMeasurement& m = f.measurement();
    m.lever_arm_body_m = Eigen::Vector3d(0.0, 0.1, 0.35);
    m.water_level_z_m = 12.5;
    m.height_above_water_m = (t.t_m + t.rotation() * m.lever_arm_body_m).z() - m.water_level_z_m;
    m.sqrt_information = 4.0;
    m.active = true;
    EXPECT_LT(residual_vec(f, {pose_var(t)}).norm(), kZeroTol);
    constexpr double kOffsetM = 0.25;  // the sensor reads 25 cm less than the state predicts
    m.height_above_water_m -= kOffsetM;
    EXPECT_NEAR(residual_vec(f, {pose_var(t)})[0], m.sqrt_information * kOffsetM, kZeroTol);
  }
}

TEST(PosePrior, ResidualIsSqrtInfoTimesTangentOffsetPlusR0) {
  std::mt19937_64 rng(20);
  for (int s = 0; s < kRandomStates; ++s) {
    const Se3 lin = random_pose(rng);
    PosePriorFactor f;
    PosePriorMeasurement& m = f.measurement();
    m.t_lin_m = lin.t_m;
    m.q_lin = lin.q;
    m.bias_lin_rad_s = random_vec(rng, 0.05);
    m.sqrt_information = random_sqrt_info<9>(rng);
    m.r0 = Vector9d::Random();
    m.active = true;
    EXPECT_LT((residual_vec(f, {pose_var(lin), bias_var(m.bias_lin_rad_s)}) - m.r0).norm(), kExactTol);
    // x = x_lin (+) delta: d = delta exactly.
    const Vector6d delta = test::random_delta(rng, 1.0, 0.7);
    const Eigen::Vector3d db = random_vec(rng, 0.01);
    Vector9d d;
    d << delta, db;
    const Eigen::VectorXd r =
        residual_vec(f, {pose_var(se3_plus(lin, delta)), bias_var(m.bias_lin_rad_s + db)});
    EXPECT_LT((r - (m.sqrt_information * d + m.r0)).norm(), kZeroTol);
  }
}

// A small solve: GPS with lever arms, inclinometer and a weak prior recover a
// known pose (a known answer through the sparse LM with identity information).
TEST(EstimatorFactors, SolverRecoversKnownPose) {
  const Se3 truth{so3_exp(Eigen::Vector3d(0.1, -0.2, 1.0)), Eigen::Vector3d(5.0, -3.0, 10.0)};
  Problem p;
  auto se3 = std::make_shared<Se3Manifold>();
  auto euclid = std::make_shared<EuclideanManifold>(3);
  const Se3 init{truth.q * so3_exp(Eigen::Vector3d(0.2, 0.1, -0.3)), truth.t_m + Eigen::Vector3d(1.0, 1.0, -1.0)};
  const VariableId pose = *p.add_variable(se3_to_params(init), se3);
  const std::array<double, 3> zero_bias = {0.0, 0.0, 0.0};
  const VariableId bias = *p.add_variable(zero_bias, euclid);
  const std::vector<Eigen::Vector3d> arms = {{1.0, 0.0, 0.0}, {0.0, 1.0, 0.0}, {0.0, 0.0, 1.0}};
  for (const Eigen::Vector3d& l : arms) {
    auto f = std::make_unique<GpsPositionFactor>();
    f->measurement() = {truth * l, l, 10.0 * Eigen::Matrix3d::Identity(), true};
    const VariableId vars[1] = {pose};
    ASSERT_TRUE(p.add_factor(std::move(f), vars, Eigen::Matrix3d::Identity()).is_ok());
  }
  auto incl = std::make_unique<InclinometerFactor>();
  ASSERT_TRUE(incl->measurement().set_from_specific_force(-(truth.q.conjugate() * kGravityWorld_m_s2)));
  incl->measurement().active = true;
  const VariableId incl_vars[1] = {pose};
  ASSERT_TRUE(p.add_factor(std::move(incl), incl_vars, Eigen::Matrix2d::Identity()).is_ok());
  auto prior = std::make_unique<PosePriorFactor>();
  prior->measurement().sqrt_information = 1e-3 * Matrix9d::Identity();
  prior->measurement().t_lin_m = truth.t_m;
  prior->measurement().q_lin = truth.q;
  prior->measurement().active = true;
  const VariableId prior_vars[2] = {pose, bias};
  ASSERT_TRUE(p.add_factor(std::move(prior), prior_vars, Matrix9d::Identity()).is_ok());
  auto empty = std::make_unique<AltimeterFactor>();  // an inactive slot
  ASSERT_TRUE(p.add_factor(std::move(empty), incl_vars, Eigen::Matrix<double, 1, 1>::Identity()).is_ok());
  SparseLm lm;
  const Result<LmReport> r = lm.solve(p, LmOptions{});
  ASSERT_TRUE(r.is_ok());
  const Se3 est = se3_from_params(p.value(pose).data());
  EXPECT_LT((est.t_m - truth.t_m).norm(), 1e-8);
  EXPECT_LT(so3_log(truth.q.conjugate() * est.q).norm(), 1e-8);
}

// ---------------------------------------------------------------------------
// sqrt_information_from_covariance

template <int N>
Eigen::Matrix<double, N, N> random_spd(std::mt19937_64& rng) {
  const Eigen::Matrix<double, N, N> a = random_sqrt_info<N>(rng) + 0.3 * Eigen::Matrix<double, N, N>::Random();
  return a * a.transpose() + 0.1 * Eigen::Matrix<double, N, N>::Identity();
}

template <int N>
void expect_sqrt_info_ok(const Eigen::Matrix<double, N, N>& cov) {
  Eigen::Matrix<double, N, N> s;
  ASSERT_TRUE(sqrt_information_from_covariance<N>(cov, s));
  EXPECT_LT((s.transpose() * s * cov - Eigen::Matrix<double, N, N>::Identity()).cwiseAbs().maxCoeff(), 1e-9);
  for (int i = 0; i < N; ++i) {
    for (int j = 0; j < i; ++j) EXPECT_EQ(s(i, j), 0.0);
  }
}

TEST(SqrtInformation, FixedSizeIsUpperTriangularSquareRootOfInverse) {
  std::mt19937_64 rng(21);
  for (int s = 0; s < 20; ++s) {
    expect_sqrt_info_ok<1>(random_spd<1>(rng));
    expect_sqrt_info_ok<2>(random_spd<2>(rng));
    expect_sqrt_info_ok<3>(random_spd<3>(rng));
    expect_sqrt_info_ok<6>(random_spd<6>(rng));
    expect_sqrt_info_ok<9>(random_spd<9>(rng));
  }
  // Diagonal: S = diag(1 / sigma).
  Eigen::Matrix3d s;
  ASSERT_TRUE(sqrt_information_from_covariance<3>(Eigen::Vector3d(4.0, 0.25, 9.0).asDiagonal().toDenseMatrix(), s));
  EXPECT_LT((s - Eigen::Vector3d(0.5, 2.0, 1.0 / 3.0).asDiagonal().toDenseMatrix()).norm(), kExactTol);
}

TEST(SqrtInformation, DynamicRefVersion) {
  std::mt19937_64 rng(22);
  const Eigen::Matrix<double, 6, 6> big = random_spd<6>(rng);
  Eigen::MatrixXd s(4, 4);
  ASSERT_TRUE(sqrt_information_from_covariance(big.topLeftCorner<4, 4>(), s));
  const Eigen::Matrix4d c = big.topLeftCorner<4, 4>();
  EXPECT_LT((s.transpose() * s * c - Eigen::Matrix4d::Identity()).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_EQ(s(3, 0), 0.0);
  Eigen::MatrixXd wrong_size(3, 3);
  EXPECT_FALSE(sqrt_information_from_covariance(big.topLeftCorner<4, 4>(), wrong_size));
}

TEST(SqrtInformation, RejectsNonPositiveDefiniteAndNonFinite) {
  Eigen::Matrix3d s = Eigen::Matrix3d::Constant(5.0);
  const Eigen::Matrix3d untouched = s;
  EXPECT_FALSE(sqrt_information_from_covariance<3>(Eigen::Vector3d(1.0, -1.0, 1.0).asDiagonal().toDenseMatrix(), s));
  EXPECT_FALSE(sqrt_information_from_covariance<3>(Eigen::Matrix3d::Zero(), s));
  EXPECT_FALSE(sqrt_information_from_covariance<3>(Eigen::Matrix3d::Ones(), s));  // PSD, singular
  Eigen::Matrix3d nan_cov = Eigen::Matrix3d::Identity();
  nan_cov(1, 1) = kNan;
  EXPECT_FALSE(sqrt_information_from_covariance<3>(nan_cov, s));
  Eigen::Matrix3d inf_cov = Eigen::Matrix3d::Identity();
  inf_cov(0, 2) = inf_cov(2, 0) = std::numeric_limits<double>::infinity();
  EXPECT_FALSE(sqrt_information_from_covariance<3>(inf_cov, s));
  Eigen::Matrix3d asym = Eigen::Matrix3d::Identity();
  asym(0, 1) = 0.5;
  EXPECT_FALSE(sqrt_information_from_covariance<3>(asym, s));
  EXPECT_EQ(s, untouched);
}

}  // namespace
}  // namespace rivermap::state_estimator
