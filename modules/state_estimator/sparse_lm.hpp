// rivermap::state_estimator — the sparse Levenberg-Marquardt core of the
// graph estimator: a nonlinear least-squares problem over variable blocks on
// manifolds, solved with CHOLMOD.
//
// Problem:
//   minimize F(x) = 1/2 sum_f rho_f( r_f(x)^T Omega_f r_f(x) )
// over variables x_v, each a parameter block (ambient size) with a local
// (tangent) dimension and a retraction plus(x, delta) (Manifold). A factor f
// has a residual of dimension m, touches up to kMaxFactorVariables distinct
// variables and evaluates r_f and the Jacobians dr_f/d(delta_v) w.r.t. each
// variable's LOCAL coordinates at delta = 0. Omega_f (m x m, symmetric
// positive definite) is whitened once at add time: Omega = L^T L (L upper
// triangular), r_w = L r, J_w = L J, s = |r_w|^2. rho is the robust loss
// (identity, Huber, Cauchy) with scale delta (in whitened units, i.e. sigma):
//   none:   rho(s) = s
//   Huber:  rho(s) = s                        if s <= d^2
//                    2 d sqrt(s) - d^2        otherwise
//   Cauchy: rho(s) = d^2 log(1 + s / d^2)
// Robust losses are handled by iteratively reweighted least squares: each
// linearization weights the factor by w = rho'(s) (Huber: min(1, d/sqrt(s)),
// Cauchy: 1 / (1 + s/d^2)), H = sum w J_w^T J_w, g = sum w J_w^T r_w. The
// final weights are reported per factor (w << 1: the factor was downweighted,
// e.g. a rejected loop closure).
//
// Levenberg-Marquardt (Madsen, Nielsen & Tingleff 2004, sec. 3.2, with
// Marquardt's diagonal scaling):
//   (H + lambda D) dx = -g,   D = diag(clamp(diag(H), min_diagonal, max_diagonal)),
// gain ratio rho = (F(x) - F(x (+) dx)) / (1/2 dx^T (lambda D dx - g));
// accept if rho > 0 and then lambda *= max(1/3, 1 - (2 rho - 1)^3), nu = 2;
// else lambda *= nu, nu *= 2 (Nielsen's update). A step whose predicted
// decrease is below the cost's round-off (64 ulp of F) and that does not
// raise F beyond it is accepted as rho = 1 (the cost cannot judge it; this
// lets Gauss-Newton finish the gradient at a non-zero optimum). The whole
// update is done by the variables' retractions (x (+) dx).
//
// Linear algebra: H (upper triangle, the free variables' tangent
// coordinates) is a cholmod_sparse whose pattern is computed ONCE in
// prepare() from the factor graph; values are filled in place through
// precomputed per-block-pair index maps. The fill-reducing ordering is
// computed on the BLOCK graph (cholmod_amd, one node per free variable) and
// applied by laying the blocks out in that order; cholmod_analyze then runs
// once with the natural ordering (no postorder), so that cholmod_factorize
// works on our matrix directly (with a permutation inside CHOLMOD it would
// malloc a permuted copy on every call). Every iteration runs only
// cholmod_factorize (numeric, supernodal or simplicial LL^T) and
// cholmod_solve2 into dense vectors allocated in prepare(). A numerically
// non-positive-definite system counts as a rejected step (lambda grows).
//
// Stopping (checked in this order):
//   kGradientTolerance     max_i |g_i| <= gradient_tolerance (at prepare() and
//                          after every accepted step; g in whitened, weighted units)
//   kRelativeCostDecrease  accepted step with (F_old - F_new) / F_old <= function_tolerance
//   kStepTolerance         accepted step with |dx|_2 <= step_tolerance (absolute,
//                          tangent units)
//   kDampingLimit          lambda > max_lambda: no step decreases the cost
//   kMaxIterations         max_iterations LM iterations (one linear solve each,
//                          accepted or rejected)
//   kNumericalFailure      a CHOLMOD error other than "not positive definite",
//                          or a factor not evaluable at an accepted point.
// A factor that cannot be evaluated (or is not finite) at the initial values
// makes prepare() fail with kInvalidArgument.
//
// Memory: prepare() allocates everything (pattern, index maps, Jacobian and
// residual buffers, the CHOLMOD symbolic factor and workspaces: it runs one
// warm-up numeric factorization and solve). step() performs no heap
// allocation in this code (factors must not allocate in evaluate()); what
// CHOLMOD itself mallocs per iteration depends on LinearSolver (below: none
// for the default simplicial factorization), measured in
// test/sparse_lm_test.cpp.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "platform/core/status.hpp"

namespace rivermap::state_estimator {

inline constexpr int kMaxFactorVariables = 8;
inline constexpr int kMaxTangentDim = 16;     // per variable
inline constexpr int kMaxResidualDim = 32;    // per factor

// A parameter block's manifold: ambient (stored) size, tangent size, and the
// retraction x_plus = x (+) delta (must not allocate; x_plus may alias x only
// if documented by the implementation: the solver never aliases).
class Manifold {
 public:
  virtual ~Manifold() = default;
  virtual int ambient_size() const = 0;
  virtual int tangent_size() const = 0;
  virtual void plus(const double* x, const double* delta, double* x_plus) const = 0;
};

// R^n with x (+) d = x + d.
class EuclideanManifold final : public Manifold {
 public:
  explicit EuclideanManifold(int n) : n_(n) {}
  int ambient_size() const override { return n_; }
  int tangent_size() const override { return n_; }
  void plus(const double* x, const double* delta, double* x_plus) const override;

 private:
  int n_;
};

// A pose stored as [tx ty tz qx qy qz qw] (m, unit quaternion; g2o order),
// tangent [dt (m); dtheta (rad)] applied on the right (se3.hpp):
// R' = R Exp(dtheta), t' = t + R dt.
class Se3Manifold final : public Manifold {
 public:
  static constexpr int kAmbient = 7;
  static constexpr int kTangent = 6;
  int ambient_size() const override { return kAmbient; }
  int tangent_size() const override { return kTangent; }
  void plus(const double* x, const double* delta, double* x_plus) const override;
};

// A residual term. evaluate() gets, per touched variable k (in the order
// given to Problem::add_factor), its ambient parameters params[k]; writes the
// residual (residual_dim) and, where jacobians[k] != nullptr, the row-major
// residual_dim x tangent_size(k) Jacobian w.r.t. that variable's local
// coordinates. Returns false if the residual cannot be evaluated there (the
// step is then rejected). Must not allocate.
class Factor {
 public:
  virtual ~Factor() = default;
  virtual int residual_dim() const = 0;
  virtual bool evaluate(const double* const* params, double* residual, double* const* jacobians) const = 0;
};

enum class LossKind : std::uint8_t { kNone, kHuber, kCauchy };

struct RobustLoss {
  LossKind kind = LossKind::kNone;
  double scale = 1.0;  // d: in whitened units (sqrt of chi^2 of one factor)
};

// rho(s) and the IRLS weight rho'(s) of a loss at s = r_w^T r_w >= 0.
double loss_rho(const RobustLoss& loss, double s);
double loss_weight(const RobustLoss& loss, double s);

using VariableId = int;
using FactorId = int;

class Problem {
 public:
  Problem() = default;
  Problem(const Problem&) = delete;
  Problem& operator=(const Problem&) = delete;
  Problem(Problem&&) = default;
  Problem& operator=(Problem&&) = default;

  // Adds a variable with its initial value (ambient_size doubles). The
  // manifold is shared (e.g. one Se3Manifold for all poses).
  Result<VariableId> add_variable(std::span<const double> initial, std::shared_ptr<const Manifold> manifold);
  // Holds a variable constant (it gets no columns in the normal matrix).
  Status set_constant(VariableId v, bool constant = true);
  // Adds a factor over the listed distinct variables; information is the
  // residual_dim x residual_dim symmetric positive definite Omega.
  Result<FactorId> add_factor(std::unique_ptr<Factor> factor, std::span<const VariableId> variables,
                              const Eigen::MatrixXd& information, RobustLoss loss = {});

  int variable_count() const { return static_cast<int>(variables_.size()); }
  int factor_count() const { return static_cast<int>(factors_.size()); }
  bool is_constant(VariableId v) const { return variables_[static_cast<std::size_t>(v)].constant; }
  // Current value of a variable (ambient_size doubles).
  std::span<const double> value(VariableId v) const;
  std::span<double> mutable_value(VariableId v);

  // Cost F(x) = 1/2 sum rho(s) at the current values; false if a factor
  // cannot be evaluated. Allocates nothing.
  bool evaluate_cost(double& cost) const;

 private:
  friend class SparseLm;
  struct Variable {
    std::shared_ptr<const Manifold> manifold;
    int ambient_offset = 0;
    int ambient = 0;
    int tangent = 0;
    bool constant = false;
  };
  struct FactorEntry {
    std::unique_ptr<Factor> factor;
    int residual_dim = 0;
    int variable_count = 0;
    std::array<VariableId, kMaxFactorVariables> variables{};
    std::vector<double> sqrt_information;  // L, row-major m x m, Omega = L^T L
    bool identity_information = false;     // L == I (factors that whiten themselves)
    RobustLoss loss;
  };
  // s = |L r|^2 with the parameters taken from `x` (the ambient storage).
  bool factor_chi2(const FactorEntry& f, const double* x, double* residual, double* whitened, double& s) const;

  std::vector<Variable> variables_;
  std::vector<FactorEntry> factors_;
  std::vector<double> values_;  // all variables' ambient parameters, concatenated
};

enum class StopReason : std::uint8_t {
  kNotStarted,
  kGradientTolerance,
  kRelativeCostDecrease,
  kStepTolerance,
  kDampingLimit,
  kMaxIterations,
  kNumericalFailure,
};
const char* stop_reason_name(StopReason r);

// The CHOLMOD factorization (all LL^T, natural ordering after our block AMD):
//   kSimplicial  cholmod_factorize (0 mallocs per call on the upper-stored
//                matrix) + triangular solves in this code: the iteration
//                loop is heap-free. The default.
//   kSupernodal  cholmod_factorize + cholmod_solve2. CHOLMOD mallocs 6 blocks
//                per cholmod_factorize (measured, CHOLMOD 3.0.14 / Debian 12:
//                cholmod_ptranspose makes the lower-triangle copy it needs (5)
//                and cholmod_super_numeric its dense update workspace (1));
//                cholmod_solve2 reuses its outputs (0). Faster for graphs with
//                dense loop-closure structure. It also runs OpenMP teams
//                inside CHOLMOD (libgomp threads outside the static thread
//                table): for tools and benchmarks, not the flight module.
//   kAuto        CHOLMOD decides (supernodal when flops / nnz(L) is large).
enum class LinearSolver : std::uint8_t { kSimplicial, kSupernodal, kAuto };

struct LmOptions {
  int max_iterations = 100;
  double gradient_tolerance = 1e-10;   // on max |g_i| (whitened, weighted units)
  double function_tolerance = 1e-12;   // relative cost decrease of an accepted step (<= 0: off)
  double step_tolerance = 1e-14;       // |dx| (tangent units) of an accepted step (<= 0: off)
  double initial_lambda = 1e-4;        // relative to D = diag(H) (Marquardt scaling)
  double max_lambda = 1e32;
  double min_diagonal = 1e-6;          // D floor (unobserved directions)
  double max_diagonal = 1e32;
  LinearSolver linear_solver = LinearSolver::kSimplicial;
};

struct LmReport {
  double initial_cost = 0.0;
  double final_cost = 0.0;
  int iterations = 0;          // linear solves (accepted + rejected steps)
  int accepted_steps = 0;
  StopReason reason = StopReason::kNotStarted;
  double gradient_max_norm = 0.0;  // max |g_i| at the final linearization
  double final_lambda = 0.0;
  int analyze_calls = 0;       // cholmod_analyze calls of this solve (1 unless there are no free variables)
  int factorize_calls = 0;     // numeric factorizations (1 warm-up + one per iteration)
  double factor_nonzeros = 0;  // nnz(L) of the Cholesky factor (the ordering's fill)
  std::vector<double> robust_weights;  // per factor, rho'(s) at the final x (1 without a loss)
  std::vector<double> factor_chi2;     // per factor, s = r^T Omega r at the final x
};

// One solver bound to one problem at a time. Usage: solve(problem, options),
// or prepare() then step() until it returns false, then finish() (the split
// exists so that tests can prove step() allocation free).
class SparseLm {
 public:
  SparseLm();
  ~SparseLm();
  SparseLm(const SparseLm&) = delete;
  SparseLm& operator=(const SparseLm&) = delete;

  // Builds the pattern, index maps and buffers, analyses (cholmod_analyze
  // once), linearizes at the problem's current values. Errors: a factor not
  // evaluable at the start, CHOLMOD failures. The problem must outlive the
  // solve and not change structure meanwhile.
  Status prepare(Problem& problem, const LmOptions& options);
  // One LM iteration. Returns false when a stop criterion is met (reason()).
  // Writes the accepted values into the problem. No heap allocation here.
  bool step();
  StopReason reason() const;
  // The report (allocates the per-factor vectors).
  LmReport finish() const;

  // Starts another solve of the problem prepare() was given, from its
  // current values, reusing the pattern, the block ordering and CHOLMOD's
  // symbolic factorization (a sliding window with a fixed slot layout:
  // values and factor measurements change, the structure does not). The
  // variables, factors and constant flags must be those of prepare(), and
  // the linear solver the same. Then step() as after prepare(). No heap
  // allocation.
  Status restart(const LmOptions& options);
  // The marginal covariance (H^-1)_vv of free variable v at the last
  // linearization (undamped H = J^T W J, tangent coordinates, row-major
  // tangent x tangent) into out. False if v is constant or H is not
  // positive definite. One numeric factorization plus `tangent` solves; no
  // heap allocation for the simplicial solver.
  bool marginal_covariance(VariableId v, double* out_row_major);
  // The last linearization's cost, iteration count, and per factor the IRLS
  // weight rho'(s) and s = |r_w|^2 (allocation-free views of the report).
  double cost() const;
  int iterations() const;
  double factor_weight(FactorId f) const;
  double factor_chi2(FactorId f) const;

  // prepare + step loop + finish.
  Result<LmReport> solve(Problem& problem, const LmOptions& options);

  // Totals over this solver's lifetime (tests).
  int analyze_call_count() const;
  int factorize_call_count() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace rivermap::state_estimator
