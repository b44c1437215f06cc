// Sparse Levenberg-Marquardt over manifold variable blocks (see sparse_lm.hpp).
#include "modules/state_estimator/sparse_lm.hpp"

#include <suitesparse/cholmod.h>

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <utility>

#include "modules/state_estimator/se3.hpp"

namespace rivermap::state_estimator {

namespace {
// Nielsen's damping update (Madsen, Nielsen & Tingleff, eq. 3.16).
constexpr double kNielsenMinShrink = 1.0 / 3.0;
constexpr double kNielsenInitialNu = 2.0;
constexpr double kNielsenNuGrowth = 2.0;
// Relative tolerance of the symmetry check of an information matrix.
constexpr double kSymmetryTolerance = 1e-9;
// Relative round-off of a cost sum (64 ulp).
constexpr double kCostRoundoff = 64.0 * std::numeric_limits<double>::epsilon();
}  // namespace

// ---------------------------------------------------------------------------
// Manifolds and losses.

void EuclideanManifold::plus(const double* x, const double* delta, double* x_plus) const {
  for (int i = 0; i < n_; ++i) x_plus[i] = x[i] + delta[i];
}

void Se3Manifold::plus(const double* x, const double* delta, double* x_plus) const {
  const Eigen::Quaterniond q(x[6], x[3], x[4], x[5]);
  const Eigen::Vector3d t(x[0], x[1], x[2]);
  const Eigen::Vector3d dt(delta[0], delta[1], delta[2]);
  const Eigen::Vector3d dtheta(delta[3], delta[4], delta[5]);
  const Eigen::Quaterniond qn = (q * so3_exp(dtheta)).normalized();
  const Eigen::Vector3d tn = t + q * dt;
  x_plus[0] = tn.x();
  x_plus[1] = tn.y();
  x_plus[2] = tn.z();
  x_plus[3] = qn.x();
  x_plus[4] = qn.y();
  x_plus[5] = qn.z();
  x_plus[6] = qn.w();
}

double loss_rho(const RobustLoss& loss, double s) {
  const double d2 = loss.scale * loss.scale;
  switch (loss.kind) {
    case LossKind::kNone:
      return s;
    case LossKind::kHuber:
      return s <= d2 ? s : 2.0 * loss.scale * std::sqrt(s) - d2;
    case LossKind::kCauchy:
      return d2 * std::log1p(s / d2);
  }
  return s;
}

double loss_weight(const RobustLoss& loss, double s) {
  const double d2 = loss.scale * loss.scale;
  switch (loss.kind) {
    case LossKind::kNone:
      return 1.0;
    case LossKind::kHuber:
      return s <= d2 ? 1.0 : loss.scale / std::sqrt(s);
    case LossKind::kCauchy:
      return 1.0 / (1.0 + s / d2);
  }
  return 1.0;
}

const char* stop_reason_name(StopReason r) {
  switch (r) {
    case StopReason::kNotStarted: return "not_started";
    case StopReason::kGradientTolerance: return "gradient_tolerance";
    case StopReason::kRelativeCostDecrease: return "relative_cost_decrease";
    case StopReason::kStepTolerance: return "step_tolerance";
    case StopReason::kDampingLimit: return "damping_limit";
    case StopReason::kMaxIterations: return "max_iterations";
    case StopReason::kNumericalFailure: return "numerical_failure";
  }
  return "unknown";
}

// ---------------------------------------------------------------------------
// Problem.

Result<VariableId> Problem::add_variable(std::span<const double> initial, std::shared_ptr<const Manifold> manifold) {
  if (!manifold) return Status(ErrorCode::kInvalidArgument, "add_variable: null manifold");
  const int ambient = manifold->ambient_size();
  const int tangent = manifold->tangent_size();
  if (ambient <= 0 || tangent <= 0 || tangent > kMaxTangentDim) {
    return Status(ErrorCode::kInvalidArgument, "add_variable: manifold sizes out of range");
  }
  if (static_cast<int>(initial.size()) != ambient) {
    return Status(ErrorCode::kInvalidArgument, "add_variable: initial value has " + std::to_string(initial.size()) +
                                                   " entries, manifold wants " + std::to_string(ambient));
  }
  for (double v : initial) {
    if (!std::isfinite(v)) return Status(ErrorCode::kInvalidArgument, "add_variable: non-finite initial value");
  }
  Variable var;
  var.manifold = std::move(manifold);
  var.ambient_offset = static_cast<int>(values_.size());
  var.ambient = ambient;
  var.tangent = tangent;
  values_.insert(values_.end(), initial.begin(), initial.end());
  variables_.push_back(std::move(var));
  return static_cast<VariableId>(variables_.size() - 1);
}

Status Problem::set_constant(VariableId v, bool constant) {
  if (v < 0 || v >= variable_count()) return Status(ErrorCode::kInvalidArgument, "set_constant: unknown variable");
  variables_[static_cast<std::size_t>(v)].constant = constant;
  return Status::ok();
}

std::span<const double> Problem::value(VariableId v) const {
  const Variable& var = variables_[static_cast<std::size_t>(v)];
  return {values_.data() + var.ambient_offset, static_cast<std::size_t>(var.ambient)};
}

std::span<double> Problem::mutable_value(VariableId v) {
  const Variable& var = variables_[static_cast<std::size_t>(v)];
  return {values_.data() + var.ambient_offset, static_cast<std::size_t>(var.ambient)};
}

Result<FactorId> Problem::add_factor(std::unique_ptr<Factor> factor, std::span<const VariableId> variables,
                                     const Eigen::MatrixXd& information, RobustLoss loss) {
  if (!factor) return Status(ErrorCode::kInvalidArgument, "add_factor: null factor");
  const int m = factor->residual_dim();
  if (m <= 0 || m > kMaxResidualDim) return Status(ErrorCode::kInvalidArgument, "add_factor: residual_dim out of range");
  if (variables.empty() || static_cast<int>(variables.size()) > kMaxFactorVariables) {
    return Status(ErrorCode::kInvalidArgument, "add_factor: variable count out of range");
  }
  FactorEntry f;
  for (std::size_t k = 0; k < variables.size(); ++k) {
    const VariableId v = variables[k];
    if (v < 0 || v >= variable_count()) return Status(ErrorCode::kInvalidArgument, "add_factor: unknown variable");
    for (std::size_t l = 0; l < k; ++l) {
      if (variables[l] == v) return Status(ErrorCode::kInvalidArgument, "add_factor: variable listed twice");
    }
    f.variables[k] = v;
  }
  if (information.rows() != m || information.cols() != m) {
    return Status(ErrorCode::kInvalidArgument, "add_factor: information matrix is not residual_dim x residual_dim");
  }
  if (!information.allFinite()) return Status(ErrorCode::kInvalidArgument, "add_factor: non-finite information");
  const double scale = std::max(1.0, information.cwiseAbs().maxCoeff());
  if ((information - information.transpose()).cwiseAbs().maxCoeff() > kSymmetryTolerance * scale) {
    return Status(ErrorCode::kInvalidArgument, "add_factor: information matrix is not symmetric");
  }
  const Eigen::LLT<Eigen::MatrixXd> llt(information);
  if (llt.info() != Eigen::Success) {
    return Status(ErrorCode::kInvalidArgument, "add_factor: information matrix is not positive definite");
  }
  if (loss.kind != LossKind::kNone && !(loss.scale > 0.0 && std::isfinite(loss.scale))) {
    return Status(ErrorCode::kInvalidArgument, "add_factor: robust loss scale must be positive");
  }
  const Eigen::MatrixXd u = llt.matrixU();  // Omega = U^T U
  f.sqrt_information.resize(static_cast<std::size_t>(m * m));
  for (int i = 0; i < m; ++i) {
    for (int j = 0; j < m; ++j) f.sqrt_information[static_cast<std::size_t>(i * m + j)] = u(i, j);
  }
  f.identity_information = u.isIdentity(0.0);  // whitened factors: skip the product
  f.factor = std::move(factor);
  f.residual_dim = m;
  f.variable_count = static_cast<int>(variables.size());
  f.loss = loss;
  factors_.push_back(std::move(f));
  return static_cast<FactorId>(factors_.size() - 1);
}

namespace {
// In place r <- L r, L upper triangular row-major m x m (row i reads rows >= i).
void whiten_rows(const double* l, int m, double* rows, int cols) {
  for (int i = 0; i < m; ++i) {
    for (int c = 0; c < cols; ++c) {
      double acc = 0.0;
      for (int k = i; k < m; ++k) acc += l[i * m + k] * rows[k * cols + c];
      rows[i * cols + c] = acc;
    }
  }
}
}  // namespace

bool Problem::factor_chi2(const FactorEntry& f, const double* x, double* residual, double* whitened,
                          double& s) const {
  std::array<const double*, kMaxFactorVariables> params{};
  std::array<double*, kMaxFactorVariables> no_jac{};
  for (int k = 0; k < f.variable_count; ++k) {
    params[static_cast<std::size_t>(k)] =
        x + variables_[static_cast<std::size_t>(f.variables[static_cast<std::size_t>(k)])].ambient_offset;
  }
  if (!f.factor->evaluate(params.data(), residual, no_jac.data())) return false;
  const int m = f.residual_dim;
  for (int i = 0; i < m; ++i) whitened[i] = residual[i];
  if (!f.identity_information) whiten_rows(f.sqrt_information.data(), m, whitened, 1);
  s = 0.0;
  for (int i = 0; i < m; ++i) s += whitened[i] * whitened[i];
  return std::isfinite(s);
}

bool Problem::evaluate_cost(double& cost) const {
  std::array<double, kMaxResidualDim> r{};
  std::array<double, kMaxResidualDim> rw{};
  cost = 0.0;
  for (const FactorEntry& f : factors_) {
    double s = 0.0;
    if (!factor_chi2(f, values_.data(), r.data(), rw.data(), s)) return false;
    cost += 0.5 * loss_rho(f.loss, s);
  }
  return std::isfinite(cost);
}

// ---------------------------------------------------------------------------
// Solver.

struct SparseLm::Impl {
  Problem* problem = nullptr;
  LmOptions options;

  // Free-variable layout.
  int n = 0;                          // free tangent dimension
  std::vector<int> var_block_offset;  // per variable: tangent offset, -1 if constant

  // Per factor.
  std::vector<int> factor_res_offset;    // into res_w
  std::vector<int> factor_slot_begin;    // into slot_jac_offset (variable_count entries each)
  std::vector<int> slot_jac_offset;      // into jac_w, -1 if the slot's variable is constant
  std::vector<int> factor_pair_begin;    // into pair_* (size factors + 1)
  std::vector<int> pair_slot_row;        // the slot whose block is the rows (lower block offset)
  std::vector<int> pair_slot_col;
  std::vector<int> pair_map_offset;      // into col_first
  std::vector<int> col_first;            // per pair map: per column of the column block, index of the
                                         // first row of the row block in A->x

  std::vector<double> res_w;     // whitened residuals
  std::vector<double> jac_w;     // whitened Jacobians (row-major per slot)
  std::vector<double> weights;   // IRLS weights
  std::vector<double> chi2;      // s per factor
  std::vector<double> h_values;  // undamped H, same layout as A->x
  std::vector<int> diag_index;   // per column: position of the diagonal in A->x
  std::vector<double> g;         // gradient J^T W r
  std::vector<double> d;         // Marquardt scaling
  std::vector<double> x_new;     // candidate ambient values
  std::vector<double> dx;        // the LM step (tangent)
  std::vector<double> rhs;       // right-hand side scratch (tangent)
  std::vector<double> unit;      // covariance solves: e_k and its solution
  std::vector<double> unit_out;

  cholmod_common common{};
  bool common_started = false;
  cholmod_sparse* a = nullptr;
  cholmod_factor* l = nullptr;
  cholmod_dense* b = nullptr;
  cholmod_dense* x = nullptr;
  cholmod_dense* y = nullptr;
  cholmod_dense* e = nullptr;

  double cost = 0.0;
  double initial_cost = 0.0;
  double lambda = 0.0;
  double nu = kNielsenInitialNu;
  double gradient_max = 0.0;
  int iterations = 0;
  int accepted = 0;
  int analyze_this_solve = 0;
  int factorize_this_solve = 0;
  int analyze_total = 0;
  int factorize_total = 0;
  double factor_nonzeros = 0.0;  // nnz(L) from the analysis
  StopReason reason = StopReason::kNotStarted;
  bool done = false;

  ~Impl() { release(); }

  void release() {
    if (!common_started) return;
    if (l != nullptr) cholmod_free_factor(&l, &common);
    if (a != nullptr) cholmod_free_sparse(&a, &common);
    if (b != nullptr) cholmod_free_dense(&b, &common);
    if (x != nullptr) cholmod_free_dense(&x, &common);
    if (y != nullptr) cholmod_free_dense(&y, &common);
    if (e != nullptr) cholmod_free_dense(&e, &common);
    cholmod_finish(&common);
    common_started = false;
  }

  // Evaluates all factors with Jacobians at the problem's values; fills
  // res_w, jac_w, weights, chi2, h_values, g, d, cost, gradient_max.
  bool linearize();
  // Factorizes H + damping D into l; false if not positive definite.
  bool factorize(double damping, bool& cholmod_error);
  // out = (factored matrix)^-1 rhs (n doubles each; may not alias).
  bool solve_factored(const double* rhs, double* out, bool& cholmod_error);
  // Solves (H + lambda D) dx = -g into dx; false if not positive definite.
  bool solve_damped(bool& cholmod_error);
  // The structure prepare() was built for (restart() checks it).
  std::size_t prepared_variables = 0;
  std::size_t prepared_factors = 0;
  std::vector<unsigned char> prepared_constant;  // per variable
  // Resets the per-solve counters (prepare() and restart()).
  void reset_counters();
  // After linearize(): the stop tests that hold before any step.
  void initial_stop_tests();
  bool candidate_cost(double& out) const;
};

bool SparseLm::Impl::linearize() {
  Problem& p = *problem;
  std::fill(h_values.begin(), h_values.end(), 0.0);
  std::fill(g.begin(), g.end(), 0.0);
  std::array<double, kMaxResidualDim> r{};
  cost = 0.0;
  for (std::size_t fi = 0; fi < p.factors_.size(); ++fi) {
    const Problem::FactorEntry& f = p.factors_[fi];
    const int m = f.residual_dim;
    const int slot0 = factor_slot_begin[fi];
    std::array<const double*, kMaxFactorVariables> params{};
    std::array<double*, kMaxFactorVariables> jacs{};
    for (int k = 0; k < f.variable_count; ++k) {
      const auto ks = static_cast<std::size_t>(k);
      params[ks] = p.values_.data() + p.variables_[static_cast<std::size_t>(f.variables[ks])].ambient_offset;
      const int jo = slot_jac_offset[static_cast<std::size_t>(slot0 + k)];
      jacs[ks] = jo >= 0 ? jac_w.data() + jo : nullptr;
    }
    if (!f.factor->evaluate(params.data(), r.data(), jacs.data())) return false;
    double* rw = res_w.data() + factor_res_offset[fi];
    for (int i = 0; i < m; ++i) rw[i] = r[static_cast<std::size_t>(i)];
    const double* sqrt_info = f.sqrt_information.data();
    if (!f.identity_information) whiten_rows(sqrt_info, m, rw, 1);
    double s = 0.0;
    for (int i = 0; i < m; ++i) s += rw[i] * rw[i];
    if (!std::isfinite(s)) return false;
    const double w = loss_weight(f.loss, s);
    weights[fi] = w;
    chi2[fi] = s;
    cost += 0.5 * loss_rho(f.loss, s);
    for (int k = 0; k < f.variable_count; ++k) {
      const auto ks = static_cast<std::size_t>(k);
      if (jacs[ks] == nullptr) continue;
      const int dk = p.variables_[static_cast<std::size_t>(f.variables[ks])].tangent;
      if (!f.identity_information) whiten_rows(sqrt_info, m, jacs[ks], dk);
      const int off = var_block_offset[static_cast<std::size_t>(f.variables[ks])];
      for (int c = 0; c < dk; ++c) {
        double acc = 0.0;
        for (int i = 0; i < m; ++i) acc += jacs[ks][i * dk + c] * rw[i];
        g[static_cast<std::size_t>(off + c)] += w * acc;
      }
    }
    for (int pi = factor_pair_begin[fi]; pi < factor_pair_begin[fi + 1]; ++pi) {
      const auto ps = static_cast<std::size_t>(pi);
      const int sr = pair_slot_row[ps];
      const int sc = pair_slot_col[ps];
      const double* jr = jacs[static_cast<std::size_t>(sr)];
      const double* jc = jacs[static_cast<std::size_t>(sc)];
      const int dr = p.variables_[static_cast<std::size_t>(f.variables[static_cast<std::size_t>(sr)])].tangent;
      const int dc = p.variables_[static_cast<std::size_t>(f.variables[static_cast<std::size_t>(sc)])].tangent;
      const int* firsts = col_first.data() + pair_map_offset[ps];
      const bool diagonal = sr == sc;
      for (int c = 0; c < dc; ++c) {
        double* dst = h_values.data() + firsts[c];
        const int rows = diagonal ? c + 1 : dr;
        for (int k = 0; k < rows; ++k) {
          double acc = 0.0;
          for (int i = 0; i < m; ++i) acc += jr[i * dr + k] * jc[i * dc + c];
          dst[k] += w * acc;
        }
      }
    }
  }
  gradient_max = 0.0;
  for (int i = 0; i < n; ++i) {
    const auto is = static_cast<std::size_t>(i);
    gradient_max = std::max(gradient_max, std::abs(g[is]));
    d[is] = std::clamp(h_values[static_cast<std::size_t>(diag_index[is])], options.min_diagonal,
                       options.max_diagonal);
  }
  return std::isfinite(cost) && std::isfinite(gradient_max);
}

bool SparseLm::Impl::factorize(double damping, bool& cholmod_error) {
  cholmod_error = false;
  auto* ax = static_cast<double*>(a->x);
  std::copy(h_values.begin(), h_values.end(), ax);
  if (damping != 0.0) {
    for (int i = 0; i < n; ++i) {
      const auto is = static_cast<std::size_t>(i);
      ax[diag_index[is]] += damping * d[is];
    }
  }
  ++factorize_this_solve;
  ++factorize_total;
  cholmod_factorize(a, l, &common);
  if (common.status == CHOLMOD_NOT_POSDEF) return false;
  if (common.status < CHOLMOD_OK) {
    cholmod_error = true;
    return false;
  }
  return true;
}

bool SparseLm::Impl::solve_factored(const double* rhs, double* out, bool& cholmod_error) {
  cholmod_error = false;
  if (!l->is_super && l->is_ll && l->ordering == CHOLMOD_NATURAL) {
    // Simplicial L L^T in the natural order: both triangular solves here
    // (cholmod_solve2 mallocs two blocks per call on a simplicial factor).
    const auto* lp = static_cast<const int*>(l->p);
    const auto* li = static_cast<const int*>(l->i);
    const auto* lnz = static_cast<const int*>(l->nz);
    const auto* lx = static_cast<const double*>(l->x);
    std::copy(rhs, rhs + n, out);
    for (int j = 0; j < n; ++j) {  // L y = b (the diagonal comes first in each column)
      const int p0 = lp[j];
      const double yj = out[j] / lx[p0];
      out[j] = yj;
      for (int k = p0 + 1; k < p0 + lnz[j]; ++k) out[li[k]] -= lx[k] * yj;
    }
    for (int j = n - 1; j >= 0; --j) {  // L^T x = y
      const int p0 = lp[j];
      double acc = out[j];
      for (int k = p0 + 1; k < p0 + lnz[j]; ++k) acc -= lx[k] * out[li[k]];
      out[j] = acc / lx[p0];
    }
  } else {
    auto* bx = static_cast<double*>(b->x);
    std::copy(rhs, rhs + n, bx);
    if (!cholmod_solve2(CHOLMOD_A, l, b, nullptr, &x, nullptr, &y, &e, &common)) {
      cholmod_error = true;
      return false;
    }
    const auto* xx = static_cast<const double*>(x->x);
    std::copy(xx, xx + n, out);
  }
  for (int i = 0; i < n; ++i) {
    if (!std::isfinite(out[i])) return false;
  }
  return true;
}

bool SparseLm::Impl::solve_damped(bool& cholmod_error) {
  if (!factorize(lambda, cholmod_error)) return false;
  for (int i = 0; i < n; ++i) rhs[static_cast<std::size_t>(i)] = -g[static_cast<std::size_t>(i)];
  return solve_factored(rhs.data(), dx.data(), cholmod_error);
}

bool SparseLm::Impl::candidate_cost(double& out) const {
  const Problem& p = *problem;
  std::array<double, kMaxResidualDim> r{};
  std::array<double, kMaxResidualDim> rw{};
  out = 0.0;
  for (const Problem::FactorEntry& f : p.factors_) {
    double s = 0.0;
    if (!p.factor_chi2(f, x_new.data(), r.data(), rw.data(), s)) return false;
    out += 0.5 * loss_rho(f.loss, s);
  }
  return std::isfinite(out);
}

SparseLm::SparseLm() : impl_(std::make_unique<Impl>()) {}
SparseLm::~SparseLm() = default;

int SparseLm::analyze_call_count() const { return impl_->analyze_total; }
int SparseLm::factorize_call_count() const { return impl_->factorize_total; }
StopReason SparseLm::reason() const { return impl_->reason; }

Status SparseLm::prepare(Problem& problem, const LmOptions& options) {
  Impl& s = *impl_;
  s.release();
  s.problem = &problem;
  s.options = options;
  s.reset_counters();
  if (options.max_iterations < 0 || !(options.initial_lambda > 0.0) || !(options.max_lambda > options.initial_lambda) ||
      !(options.min_diagonal > 0.0) || !(options.max_diagonal >= options.min_diagonal)) {
    return Status(ErrorCode::kInvalidArgument, "LmOptions out of range");
  }

  cholmod_start(&s.common);
  s.common_started = true;
  s.common.print = 0;
  s.common.final_ll = 1;  // LL^T also for simplicial factors
  switch (options.linear_solver) {
    case LinearSolver::kAuto: s.common.supernodal = CHOLMOD_AUTO; break;
    case LinearSolver::kSupernodal: s.common.supernodal = CHOLMOD_SUPERNODAL; break;
    case LinearSolver::kSimplicial: s.common.supernodal = CHOLMOD_SIMPLICIAL; break;
  }

  // Free variables and their block graph (free index = order among the
  // non-constant variables).
  const std::size_t nv = problem.variables_.size();
  std::vector<int> free_of_var(nv, -1);
  std::vector<std::size_t> var_of_free;
  for (std::size_t v = 0; v < nv; ++v) {
    if (problem.variables_[v].constant) continue;
    free_of_var[v] = static_cast<int>(var_of_free.size());
    var_of_free.push_back(v);
  }
  const std::size_t nb = var_of_free.size();
  std::vector<std::vector<int>> adjacency(nb);  // free index -> free neighbours (incl. itself)
  for (std::size_t fb = 0; fb < nb; ++fb) adjacency[fb].push_back(static_cast<int>(fb));
  for (const Problem::FactorEntry& f : problem.factors_) {
    for (int k = 0; k < f.variable_count; ++k) {
      const int a = free_of_var[static_cast<std::size_t>(f.variables[static_cast<std::size_t>(k)])];
      if (a < 0) continue;
      for (int l = 0; l < f.variable_count; ++l) {
        const int b = free_of_var[static_cast<std::size_t>(f.variables[static_cast<std::size_t>(l)])];
        if (b >= 0 && b != a) adjacency[static_cast<std::size_t>(a)].push_back(b);
      }
    }
  }
  std::size_t block_nnz = 0;
  for (auto& adj : adjacency) {
    std::sort(adj.begin(), adj.end());
    adj.erase(std::unique(adj.begin(), adj.end()), adj.end());
    block_nnz += adj.size();
  }

  // Fill-reducing order of the BLOCKS (AMD on the block graph), so that each
  // variable's columns stay contiguous and the numeric factorization can use
  // the natural ordering: cholmod_factorize then works on our matrix in place
  // (with a permutation it would allocate the permuted copy every call).
  std::vector<int> block_perm(nb);  // position -> free index
  for (std::size_t fb = 0; fb < nb; ++fb) block_perm[fb] = static_cast<int>(fb);
  if (nb > 1) {
    // stype = 1 (symmetric, upper part used): cholmod_amd then orders the
    // graph itself; an unsymmetric matrix would be ordered as G G^T (the
    // squared graph, with far more fill).
    cholmod_sparse* g = cholmod_allocate_sparse(nb, nb, block_nnz, 1, 1, 1, CHOLMOD_PATTERN, &s.common);
    if (g == nullptr) return Status(ErrorCode::kInternal, "cholmod_allocate_sparse failed");
    auto* gp = static_cast<int*>(g->p);
    auto* gi = static_cast<int*>(g->i);
    int pos = 0;
    for (std::size_t fb = 0; fb < nb; ++fb) {
      gp[fb] = pos;
      for (int r : adjacency[fb]) gi[pos++] = r;
    }
    gp[nb] = pos;
    const int ok = cholmod_amd(g, nullptr, 0, block_perm.data(), &s.common);
    cholmod_free_sparse(&g, &s.common);
    if (!ok) return Status(ErrorCode::kInternal, "cholmod_amd failed");
  }
  s.common.nmethods = 1;
  s.common.method[0].ordering = CHOLMOD_NATURAL;
  s.common.postorder = 0;

  // Layout: block index = position in the AMD order.
  s.var_block_offset.assign(nv, -1);
  std::vector<int> block_of_var(nv, -1);
  std::vector<int> block_offset(nb, 0);
  std::vector<int> block_dim(nb, 0);
  s.n = 0;
  for (std::size_t bi = 0; bi < nb; ++bi) {
    const std::size_t v = var_of_free[static_cast<std::size_t>(block_perm[bi])];
    block_of_var[v] = static_cast<int>(bi);
    block_offset[bi] = s.n;
    block_dim[bi] = problem.variables_[v].tangent;
    s.var_block_offset[v] = s.n;
    s.n += problem.variables_[v].tangent;
  }

  // Block pattern: per column block, the row blocks <= it (always itself).
  std::vector<std::vector<int>> col_rows(nb);
  for (std::size_t fb = 0; fb < nb; ++fb) {
    const int bc = block_of_var[var_of_free[fb]];
    for (int other : adjacency[fb]) {
      const int br = block_of_var[var_of_free[static_cast<std::size_t>(other)]];
      if (br <= bc) col_rows[static_cast<std::size_t>(bc)].push_back(br);
    }
  }
  std::size_t nnz = 0;
  for (std::size_t bi = 0; bi < nb; ++bi) {
    auto& rows = col_rows[bi];
    std::sort(rows.begin(), rows.end());
    const auto dc = static_cast<std::size_t>(block_dim[bi]);
    for (int rb : rows) {
      nnz += static_cast<int>(bi) == rb ? dc * (dc + 1) / 2 : dc * static_cast<std::size_t>(block_dim[static_cast<std::size_t>(rb)]);
    }
  }

  // Pattern of the upper triangle and the per-block-pair column maps.
  std::map<std::pair<int, int>, int> pair_offset;  // (row block, col block) -> into col_first
  s.col_first.clear();
  s.diag_index.assign(static_cast<std::size_t>(s.n), 0);
  if (s.n > 0) {
    s.a = cholmod_allocate_sparse(static_cast<std::size_t>(s.n), static_cast<std::size_t>(s.n), nnz, 1, 1, 1,
                                  CHOLMOD_REAL, &s.common);
    if (s.a == nullptr) return Status(ErrorCode::kInternal, "cholmod_allocate_sparse failed");
    auto* ap = static_cast<int*>(s.a->p);
    auto* ai = static_cast<int*>(s.a->i);
    int pos = 0;
    for (std::size_t bi = 0; bi < nb; ++bi) {
      const int dc = block_dim[bi];
      for (int rb : col_rows[bi]) {
        pair_offset[{rb, static_cast<int>(bi)}] = static_cast<int>(s.col_first.size());
        s.col_first.resize(s.col_first.size() + static_cast<std::size_t>(dc));
      }
      for (int c = 0; c < dc; ++c) {
        const int col = block_offset[bi] + c;
        ap[col] = pos;
        for (int rb : col_rows[bi]) {
          const int base = pair_offset[{rb, static_cast<int>(bi)}];
          s.col_first[static_cast<std::size_t>(base + c)] = pos;
          const int rows = rb == static_cast<int>(bi) ? c + 1 : block_dim[static_cast<std::size_t>(rb)];
          for (int k = 0; k < rows; ++k) ai[pos++] = block_offset[static_cast<std::size_t>(rb)] + k;
        }
        s.diag_index[static_cast<std::size_t>(col)] = pos - 1;
      }
    }
    ap[s.n] = pos;
  }

  // Per-factor slots, Jacobian buffers and pair lists.
  const std::size_t nf = problem.factors_.size();
  s.factor_res_offset.assign(nf, 0);
  s.factor_slot_begin.assign(nf, 0);
  s.factor_pair_begin.assign(nf + 1, 0);
  s.slot_jac_offset.clear();
  s.pair_slot_row.clear();
  s.pair_slot_col.clear();
  s.pair_map_offset.clear();
  int res_total = 0;
  int jac_total = 0;
  for (std::size_t fi = 0; fi < nf; ++fi) {
    const Problem::FactorEntry& f = problem.factors_[fi];
    s.factor_res_offset[fi] = res_total;
    res_total += f.residual_dim;
    s.factor_slot_begin[fi] = static_cast<int>(s.slot_jac_offset.size());
    s.factor_pair_begin[fi] = static_cast<int>(s.pair_slot_row.size());
    for (int k = 0; k < f.variable_count; ++k) {
      const auto v = static_cast<std::size_t>(f.variables[static_cast<std::size_t>(k)]);
      if (block_of_var[v] < 0) {
        s.slot_jac_offset.push_back(-1);
        continue;
      }
      s.slot_jac_offset.push_back(jac_total);
      jac_total += f.residual_dim * problem.variables_[v].tangent;
    }
    for (int k = 0; k < f.variable_count; ++k) {
      const int bk = block_of_var[static_cast<std::size_t>(f.variables[static_cast<std::size_t>(k)])];
      if (bk < 0) continue;
      for (int l = 0; l < f.variable_count; ++l) {
        const int bl = block_of_var[static_cast<std::size_t>(f.variables[static_cast<std::size_t>(l)])];
        if (bl < 0 || bk > bl) continue;
        s.pair_slot_row.push_back(k);
        s.pair_slot_col.push_back(l);
        s.pair_map_offset.push_back(pair_offset.at({bk, bl}));
      }
    }
  }
  s.factor_pair_begin[nf] = static_cast<int>(s.pair_slot_row.size());
  s.res_w.assign(static_cast<std::size_t>(res_total), 0.0);
  s.jac_w.assign(static_cast<std::size_t>(jac_total), 0.0);
  s.weights.assign(nf, 1.0);
  s.chi2.assign(nf, 0.0);
  s.h_values.assign(nnz, 0.0);
  s.g.assign(static_cast<std::size_t>(s.n), 0.0);
  s.d.assign(static_cast<std::size_t>(s.n), 0.0);
  s.dx.assign(static_cast<std::size_t>(s.n), 0.0);
  s.rhs.assign(static_cast<std::size_t>(s.n), 0.0);
  s.unit.assign(static_cast<std::size_t>(s.n), 0.0);
  s.unit_out.assign(static_cast<std::size_t>(s.n), 0.0);
  s.x_new = problem.values_;

  if (!s.linearize()) {
    return Status(ErrorCode::kInvalidArgument, "a factor cannot be evaluated (or is not finite) at the initial values");
  }
  s.initial_cost = s.cost;
  s.lambda = options.initial_lambda;
  if (s.n == 0) {
    s.reason = StopReason::kGradientTolerance;
    s.done = true;
    return Status::ok();
  }

  // Symbolic analysis once; a warm-up numeric factorization and solve so
  // that CHOLMOD's workspaces and the solve2 outputs exist before step().
  std::fill(static_cast<double*>(s.a->x), static_cast<double*>(s.a->x) + nnz, 0.0);
  s.l = cholmod_analyze(s.a, &s.common);
  ++s.analyze_this_solve;
  ++s.analyze_total;
  if (s.l == nullptr) return Status(ErrorCode::kInternal, "cholmod_analyze failed");
  s.factor_nonzeros = s.common.lnz;
  s.b = cholmod_allocate_dense(static_cast<std::size_t>(s.n), 1, static_cast<std::size_t>(s.n), CHOLMOD_REAL,
                               &s.common);
  if (s.b == nullptr) return Status(ErrorCode::kInternal, "cholmod_allocate_dense failed");
  bool cholmod_error = false;
  (void)s.solve_damped(cholmod_error);
  if (cholmod_error) return Status(ErrorCode::kInternal, "CHOLMOD factorization failed");
  s.prepared_variables = problem.variables_.size();
  s.prepared_factors = problem.factors_.size();
  s.prepared_constant.resize(problem.variables_.size());
  for (std::size_t v = 0; v < problem.variables_.size(); ++v) {
    s.prepared_constant[v] = problem.variables_[v].constant ? 1 : 0;
  }
  s.initial_stop_tests();
  return Status::ok();
}

void SparseLm::Impl::reset_counters() {
  iterations = 0;
  accepted = 0;
  analyze_this_solve = 0;
  factorize_this_solve = 0;
  reason = StopReason::kNotStarted;
  done = false;
  nu = kNielsenInitialNu;
}

void SparseLm::Impl::initial_stop_tests() {
  if (gradient_max <= options.gradient_tolerance) {
    reason = StopReason::kGradientTolerance;
    done = true;
  } else if (options.max_iterations == 0) {
    reason = StopReason::kMaxIterations;
    done = true;
  }
}

Status SparseLm::restart(const LmOptions& options) {
  Impl& s = *impl_;
  if (s.problem == nullptr || (s.n > 0 && s.l == nullptr)) {
    return Status(ErrorCode::kInvalidArgument, "restart() before a successful prepare()");
  }
  const Problem& p = *s.problem;
  bool same = p.variables_.size() == s.prepared_variables && p.factors_.size() == s.prepared_factors;
  for (std::size_t v = 0; same && v < p.variables_.size(); ++v) {
    same = (p.variables_[v].constant ? 1 : 0) == s.prepared_constant[v];
  }
  if (!same) return Status(ErrorCode::kInvalidArgument, "restart(): the problem's structure changed since prepare()");
  if (options.linear_solver != s.options.linear_solver) {
    return Status(ErrorCode::kInvalidArgument, "restart(): the linear solver differs from prepare()'s");
  }
  if (options.max_iterations < 0 || !(options.initial_lambda > 0.0) || !(options.max_lambda > options.initial_lambda) ||
      !(options.min_diagonal > 0.0) || !(options.max_diagonal >= options.min_diagonal)) {
    return Status(ErrorCode::kInvalidArgument, "LmOptions out of range");
  }
  s.options = options;
  s.reset_counters();
  if (!s.linearize()) {
    s.reason = StopReason::kNumericalFailure;
    s.done = true;
    return Status(ErrorCode::kInvalidArgument, "a factor cannot be evaluated (or is not finite) at the initial values");
  }
  s.initial_cost = s.cost;
  s.lambda = options.initial_lambda;
  if (s.n == 0) {
    s.reason = StopReason::kGradientTolerance;
    s.done = true;
    return Status::ok();
  }
  s.initial_stop_tests();
  return Status::ok();
}

bool SparseLm::marginal_covariance(VariableId v, double* out_row_major) {
  Impl& s = *impl_;
  if (s.problem == nullptr || v < 0 || static_cast<std::size_t>(v) >= s.var_block_offset.size()) return false;
  const int off = s.var_block_offset[static_cast<std::size_t>(v)];
  if (off < 0 || s.l == nullptr) return false;
  const int dim = s.problem->variables_[static_cast<std::size_t>(v)].tangent;
  bool cholmod_error = false;
  if (!s.factorize(0.0, cholmod_error)) return false;
  for (int c = 0; c < dim; ++c) {
    std::fill(s.unit.begin(), s.unit.end(), 0.0);
    s.unit[static_cast<std::size_t>(off + c)] = 1.0;
    if (!s.solve_factored(s.unit.data(), s.unit_out.data(), cholmod_error)) return false;
    for (int r = 0; r < dim; ++r) out_row_major[r * dim + c] = s.unit_out[static_cast<std::size_t>(off + r)];
  }
  return true;
}

double SparseLm::cost() const { return impl_->cost; }
int SparseLm::iterations() const { return impl_->iterations; }
double SparseLm::factor_weight(FactorId f) const { return impl_->weights[static_cast<std::size_t>(f)]; }
double SparseLm::factor_chi2(FactorId f) const { return impl_->chi2[static_cast<std::size_t>(f)]; }

bool SparseLm::step() {
  Impl& s = *impl_;
  if (s.done) return false;
  Problem& p = *s.problem;
  const LmOptions& o = s.options;
  ++s.iterations;

  bool cholmod_error = false;
  const bool solved = s.solve_damped(cholmod_error);
  if (cholmod_error) {
    s.reason = StopReason::kNumericalFailure;
    s.done = true;
    return false;
  }
  bool accept = false;
  double new_cost = 0.0;
  double step_norm2 = 0.0;
  if (solved) {
    const double* dx = s.dx.data();
    double predicted = 0.0;
    for (int i = 0; i < s.n; ++i) {
      const auto is = static_cast<std::size_t>(i);
      predicted += dx[i] * (s.lambda * s.d[is] * dx[i] - s.g[is]);
      step_norm2 += dx[i] * dx[i];
    }
    predicted *= 0.5;
    for (std::size_t v = 0; v < p.variables_.size(); ++v) {
      const Problem::Variable& var = p.variables_[v];
      const double* xv = p.values_.data() + var.ambient_offset;
      double* xn = s.x_new.data() + var.ambient_offset;
      const int off = s.var_block_offset[v];
      if (off < 0) {
        std::copy(xv, xv + var.ambient, xn);
      } else {
        var.manifold->plus(xv, dx + off, xn);
      }
    }
    if (s.candidate_cost(new_cost) && predicted > 0.0) {
      double gain = (s.cost - new_cost) / predicted;
      // A step whose predicted decrease is below the round-off of the cost
      // cannot be checked by the cost: accept it if the cost did not rise
      // beyond round-off either (this lets the Gauss-Newton steps finish
      // driving the gradient down at a non-zero optimum).
      const double roundoff = kCostRoundoff * s.cost;
      if (gain <= 0.0 && predicted <= roundoff && new_cost - s.cost <= roundoff) gain = 1.0;
      if (gain > 0.0) {
        accept = true;
        const double t = 2.0 * gain - 1.0;
        s.lambda *= std::max(kNielsenMinShrink, 1.0 - t * t * t);
        s.nu = kNielsenInitialNu;
      }
    }
  }

  if (accept) {
    ++s.accepted;
    const double old_cost = s.cost;
    std::swap(p.values_, s.x_new);
    if (!s.linearize()) {
      s.reason = StopReason::kNumericalFailure;
      s.done = true;
      return false;
    }
    if (s.gradient_max <= o.gradient_tolerance) {
      s.reason = StopReason::kGradientTolerance;
    } else if (o.function_tolerance > 0.0 && old_cost > 0.0 &&
               (old_cost - s.cost) / old_cost <= o.function_tolerance) {
      s.reason = StopReason::kRelativeCostDecrease;
    } else if (o.step_tolerance > 0.0 && std::sqrt(step_norm2) <= o.step_tolerance) {
      s.reason = StopReason::kStepTolerance;
    }
  } else {
    s.lambda *= s.nu;
    s.nu *= kNielsenNuGrowth;
    if (s.lambda > o.max_lambda) s.reason = StopReason::kDampingLimit;
  }
  if (s.reason == StopReason::kNotStarted && s.iterations >= o.max_iterations) s.reason = StopReason::kMaxIterations;
  s.done = s.reason != StopReason::kNotStarted;
  return !s.done;
}

LmReport SparseLm::finish() const {
  const Impl& s = *impl_;
  LmReport r;
  r.initial_cost = s.initial_cost;
  r.final_cost = s.cost;
  r.iterations = s.iterations;
  r.accepted_steps = s.accepted;
  r.reason = s.reason;
  r.gradient_max_norm = s.gradient_max;
  r.final_lambda = s.lambda;
  r.analyze_calls = s.analyze_this_solve;
  r.factorize_calls = s.factorize_this_solve;
  r.factor_nonzeros = s.factor_nonzeros;
  r.robust_weights = s.weights;
  r.factor_chi2 = s.chi2;
  return r;
}

Result<LmReport> SparseLm::solve(Problem& problem, const LmOptions& options) {
  if (Status st = prepare(problem, options); !st) return st;
  while (step()) {
  }
  return finish();
}

}  // namespace rivermap::state_estimator
