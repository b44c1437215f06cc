// The sparse LM: known answers on small problems and on synthetic pose
// graphs (noise-free, noisy, with a gross outlier under Huber / Cauchy),
// constant variables, one symbolic analysis per solve, and no heap
// allocation in the iteration loop.
#include "modules/state_estimator/sparse_lm.hpp"

#include <gtest/gtest.h>
#include <suitesparse/SuiteSparse_config.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>

#include "modules/state_estimator/pose_graph.hpp"
#include "modules/state_estimator/test/test_graphs.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::state_estimator {
namespace {

// Rosenbrock as least squares: r = [10 (y - x^2); 1 - x], minimum 0 at (1, 1).
class RosenbrockFactor final : public Factor {
 public:
  int residual_dim() const override { return 2; }
  bool evaluate(const double* const* p, double* r, double* const* j) const override {
    const double x = p[0][0];
    const double y = p[0][1];
    r[0] = 10.0 * (y - x * x);
    r[1] = 1.0 - x;
    if (j != nullptr && j[0] != nullptr) {
      j[0][0] = -20.0 * x;
      j[0][1] = 10.0;
      j[0][2] = -1.0;
      j[0][3] = 0.0;
    }
    return true;
  }
};

// r = x - target (Euclidean, any size up to 3).
class PriorFactor final : public Factor {
 public:
  explicit PriorFactor(Eigen::Vector3d target) : target_(std::move(target)) {}
  void set_target(const Eigen::Vector3d& target) { target_ = target; }
  int residual_dim() const override { return 3; }
  bool evaluate(const double* const* p, double* r, double* const* j) const override {
    for (int k = 0; k < 3; ++k) r[k] = p[0][k] - target_[k];
    if (j != nullptr && j[0] != nullptr) {
      for (int k = 0; k < 9; ++k) j[0][k] = (k % 4 == 0) ? 1.0 : 0.0;
    }
    return true;
  }

 private:
  Eigen::Vector3d target_;
};

// r = x_b - x_a - offset.
class DifferenceFactor final : public Factor {
 public:
  explicit DifferenceFactor(Eigen::Vector3d offset) : offset_(std::move(offset)) {}
  int residual_dim() const override { return 3; }
  bool evaluate(const double* const* p, double* r, double* const* j) const override {
    for (int k = 0; k < 3; ++k) r[k] = p[1][k] - p[0][k] - offset_[k];
    for (int s = 0; s < 2; ++s) {
      if (j == nullptr || j[s] == nullptr) continue;
      for (int k = 0; k < 9; ++k) j[s][k] = (k % 4 == 0) ? (s == 0 ? -1.0 : 1.0) : 0.0;
    }
    return true;
  }

 private:
  Eigen::Vector3d offset_;
};

TEST(SparseLm, RosenbrockJacobianMatchesFiniteDifferences) {
  const RosenbrockFactor f;
  for (double x : {-1.2, 0.0, 0.7, 2.0}) {
    const double p[2] = {x, 0.3};
    const double* params[1] = {p};
    double r[2];
    double jac[4];
    double* jacs[1] = {jac};
    ASSERT_TRUE(f.evaluate(params, r, jacs));
    constexpr double kH = 1e-6;
    for (int c = 0; c < 2; ++c) {
      double pp[2] = {p[0], p[1]};
      double pm[2] = {p[0], p[1]};
      pp[c] += kH;
      pm[c] -= kH;
      double rp[2];
      double rm[2];
      const double* a[1] = {pp};
      const double* b[1] = {pm};
      ASSERT_TRUE(f.evaluate(a, rp, nullptr));
      ASSERT_TRUE(f.evaluate(b, rm, nullptr));
      for (int k = 0; k < 2; ++k) EXPECT_NEAR(jac[k * 2 + c], (rp[k] - rm[k]) / (2 * kH), 1e-7);
    }
  }
}

TEST(SparseLm, RosenbrockConvergesToKnownMinimum) {
  for (LinearSolver ls : {LinearSolver::kAuto, LinearSolver::kSimplicial, LinearSolver::kSupernodal}) {
    Problem p;
    const double x0[2] = {-1.2, 1.0};
    const VariableId v = *p.add_variable(x0, std::make_shared<EuclideanManifold>(2));
    const VariableId vars[1] = {v};
    ASSERT_TRUE(p.add_factor(std::make_unique<RosenbrockFactor>(), vars, Eigen::Matrix2d::Identity()).is_ok());
    LmOptions o;
    o.linear_solver = ls;
    o.max_iterations = 200;
    SparseLm lm;
    Result<LmReport> r = lm.solve(p, o);
    ASSERT_TRUE(r.is_ok()) << r.status().to_string();
    EXPECT_NEAR(p.value(v)[0], 1.0, 1e-8);
    EXPECT_NEAR(p.value(v)[1], 1.0, 1e-8);
    EXPECT_LT(r->final_cost, 1e-20);
    EXPECT_NEAR(r->initial_cost, 0.5 * (100.0 * 0.44 * 0.44 + 2.2 * 2.2), 1e-12);
    EXPECT_EQ(r->reason, StopReason::kGradientTolerance);
    EXPECT_EQ(r->analyze_calls, 1);
  }
}

TEST(SparseLm, ConstantVariablesStayBitExactAndAnchorTheChain) {
  // x0 (constant) -- x1 -- x2 with exact offsets: the answer is x0 + offsets.
  Problem p;
  auto m = std::make_shared<EuclideanManifold>(3);
  const double a[3] = {1.0, 2.0, 3.0};
  const double z[3] = {0.0, 0.0, 0.0};
  const VariableId v0 = *p.add_variable(a, m);
  const VariableId v1 = *p.add_variable(z, m);
  const VariableId v2 = *p.add_variable(z, m);
  ASSERT_TRUE(p.set_constant(v0).is_ok());
  const VariableId e01[2] = {v0, v1};
  const VariableId e12[2] = {v1, v2};
  ASSERT_TRUE(p.add_factor(std::make_unique<DifferenceFactor>(Eigen::Vector3d(1, 0, 0)), e01,
                           Eigen::Matrix3d::Identity() * 4.0)
                  .is_ok());
  ASSERT_TRUE(p.add_factor(std::make_unique<DifferenceFactor>(Eigen::Vector3d(0, 1, 0)), e12,
                           Eigen::Matrix3d::Identity())
                  .is_ok());
  SparseLm lm;
  Result<LmReport> r = lm.solve(p, LmOptions{});
  ASSERT_TRUE(r.is_ok());
  EXPECT_EQ(p.value(v0)[0], 1.0);
  EXPECT_EQ(p.value(v0)[1], 2.0);
  EXPECT_EQ(p.value(v0)[2], 3.0);
  EXPECT_NEAR(p.value(v1)[0], 2.0, 1e-10);
  EXPECT_NEAR(p.value(v2)[1], 3.0, 1e-10);
  EXPECT_NEAR(p.value(v2)[2], 3.0, 1e-10);
  EXPECT_LT(r->final_cost, 1e-20);
}

TEST(SparseLm, RejectsBadFactorsAndInformation) {
  Problem p;
  auto m = std::make_shared<EuclideanManifold>(3);
  const double z[3] = {0, 0, 0};
  const VariableId v = *p.add_variable(z, m);
  const VariableId twice[2] = {v, v};
  EXPECT_FALSE(p.add_factor(std::make_unique<DifferenceFactor>(Eigen::Vector3d::Zero()), twice,
                            Eigen::Matrix3d::Identity())
                   .is_ok());
  const VariableId one[1] = {v};
  Eigen::Matrix3d not_pd = Eigen::Matrix3d::Identity();
  not_pd(2, 2) = -1.0;
  EXPECT_FALSE(p.add_factor(std::make_unique<PriorFactor>(Eigen::Vector3d::Zero()), one, not_pd).is_ok());
  EXPECT_FALSE(p.add_factor(std::make_unique<PriorFactor>(Eigen::Vector3d::Zero()), one, Eigen::Matrix2d::Identity())
                   .is_ok());
  const VariableId unknown[1] = {7};
  EXPECT_FALSE(p.add_factor(std::make_unique<PriorFactor>(Eigen::Vector3d::Zero()), unknown,
                            Eigen::Matrix3d::Identity())
                   .is_ok());
}

TEST(SparseLm, LossFunctionsAndWeights) {
  const RobustLoss huber{LossKind::kHuber, 2.0};
  EXPECT_DOUBLE_EQ(loss_rho(huber, 1.0), 1.0);
  EXPECT_DOUBLE_EQ(loss_rho(huber, 16.0), 2.0 * 2.0 * 4.0 - 4.0);
  EXPECT_DOUBLE_EQ(loss_weight(huber, 16.0), 0.5);
  const RobustLoss cauchy{LossKind::kCauchy, 1.0};
  EXPECT_DOUBLE_EQ(loss_weight(cauchy, 3.0), 0.25);
  EXPECT_NEAR(loss_rho(cauchy, 3.0), std::log(4.0), 1e-15);
  // rho' = weight, by central differences.
  for (const RobustLoss& l : {huber, cauchy}) {
    for (double s : {0.5, 3.0, 50.0}) {
      EXPECT_NEAR((loss_rho(l, s + 1e-6) - loss_rho(l, s - 1e-6)) / 2e-6, loss_weight(l, s), 1e-8);
    }
  }
}

TEST(PoseGraphLm, NoiseFreeCircleConvergesToTruth) {
  test::SyntheticOptions so;
  const test::SyntheticGraph s = test::make_circle_graph(so);
  LmOptions o;
  const auto t_start = std::chrono::steady_clock::now();
  Result<PoseGraphResult> r = optimize_pose_graph(s.graph, o);
  [[maybe_unused]] const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_GT(r->report.initial_cost, 1.0);
  EXPECT_LT(r->report.final_cost, 1e-12);
  EXPECT_EQ(r->fixed_vertex_id, 0);
  double dt = 0;
  double dr = 0;
  test::max_pose_error(r->optimized, s.truth, dt, dr);
  EXPECT_LT(dt, 1e-7);
  EXPECT_LT(dr, 1e-8);
  EXPECT_EQ(r->report.analyze_calls, 1);
  std::printf("noise-free circle: %zu poses %zu edges, cost %.3e -> %.3e, %d iterations (%d accepted), %s, "
              "%.2f ms, max err %.2e m %.2e rad\n",
              s.graph.vertices.size(), s.graph.edges.size(), r->report.initial_cost, r->report.final_cost,
              r->report.iterations, r->report.accepted_steps, stop_reason_name(r->report.reason), seconds * 1e3,
              dt, dr);
}

TEST(PoseGraphLm, LargeInitialErrorsStillConverge) {
  test::SyntheticOptions so;
  so.init_sigma_m = 1.0;
  so.init_sigma_rad = 0.3;
  so.seed = 4;
  const test::SyntheticGraph s = test::make_circle_graph(so);
  const auto t_start = std::chrono::steady_clock::now();
  Result<PoseGraphResult> r = optimize_pose_graph(s.graph, LmOptions{});
  [[maybe_unused]] const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  ASSERT_TRUE(r.is_ok());
  EXPECT_LT(r->report.final_cost, 1e-12);
  std::printf("large init error: cost %.3e -> %.3e in %d iterations\n", r->report.initial_cost, r->report.final_cost,
              r->report.iterations);
}

TEST(PoseGraphLm, NoisyMeasurementsLowerCostAndMeetGradientTolerance) {
  for (std::uint64_t seed : {1u, 2u, 3u}) {
    test::SyntheticOptions so;
    so.meas_sigma_m = 0.1;    // = 1/sqrt(info_translation)
    so.meas_sigma_rad = 0.015;
    so.seed = seed;
    const test::SyntheticGraph s = test::make_circle_graph(so);
    LmOptions o;
    o.function_tolerance = 0.0;  // stop on the gradient only
    o.step_tolerance = 0.0;
    o.gradient_tolerance = 1e-8;
    const auto t_start = std::chrono::steady_clock::now();
    Result<PoseGraphResult> r = optimize_pose_graph(s.graph, o);
    [[maybe_unused]] const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
    ASSERT_TRUE(r.is_ok());
    EXPECT_LT(r->report.final_cost, r->report.initial_cost);
    EXPECT_EQ(r->report.reason, StopReason::kGradientTolerance);
    EXPECT_LE(r->report.gradient_max_norm, o.gradient_tolerance);
    // chi^2 per residual near 1 at the optimum (6 residuals per edge, 6 dof per free pose).
    const double dof = 6.0 * static_cast<double>(s.graph.edges.size() - (s.graph.vertices.size() - 1));
    EXPECT_GT(2.0 * r->report.final_cost / dof, 0.2);
    EXPECT_LT(2.0 * r->report.final_cost / dof, 5.0);
    double dt = 0;
    double dr = 0;
    test::max_pose_error(r->optimized, s.truth, dt, dr);
    EXPECT_LT(dt, 1.0);
    std::printf("noisy seed %lu: cost %.3f -> %.3f (chi2/dof %.2f), %d iterations, |g| %.1e, %.2f ms, max err %.3f m\n",
                static_cast<unsigned long>(seed), r->report.initial_cost, r->report.final_cost,
                2.0 * r->report.final_cost / dof, r->report.iterations, r->report.gradient_max_norm, seconds * 1e3,
                dt);
  }
}

// A wrong loop closure: pose 20 "seen" from pose 3 5 m farther than it is
// (along the line of sight, so that the graph can only give in by
// stretching, not by turning one pose: a lateral error on a 17 m lever arm
// can be absorbed by rotating pose 3 alone, which a Huber loss, linear for
// the inliers too, then prefers).
PoseGraph with_outlier(const test::SyntheticGraph& s, RobustLoss loss) {
  PoseGraph g = s.graph;
  PoseGraphEdge bad;
  bad.from_id = 3;
  bad.to_id = 20;
  bad.measurement = s.truth[3].inverse() * s.truth[20];
  bad.measurement.t_m += 5.0 * bad.measurement.t_m.normalized();
  bad.information = g.edges.front().information;
  g.edges.push_back(bad);
  g.edge_loss = loss;
  return g;
}

TEST(PoseGraphLm, RobustLossesDownweightAGrossOutlier) {
  test::SyntheticOptions so;
  so.meas_sigma_m = 0.01;
  so.meas_sigma_rad = 0.002;
  // Robust losses are non-convex: start near the truth, as from odometry
  // (a start far from it, with every edge in the loss's tail, can end in
  // a local minimum that downweights good edges).
  so.init_sigma_m = 0.02;
  so.init_sigma_rad = 0.005;
  const test::SyntheticGraph s = test::make_circle_graph(so);
  // Without a loss the outlier bends the trajectory.
  Result<PoseGraphResult> plain = optimize_pose_graph(with_outlier(s, {}), LmOptions{});
  ASSERT_TRUE(plain.is_ok());
  double dt_plain = 0;
  double dr_plain = 0;
  test::max_pose_error(plain->optimized, s.truth, dt_plain, dr_plain);
  EXPECT_GT(dt_plain, 0.3);
  // The reference: the same graph without the outlier.
  Result<PoseGraphResult> clean = optimize_pose_graph(s.graph, LmOptions{});
  ASSERT_TRUE(clean.is_ok());
  double dt_clean = 0;
  double dr_clean = 0;
  test::max_pose_error(clean->optimized, s.truth, dt_clean, dr_clean);
  for (const RobustLoss loss : {RobustLoss{LossKind::kHuber, 1.0}, RobustLoss{LossKind::kCauchy, 1.0}}) {
    const PoseGraph g = with_outlier(s, loss);
    const auto t_start = std::chrono::steady_clock::now();
    Result<PoseGraphResult> r = optimize_pose_graph(g, LmOptions{});
    [[maybe_unused]] const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
    ASSERT_TRUE(r.is_ok());
    const auto& w = r->report.robust_weights;
    ASSERT_EQ(w.size(), g.edges.size());
    const double w_bad = w.back();
    double w_good_min = 1.0;
    for (std::size_t k = 0; k + 1 < w.size(); ++k) w_good_min = std::min(w_good_min, w[k]);
    double dt = 0;
    double dr = 0;
    test::max_pose_error(r->optimized, s.truth, dt, dr);
    double dt_vs_clean = 0;
    double dr_vs_clean = 0;
    std::vector<Se3> clean_poses;
    for (const PoseGraphVertex& v : clean->optimized.vertices) clean_poses.push_back(v.pose);
    test::max_pose_error(r->optimized, clean_poses, dt_vs_clean, dr_vs_clean);
    EXPECT_LT(w_bad, 0.05);
    EXPECT_GT(w_good_min, 0.5);
    // Huber bounds the outlier's pull (a constant force d sqrt(Omega)) but
    // does not remove it: measured 0.32 m vs 2.7 m without a loss. Cauchy
    // redescends: the outlier-free optimum within 7 mm.
    const bool huber = loss.kind == LossKind::kHuber;
    EXPECT_LT(dt_vs_clean, huber ? 0.5 : 0.01);
    EXPECT_LT(dt, dt_plain / (huber ? 5.0 : 20.0));
    std::printf("%s: outlier weight %.4f (min inlier weight %.3f), max err vs truth %.4f m (no outlier: %.4f m, "
                "no loss: %.3f m), vs the outlier-free optimum %.4f m %.5f rad, %d iterations\n",
                loss.kind == LossKind::kHuber ? "huber" : "cauchy", w_bad, w_good_min, dt, dt_clean, dt_plain,
                dt_vs_clean, dr_vs_clean, r->report.iterations);
  }
}

// CHOLMOD allocates through SuiteSparse_config.malloc_func & co (Debian's
// libcholmod.so calls glibc malloc from inside the shared library, which the
// test binaries' --wrap=malloc hook does not see). Counting hooks:
std::uint64_t g_cholmod_allocs = 0;
void* counting_malloc(std::size_t n) {
  ++g_cholmod_allocs;
  return std::malloc(n);
}
void* counting_calloc(std::size_t n, std::size_t s) {
  ++g_cholmod_allocs;
  return std::calloc(n, s);
}
void* counting_realloc(void* p, std::size_t n) {
  ++g_cholmod_allocs;
  return std::realloc(p, n);
}

void build_problem(const PoseGraph& g, Problem& p) {
  auto m = std::make_shared<Se3Manifold>();
  for (const PoseGraphVertex& v : g.vertices) (void)*p.add_variable(se3_to_params(v.pose), m);
  (void)p.set_constant(0);
  for (const PoseGraphEdge& e : g.edges) {
    const VariableId vars[2] = {e.from_id, e.to_id};
    (void)*p.add_factor(std::make_unique<RelativePoseFactor>(e.measurement), vars, e.information, g.edge_loss);
  }
}

TEST(SparseLm, AnalysesOnceAndIteratesWithoutHeapAllocation) {
  for (LinearSolver ls : {LinearSolver::kSupernodal, LinearSolver::kSimplicial}) {
    test::SyntheticOptions so;
    so.poses = 200;
    so.meas_sigma_m = 0.05;
    so.meas_sigma_rad = 0.01;
    const test::SyntheticGraph s = test::make_circle_graph(so);
    Problem p;
    build_problem(with_outlier(s, RobustLoss{LossKind::kCauchy, 1.0}), p);
    LmOptions o;
    o.linear_solver = ls;
    o.function_tolerance = 0.0;
    o.gradient_tolerance = 1e-9;
    SparseLm lm;
    const auto saved = SuiteSparse_config;
    SuiteSparse_config.malloc_func = counting_malloc;
    SuiteSparse_config.calloc_func = counting_calloc;
    SuiteSparse_config.realloc_func = counting_realloc;
    g_cholmod_allocs = 0;
    ASSERT_TRUE(lm.prepare(p, o).is_ok());
    const std::uint64_t cholmod_prepare = g_cholmod_allocs;
    int steps = 0;
    std::uint64_t ours = 0;
    {
      rivermap::test::AllocationScope scope;
      while (lm.step()) ++steps;
      ++steps;  // the final step() that returned false
      ours = scope.allocations();
    }
    const std::uint64_t cholmod_steps = g_cholmod_allocs - cholmod_prepare;
    const LmReport r = lm.finish();
    SuiteSparse_config.malloc_func = saved.malloc_func;
    SuiteSparse_config.calloc_func = saved.calloc_func;
    SuiteSparse_config.realloc_func = saved.realloc_func;
    EXPECT_EQ(lm.analyze_call_count(), 1);
    EXPECT_EQ(r.analyze_calls, 1);
    EXPECT_EQ(r.factorize_calls, r.iterations + 1);  // + the warm-up in prepare()
    EXPECT_GE(r.iterations, 3);
    EXPECT_EQ(r.reason, StopReason::kGradientTolerance);
    // AllocationScope counts operator new and (non-sanitized test builds)
    // the malloc family called from this binary, which includes the
    // counting hooks above; our code's own share is the difference.
    // (Under ASan/TSan the sanitizer owns malloc: only operator new is seen,
    // and CHOLMOD's share is still counted by the SuiteSparse hooks.)
    const std::uint64_t ours_only = ours >= cholmod_steps ? ours - cholmod_steps : ours;
    EXPECT_EQ(ours_only, 0u);
    if (ls == LinearSolver::kSimplicial) {
      // cholmod_factorize on the upper-stored, naturally ordered matrix and
      // our own triangular solves: no CHOLMOD malloc in the loop either.
      EXPECT_EQ(cholmod_steps, 0u);
    } else {
      // Supernodal: CHOLMOD 3.0.14 mallocs exactly 6 blocks per
      // cholmod_factorize (cholmod_ptranspose: the lower-triangle copy, 5;
      // cholmod_super_numeric: its dense workspace, 1); cholmod_solve2: 0.
      EXPECT_EQ(cholmod_steps, 6u * static_cast<std::uint64_t>(r.iterations));
    }
    std::printf("%s: %d steps, %d factorizations, analyze %d, allocations in the loop: ours %lu, CHOLMOD %lu "
                "(prepare: CHOLMOD %lu)\n",
                ls == LinearSolver::kSupernodal ? "supernodal" : "simplicial", r.iterations, r.factorize_calls,
                r.analyze_calls, static_cast<unsigned long>(ours_only), static_cast<unsigned long>(cholmod_steps),
                static_cast<unsigned long>(cholmod_prepare));
  }
}

// A linear chain x0 - x1 - x2 (R^3 each) with a prior on x0: the covariance
// of x2 is the sum of the variances along the chain, per axis.
TEST(SparseLm, MarginalCovarianceOfALinearChainIsTheSumOfVariances) {
  for (LinearSolver ls : {LinearSolver::kSimplicial, LinearSolver::kSupernodal}) {
    Problem p;
    auto m = std::make_shared<EuclideanManifold>(3);
    const double zero[3] = {0.0, 0.0, 0.0};
    VariableId x[3];
    for (VariableId& v : x) v = *p.add_variable(zero, m);
    const Eigen::Vector3d prior_var(0.25, 1.0, 4.0);
    const Eigen::Vector3d step1_var(0.5, 0.5, 2.0);
    const Eigen::Vector3d step2_var(1.0, 3.0, 0.1);
    const VariableId v0[1] = {x[0]};
    const VariableId v01[2] = {x[0], x[1]};
    const VariableId v12[2] = {x[1], x[2]};
    (void)*p.add_factor(std::make_unique<PriorFactor>(Eigen::Vector3d(1, 2, 3)), v0,
                        Eigen::Matrix3d(prior_var.cwiseInverse().asDiagonal()));
    (void)*p.add_factor(std::make_unique<DifferenceFactor>(Eigen::Vector3d(1, 0, 0)), v01,
                        Eigen::Matrix3d(step1_var.cwiseInverse().asDiagonal()));
    (void)*p.add_factor(std::make_unique<DifferenceFactor>(Eigen::Vector3d(0, 1, 0)), v12,
                        Eigen::Matrix3d(step2_var.cwiseInverse().asDiagonal()));
    LmOptions o;
    o.linear_solver = ls;
    SparseLm lm;
    ASSERT_TRUE(lm.solve(p, o).is_ok());
    EXPECT_NEAR(p.value(x[2])[0], 2.0, 1e-9);
    EXPECT_NEAR(p.value(x[2])[1], 3.0, 1e-9);
    EXPECT_NEAR(p.value(x[2])[2], 3.0, 1e-9);
    double cov[9];
    ASSERT_TRUE(lm.marginal_covariance(x[2], cov));
    const Eigen::Vector3d expected = prior_var + step1_var + step2_var;
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) EXPECT_NEAR(cov[r * 3 + c], r == c ? expected[r] : 0.0, 1e-9) << r << c;
    }
    ASSERT_TRUE(lm.marginal_covariance(x[0], cov));
    for (int r = 0; r < 3; ++r) EXPECT_NEAR(cov[r * 4], prior_var[r], 1e-9);
  }
}

// restart(): a new measurement, the same structure; the symbolic analysis is
// reused and neither the restart nor its iterations allocate.
TEST(SparseLm, RestartReusesTheAnalysisAndDoesNotAllocate) {
  Problem p;
  auto m = std::make_shared<EuclideanManifold>(3);
  const double zero[3] = {0.0, 0.0, 0.0};
  const VariableId a = *p.add_variable(zero, m);
  const VariableId b = *p.add_variable(zero, m);
  auto prior = std::make_unique<PriorFactor>(Eigen::Vector3d(1, 2, 3));
  PriorFactor* prior_ptr = prior.get();
  const VariableId va[1] = {a};
  const VariableId vab[2] = {a, b};
  (void)*p.add_factor(std::move(prior), va, Eigen::Matrix3d::Identity());
  (void)*p.add_factor(std::make_unique<DifferenceFactor>(Eigen::Vector3d(1, 1, 1)), vab, Eigen::Matrix3d::Identity());
  LmOptions o;
  SparseLm lm;
  ASSERT_TRUE(lm.solve(p, o).is_ok());
  EXPECT_NEAR(p.value(b)[2], 4.0, 1e-9);
  int solves_checked = 0;
  std::uint64_t allocations = 0;
  {
    rivermap::test::AllocationScope scope;
    for (int k = 1; k <= 3; ++k) {
      prior_ptr->set_target(Eigen::Vector3d(1.0 * k, -2.0 * k, 0.5 * k));
      if (!lm.restart(o).is_ok()) break;
      while (lm.step()) {
      }
      if (std::abs(p.value(b)[0] - (1.0 * k + 1.0)) < 1e-9 && std::abs(p.value(b)[1] - (-2.0 * k + 1.0)) < 1e-9) {
        ++solves_checked;
      }
    }
    allocations = scope.allocations();
  }
  EXPECT_EQ(solves_checked, 3);
  EXPECT_EQ(allocations, 0u);
  EXPECT_EQ(lm.analyze_call_count(), 1);
  // A changed structure is refused, naming the reason.
  (void)*p.add_variable(zero, m);
  const Status st = lm.restart(o);
  EXPECT_FALSE(st.is_ok());
  EXPECT_NE(st.message().find("structure"), std::string::npos) << st.message();
}

// A star (a hub tied to every leaf): eliminating the leaves first keeps L
// as sparse as H; an ordering of the squared graph (every leaf linked to
// every other through the hub) would make it dense.
TEST(SparseLm, TheBlockOrderingKeepsAStarSparse) {
  constexpr int kLeaves = 50;
  constexpr int kDim = 3;
  Problem p;
  auto m = std::make_shared<EuclideanManifold>(kDim);
  const double zero[kDim] = {0.0, 0.0, 0.0};
  const VariableId hub = *p.add_variable(zero, m);
  const VariableId vh[1] = {hub};
  (void)*p.add_factor(std::make_unique<PriorFactor>(Eigen::Vector3d(1, 2, 3)), vh, Eigen::Matrix3d::Identity());
  for (int i = 0; i < kLeaves; ++i) {
    const VariableId leaf = *p.add_variable(zero, m);
    const VariableId v[2] = {hub, leaf};
    (void)*p.add_factor(std::make_unique<DifferenceFactor>(Eigen::Vector3d(i, 0, 0)), v, Eigen::Matrix3d::Identity());
  }
  SparseLm lm;
  auto r = lm.solve(p, LmOptions{});
  ASSERT_TRUE(r.is_ok());
  // Leaves first: each leaf column holds its 3x3 lower triangle (6) and its
  // 3x3 block to the hub (9); the hub's own triangle last (6).
  const double sparse_nnz = kLeaves * (6.0 + 9.0) + 6.0;
  EXPECT_LE(r->factor_nonzeros, sparse_nnz) << "the ordering filled L";
  EXPECT_NEAR(p.value(kLeaves)[0], 1.0 + (kLeaves - 1), 1e-9);
}

TEST(SparseLm, SimplicialAndSupernodalAgree) {
  test::SyntheticOptions so;
  so.meas_sigma_m = 0.05;
  so.meas_sigma_rad = 0.01;
  const test::SyntheticGraph s = test::make_circle_graph(so);
  LmOptions a;
  a.linear_solver = LinearSolver::kSupernodal;
  LmOptions b;
  b.linear_solver = LinearSolver::kSimplicial;
  Result<PoseGraphResult> ra = optimize_pose_graph(s.graph, a);
  Result<PoseGraphResult> rb = optimize_pose_graph(s.graph, b);
  ASSERT_TRUE(ra.is_ok());
  ASSERT_TRUE(rb.is_ok());
  EXPECT_NEAR(ra->report.final_cost, rb->report.final_cost, 1e-9 * ra->report.final_cost);
  for (std::size_t k = 0; k < s.graph.vertices.size(); ++k) {
    EXPECT_LT((ra->optimized.vertices[k].pose.t_m - rb->optimized.vertices[k].pose.t_m).norm(), 1e-6);
  }
}

TEST(PoseGraphLm, TimingOnALargerGraph) {
  test::SyntheticOptions so;
  so.poses = 2000;
  so.radius_m = 200.0;
  so.loop_every = 10;
  so.meas_sigma_m = 0.05;
  so.meas_sigma_rad = 0.005;
  const test::SyntheticGraph s = test::make_circle_graph(so);
  const auto t_start = std::chrono::steady_clock::now();
  Result<PoseGraphResult> r = optimize_pose_graph(s.graph, LmOptions{});
  [[maybe_unused]] const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  ASSERT_TRUE(r.is_ok());
  EXPECT_LT(r->report.final_cost, r->report.initial_cost);
  std::printf("2000 poses %zu edges: cost %.1f -> %.1f, %d iterations, %s, %.1f ms\n", s.graph.edges.size(),
              r->report.initial_cost, r->report.final_cost, r->report.iterations, stop_reason_name(r->report.reason),
              seconds * 1e3);
}

TEST(PoseGraphLm, RejectsBadGraphs) {
  PoseGraph empty;
  EXPECT_FALSE(optimize_pose_graph(empty, LmOptions{}).is_ok());
  test::SyntheticOptions so;
  so.poses = 10;
  test::SyntheticGraph s = test::make_circle_graph(so);
  s.graph.edges[2].to_id = 99;
  const Result<PoseGraphResult> r = optimize_pose_graph(s.graph, LmOptions{});
  ASSERT_FALSE(r.is_ok());
  EXPECT_NE(r.status().message().find("edge 2"), std::string::npos);
}

}  // namespace
}  // namespace rivermap::state_estimator
