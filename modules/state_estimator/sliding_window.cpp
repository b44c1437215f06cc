#include "modules/state_estimator/sliding_window.hpp"

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>

#include "modules/state_estimator/pose_graph.hpp"

namespace rivermap::state_estimator {
namespace {

constexpr int kPoseDim = Se3Manifold::kTangent;  // 6
constexpr int kBiasDim = 3;
constexpr int kNodeDim = kPoseDim + kBiasDim;    // 9
constexpr int kPairDim = 2 * kNodeDim;           // 18: oldest (pose, bias), next (pose, bias)
constexpr double kNsPerS = 1e9;
// Floor of the outage edge's translation sigma (a zero gap).
constexpr double kMinOutageSigmaM = 1e-3;

using Matrix18d = Eigen::Matrix<double, kPairDim, kPairDim>;
using Vector18d = Eigen::Matrix<double, kPairDim, 1>;

bool finite_q(const Eigen::Quaterniond& q) { return q.coeffs().allFinite(); }

// Heading of the body x axis in the world ENU [rad], about the vertical.
double heading_rad(const Eigen::Quaterniond& q) {
  const Eigen::Matrix3d r = q.toRotationMatrix();
  return std::atan2(r(1, 0), r(0, 0));
}

bool measurement_finite(const NodeInput& in) {
  if (in.vo.active && !(in.vo.translation_m.allFinite() && finite_q(in.vo.rotation) && in.vo.sqrt_information.allFinite())) {
    return false;
  }
  if (in.gyro.active && !(finite_q(in.gyro.delta_q) && in.gyro.bias_hat_rad_s.allFinite() &&
                          in.gyro.d_rotation_d_bias.allFinite() && in.gyro.sqrt_information.allFinite())) {
    return false;
  }
  if (in.gravity.active && !(in.gravity.gravity_direction_body().allFinite() && in.gravity.sqrt_information.allFinite())) {
    return false;
  }
  if (in.gps.active && !(in.gps.antenna_position_world_m.allFinite() && in.gps.lever_arm_body_m.allFinite() &&
                         in.gps.sqrt_information.allFinite())) {
    return false;
  }
  if (in.altimeter.active && !(std::isfinite(in.altimeter.height_above_water_m) &&
                               std::isfinite(in.altimeter.water_level_z_m) && in.altimeter.lever_arm_body_m.allFinite() &&
                               std::isfinite(in.altimeter.sqrt_information))) {
    return false;
  }
  return true;
}

// One factor's residual and Jacobians (up to three variables) at a point.
struct Linearized {
  int m = 0;
  std::array<double, kMaxResidualDim> r{};
  std::array<std::array<double, kMaxResidualDim * kPoseDim>, 3> j{};
};

}  // namespace

// One fill level: a prepared problem with n nodes.
struct SlidingWindow::Level {
  int n = 0;
  Problem problem;
  SparseLm lm;
  std::vector<VariableId> pose;
  std::vector<VariableId> bias;
  PosePriorFactor* prior = nullptr;
  std::vector<InclinometerFactor*> gravity;
  std::vector<GpsPositionFactor*> gps;
  std::vector<AltimeterFactor*> altimeter;
  std::vector<VoRelativePoseFactor*> vo;    // edge i: nodes (i, i + 1)
  std::vector<GyroRotationFactor*> gyro;
  std::vector<BiasRandomWalkFactor*> bias_walk;
  std::vector<FactorId> gps_id;
  std::vector<FactorId> vo_id;
};

SlidingWindow::SlidingWindow() = default;
SlidingWindow::~SlidingWindow() = default;

namespace {

template <typename F>
Result<F*> add(Problem& p, std::initializer_list<VariableId> vars, RobustLoss loss = {}) {
  auto f = std::make_unique<F>();
  F* raw = f.get();
  const std::vector<VariableId> v(vars);
  const Eigen::MatrixXd info = Eigen::MatrixXd::Identity(F::kResidualDim, F::kResidualDim);
  Result<FactorId> id = p.add_factor(std::move(f), v, info, loss);
  if (!id) return id.status();
  return raw;
}

}  // namespace

Status SlidingWindow::configure(const SlidingWindowConfig& c) {
  configured_ = false;
  if (c.window_nodes < 2) return Status(ErrorCode::kConfig, "window_nodes must be >= 2");
  if (!(c.rejected_weight > 0.0 && c.rejected_weight < 1.0)) {
    return Status(ErrorCode::kConfig, "rejected_weight must be in (0, 1)");
  }
  if (!(c.gps_gate_chi2 > 0.0)) return Status(ErrorCode::kConfig, "gps_gate_chi2 must be > 0");
  if (!(c.gate_growth_m2_s >= 0.0)) return Status(ErrorCode::kConfig, "gate_growth_m2_s must be >= 0");
  if (c.gps_relock_fixes < 0) return Status(ErrorCode::kConfig, "gps_relock_fixes must be >= 0");
  if (!(c.gps_relock_span_s >= 0.0)) return Status(ErrorCode::kConfig, "gps_relock_span_s must be >= 0");
  if (!(c.start_position_sigma_m > 0.0) || !(c.start_roll_pitch_sigma_rad > 0.0) || !(c.start_yaw_sigma_rad > 0.0) ||
      !(c.start_bias_sigma_rad_s > 0.0)) {
    return Status(ErrorCode::kConfig, "start_*_sigma must be > 0");
  }
  if (!(c.outage_speed_sigma_m_s > 0.0) || !(c.outage_rotation_sigma_rad > 0.0)) {
    return Status(ErrorCode::kConfig, "outage_speed_sigma_m_s and outage_rotation_sigma_rad must be > 0");
  }
  if (!(c.bias_random_walk_rad_s2_sqrt_hz > 0.0)) {
    return Status(ErrorCode::kConfig, "bias_random_walk_rad_s2_sqrt_hz must be > 0");
  }
  if (!finite_q(c.start_orientation) || std::abs(c.start_orientation.norm() - 1.0) > 1e-6) {
    return Status(ErrorCode::kConfig, "start_orientation must be a unit quaternion");
  }
  if (c.vo_loss.scale <= 0.0 || c.gps_loss.scale <= 0.0) return Status(ErrorCode::kConfig, "loss scales must be > 0");
  config_ = c;
  const int big_n = c.window_nodes;
  ring_.assign(static_cast<std::size_t>(big_n), Node{});
  levels_.clear();
  auto se3m = std::make_shared<Se3Manifold>();
  auto r3 = std::make_shared<EuclideanManifold>(kBiasDim);
  const std::array<double, Se3Manifold::kAmbient> identity = se3_to_params(Se3::identity());
  const double zero3[kBiasDim] = {0.0, 0.0, 0.0};
  for (int n = 1; n <= big_n; ++n) {
    auto level = std::make_unique<Level>();
    level->n = n;
    Problem& p = level->problem;
    for (int i = 0; i < n; ++i) {
      level->pose.push_back(*p.add_variable(identity, se3m));
      level->bias.push_back(*p.add_variable(zero3, r3));
    }
    auto prior = add<PosePriorFactor>(p, {level->pose[0], level->bias[0]});
    if (!prior) return prior.status();
    level->prior = *prior;
    level->prior->measurement().active = true;  // the level's system is definite from the start
    for (int i = 0; i < n; ++i) {
      const auto si = static_cast<std::size_t>(i);
      auto g = add<InclinometerFactor>(p, {level->pose[si]});
      if (!g) return g.status();
      level->gravity.push_back(*g);
      level->gps_id.push_back(p.factor_count());
      auto gp = add<GpsPositionFactor>(p, {level->pose[si]}, c.gps_loss);
      if (!gp) return gp.status();
      level->gps.push_back(*gp);
      auto a = add<AltimeterFactor>(p, {level->pose[si]});
      if (!a) return a.status();
      level->altimeter.push_back(*a);
      if (i + 1 < n) {
        level->vo_id.push_back(p.factor_count());
        auto v = add<VoRelativePoseFactor>(p, {level->pose[si], level->pose[si + 1]}, c.vo_loss);
        if (!v) return v.status();
        level->vo.push_back(*v);
        auto gy = add<GyroRotationFactor>(p, {level->pose[si], level->pose[si + 1], level->bias[si]});
        if (!gy) return gy.status();
        level->gyro.push_back(*gy);
        auto bw = add<BiasRandomWalkFactor>(p, {level->bias[si], level->bias[si + 1]});
        if (!bw) return bw.status();
        level->bias_walk.push_back(*bw);
      }
    }
    // The unobserved directions of the inactive slots are held by the
    // diagonal floor; with the prior active, level n=1 is definite.
    if (Status st = level->lm.prepare(p, c.lm); !st) return st;
    levels_.push_back(std::move(level));
  }
  configured_ = true;
  reset();
  return Status::ok();
}

void SlidingWindow::set_start_orientation(const Eigen::Quaterniond& q) {
  if (finite_q(q) && q.norm() > 0.0) start_orientation_ = q.normalized();
}

void SlidingWindow::reset() {
  start_orientation_ = config_.start_orientation.normalized();
  head_ = 0;
  count_ = 0;
  anchored_ = false;
  gated_run_ = 0;
  gated_run_start_ns_ = 0;
  newest_cov_ = Matrix6d::Identity();
  prior_ = PosePriorMeasurement{};
}

SlidingWindow::Node& SlidingWindow::node(int i) {
  return ring_[static_cast<std::size_t>((head_ + i) % config_.window_nodes)];
}
const SlidingWindow::Node& SlidingWindow::node(int i) const {
  return ring_[static_cast<std::size_t>((head_ + i) % config_.window_nodes)];
}

int SlidingWindow::size() const { return count_; }
bool SlidingWindow::anchored() const { return anchored_; }
std::int64_t SlidingWindow::newest_time_ns() const { return count_ > 0 ? node(count_ - 1).t_ns : 0; }
Eigen::Vector3d SlidingWindow::newest_position_m() const { return node_position_m(count_ - 1); }
Eigen::Quaterniond SlidingWindow::newest_orientation() const { return node_orientation(count_ - 1); }
Eigen::Vector3d SlidingWindow::newest_bias_rad_s() const { return node(count_ - 1).bias; }
const Matrix6d& SlidingWindow::newest_covariance() const { return newest_cov_; }
std::int64_t SlidingWindow::node_time_ns(int i) const { return node(i).t_ns; }
Eigen::Vector3d SlidingWindow::node_position_m(int i) const { return se3_from_params(node(i).pose.data()).t_m; }
Eigen::Quaterniond SlidingWindow::node_orientation(int i) const { return se3_from_params(node(i).pose.data()).q; }

void SlidingWindow::predict_new_node(const NodeInput& in, Node& out) const {
  const Node& last = node(count_ - 1);
  const Se3 t_last = se3_from_params(last.pose.data());
  Se3 rel;
  if (in.vo.active) {
    rel = Se3{in.vo.rotation.normalized(), in.vo.translation_m};
  } else {
    // Rotation from the gyro, translation at the last edge's velocity.
    if (in.gyro.active) rel.q = in.gyro.delta_q.normalized();
    if (count_ >= 2) {
      const Node& before = node(count_ - 2);
      const Se3 t_before = se3_from_params(before.pose.data());
      const double dt_prev_s = static_cast<double>(last.t_ns - before.t_ns) / kNsPerS;
      const double dt_s = static_cast<double>(in.t_ns - last.t_ns) / kNsPerS;
      if (dt_prev_s > 0.0) {
        const Eigen::Vector3d v_body = t_last.q.conjugate() * (t_last.t_m - t_before.t_m) / dt_prev_s;
        rel.t_m = v_body * dt_s;
      }
    }
  }
  out.pose = se3_to_params(t_last * rel);
  out.bias = last.bias;
  if (!in.vo.active) {
    // No VO: the edge becomes the constant-velocity prediction with a
    // covariance that grows with the gap (translation: an unknown velocity
    // change of outage_speed_sigma_m_s; rotation: left to the gyro edge).
    const double dt_s = static_cast<double>(in.t_ns - last.t_ns) / kNsPerS;
    const double sigma_t_m = std::max(config_.outage_speed_sigma_m_s * dt_s, kMinOutageSigmaM);
    Vector6d s;
    s << Eigen::Vector3d::Constant(1.0 / sigma_t_m), Eigen::Vector3d::Constant(1.0 / config_.outage_rotation_sigma_rad);
    out.input.vo.translation_m = rel.t_m;
    out.input.vo.rotation = rel.q;
    out.input.vo.sqrt_information = s.asDiagonal();
    out.input.vo.active = true;
  }
}

void SlidingWindow::shift_window(const Eigen::Vector3d& shift_m, Node& fresh) {
  // Translation only: the relative geometry, the attitudes and the prior's
  // information are unchanged.
  for (int i = 0; i < count_; ++i) {
    Node& nd = node(i);
    for (int a = 0; a < 3; ++a) nd.pose[static_cast<std::size_t>(a)] += shift_m[a];
  }
  for (int a = 0; a < 3; ++a) fresh.pose[static_cast<std::size_t>(a)] += shift_m[a];
  prior_.t_lin_m += shift_m;
}

void SlidingWindow::load(Level& level) {
  Problem& p = level.problem;
  for (int i = 0; i < level.n; ++i) {
    const auto si = static_cast<std::size_t>(i);
    const Node& nd = node(i);
    std::copy(nd.pose.begin(), nd.pose.end(), p.mutable_value(level.pose[si]).begin());
    auto b = p.mutable_value(level.bias[si]);
    for (int k = 0; k < kBiasDim; ++k) b[static_cast<std::size_t>(k)] = nd.bias[k];
    level.gravity[si]->measurement() = nd.input.gravity;
    level.gps[si]->measurement() = nd.input.gps;
    level.altimeter[si]->measurement() = nd.input.altimeter;
    if (i + 1 < level.n) {
      const Node& next = node(i + 1);
      level.vo[si]->measurement() = next.input.vo;
      level.gyro[si]->measurement() = next.input.gyro;
      BiasRandomWalkMeasurement& bw = level.bias_walk[si]->measurement();
      const double dt_s = std::max(static_cast<double>(next.t_ns - nd.t_ns) / kNsPerS, 1.0 / kNsPerS);
      bw.sqrt_information = Eigen::Matrix3d::Identity() / (config_.bias_random_walk_rad_s2_sqrt_hz * std::sqrt(dt_s));
      bw.active = true;
    }
  }
  level.prior->measurement() = prior_;
}

void SlidingWindow::store(const Level& level) {
  const Problem& p = level.problem;
  for (int i = 0; i < level.n; ++i) {
    const auto si = static_cast<std::size_t>(i);
    Node& nd = node(i);
    const auto v = p.value(level.pose[si]);
    std::copy(v.begin(), v.end(), nd.pose.begin());
    const auto b = p.value(level.bias[si]);
    for (int k = 0; k < kBiasDim; ++k) nd.bias[k] = b[static_cast<std::size_t>(k)];
  }
}

namespace {

// Adds one factor's whitened, weighted normal equations to (H, g). Slots
// name, per factor variable, its offset in the 18-vector (or -1: not in it).
bool accumulate(const Factor& f, const double* const* params, const int* offsets, const int* dims, int nvars,
                const RobustLoss& loss, Matrix18d& h, Vector18d& g) {
  Linearized lin;
  lin.m = f.residual_dim();
  std::array<double*, kMaxFactorVariables> jacs{};
  for (int k = 0; k < nvars; ++k) jacs[static_cast<std::size_t>(k)] = lin.j[static_cast<std::size_t>(k)].data();
  if (!f.evaluate(params, lin.r.data(), jacs.data())) return false;
  double s = 0.0;
  for (int i = 0; i < lin.m; ++i) s += lin.r[static_cast<std::size_t>(i)] * lin.r[static_cast<std::size_t>(i)];
  const double w = loss_weight(loss, s);
  for (int a = 0; a < nvars; ++a) {
    const double* ja = jacs[static_cast<std::size_t>(a)];
    for (int ca = 0; ca < dims[a]; ++ca) {
      double acc = 0.0;
      for (int i = 0; i < lin.m; ++i) acc += ja[i * dims[a] + ca] * lin.r[static_cast<std::size_t>(i)];
      g[offsets[a] + ca] += w * acc;
      for (int b = 0; b < nvars; ++b) {
        const double* jb = jacs[static_cast<std::size_t>(b)];
        for (int cb = 0; cb < dims[b]; ++cb) {
          double hab = 0.0;
          for (int i = 0; i < lin.m; ++i) hab += ja[i * dims[a] + ca] * jb[i * dims[b] + cb];
          h(offsets[a] + ca, offsets[b] + cb) += w * hab;
        }
      }
    }
  }
  return true;
}

}  // namespace

void SlidingWindow::marginalize_oldest() {
  // Linearize at the current estimate: level N holds the last solve's
  // measurements; refresh them and the values from the ring.
  Level& level = *levels_[static_cast<std::size_t>(count_ - 1)];
  load(level);
  const Problem& p = level.problem;
  const double* pose0 = p.value(level.pose[0]).data();
  const double* bias0 = p.value(level.bias[0]).data();
  const double* pose1 = p.value(level.pose[1]).data();
  const double* bias1 = p.value(level.bias[1]).data();
  constexpr int kPose0 = 0;
  constexpr int kBias0 = kPoseDim;
  constexpr int kPose1 = kNodeDim;
  constexpr int kBias1 = kNodeDim + kPoseDim;
  Matrix18d h = Matrix18d::Zero();
  Vector18d g = Vector18d::Zero();
  bool ok = true;
  {
    const double* prm[2] = {pose0, bias0};
    const int off[2] = {kPose0, kBias0};
    const int dim[2] = {kPoseDim, kBiasDim};
    ok = ok && accumulate(*level.prior, prm, off, dim, 2, RobustLoss{}, h, g);
  }
  {
    const double* prm[1] = {pose0};
    const int off[1] = {kPose0};
    const int dim[1] = {kPoseDim};
    ok = ok && accumulate(*level.gravity[0], prm, off, dim, 1, RobustLoss{}, h, g);
    ok = ok && accumulate(*level.gps[0], prm, off, dim, 1, config_.gps_loss, h, g);
    ok = ok && accumulate(*level.altimeter[0], prm, off, dim, 1, RobustLoss{}, h, g);
  }
  {
    const double* prm[2] = {pose0, pose1};
    const int off[2] = {kPose0, kPose1};
    const int dim[2] = {kPoseDim, kPoseDim};
    ok = ok && accumulate(*level.vo[0], prm, off, dim, 2, config_.vo_loss, h, g);
  }
  {
    const double* prm[3] = {pose0, pose1, bias0};
    const int off[3] = {kPose0, kPose1, kBias0};
    const int dim[3] = {kPoseDim, kPoseDim, kBiasDim};
    ok = ok && accumulate(*level.gyro[0], prm, off, dim, 3, RobustLoss{}, h, g);
  }
  {
    const double* prm[2] = {bias0, bias1};
    const int off[2] = {kBias0, kBias1};
    const int dim[2] = {kBiasDim, kBiasDim};
    ok = ok && accumulate(*level.bias_walk[0], prm, off, dim, 2, RobustLoss{}, h, g);
  }

  PosePriorMeasurement next;
  const Se3 x1 = se3_from_params(pose1);
  next.t_lin_m = x1.t_m;
  next.q_lin = x1.q;
  next.bias_lin_rad_s = Eigen::Vector3d(bias1[0], bias1[1], bias1[2]);
  next.active = true;
  if (ok) {
    const Matrix9d h_aa = h.topLeftCorner<kNodeDim, kNodeDim>();
    const Matrix9d h_ab = h.topRightCorner<kNodeDim, kNodeDim>();
    const Matrix9d h_bb = h.bottomRightCorner<kNodeDim, kNodeDim>();
    const Vector9d g_a = g.head<kNodeDim>();
    const Vector9d g_b = g.tail<kNodeDim>();
    const Eigen::LDLT<Matrix9d> ldlt(h_aa);
    const Matrix9d k_ab = ldlt.solve(h_ab);  // H_aa^-1 H_ab
    const Vector9d k_g = ldlt.solve(g_a);
    Matrix9d h_p = h_bb - h_ab.transpose() * k_ab;
    h_p = 0.5 * (h_p + h_p.transpose());
    const Vector9d g_p = g_b - h_ab.transpose() * k_g;
    const Eigen::SelfAdjointEigenSolver<Matrix9d> eig(h_p);
    const Vector9d lambda = eig.eigenvalues();
    const double floor = kPriorEigenFloor * std::max(lambda.maxCoeff(), 0.0);
    Vector9d sqrt_l = Vector9d::Zero();
    Vector9d inv_sqrt_l = Vector9d::Zero();
    for (int i = 0; i < kNodeDim; ++i) {
      if (lambda[i] > floor && lambda[i] > 0.0) {
        sqrt_l[i] = std::sqrt(lambda[i]);
        inv_sqrt_l[i] = 1.0 / sqrt_l[i];
      }
    }
    const Matrix9d vt = eig.eigenvectors().transpose();
    next.sqrt_information = sqrt_l.asDiagonal() * vt;
    next.r0 = inv_sqrt_l.asDiagonal() * (vt * g_p);
    if (!(next.sqrt_information.allFinite() && next.r0.allFinite())) ok = false;
  }
  if (!ok) {
    // Not evaluable (should not happen at an accepted estimate): keep the
    // old prior's strength on the next node, centred on its estimate.
    next.sqrt_information = prior_.sqrt_information;
    next.r0.setZero();
  }
  prior_ = next;
  head_ = (head_ + 1) % config_.window_nodes;
  --count_;
}

bool SlidingWindow::hold_gauge(const Se3& oldest_before) {
  for (int i = 0; i < count_; ++i) {
    if (node(i).input.gps.active) return false;
  }
  const Se3 oldest_after = se3_from_params(node(0).pose.data());
  const double dyaw_rad = heading_rad(oldest_before.q) - heading_rad(oldest_after.q);
  const Eigen::Quaterniond rz(Eigen::AngleAxisd(dyaw_rad, Eigen::Vector3d::UnitZ()));
  // Rotate about the oldest node, then shift it back horizontally.
  const Eigen::Vector3d pivot_m = oldest_after.t_m;
  Eigen::Vector3d shift_m = oldest_before.t_m - oldest_after.t_m;
  shift_m.z() = 0.0;
  for (int i = 0; i < count_; ++i) {
    Se3 t = se3_from_params(node(i).pose.data());
    t.q = (rz * t.q).normalized();
    t.t_m = pivot_m + rz * (t.t_m - pivot_m) + shift_m;
    node(i).pose = se3_to_params(t);
  }
  return true;
}

Result<WindowUpdateReport> SlidingWindow::add_node(const NodeInput& in) {
  if (!configured_) return Status(ErrorCode::kInvalidArgument, "sliding window: not configured");
  if (count_ > 0 && in.t_ns <= newest_time_ns()) {
    return Status(ErrorCode::kInvalidArgument, "sliding window: node time not after the newest node's");
  }
  if (!measurement_finite(in)) return Status(ErrorCode::kInvalidArgument, "sliding window: non-finite measurement");
  WindowUpdateReport report;

  Node fresh;
  fresh.t_ns = in.t_ns;
  fresh.input = in;
  if (count_ == 0) {
    Se3 start;
    start.q = start_orientation_;
    fresh.pose = se3_to_params(start);
    fresh.bias.setZero();
    prior_ = PosePriorMeasurement{};
    prior_.t_lin_m = start.t_m;
    prior_.q_lin = start.q;
    Vector9d s_diag;
    const double rp = 1.0 / config_.start_roll_pitch_sigma_rad;
    const double pos = 1.0 / config_.start_position_sigma_m;
    const double bias = 1.0 / config_.start_bias_sigma_rad_s;
    s_diag << pos, pos, pos, rp, rp, 1.0 / config_.start_yaw_sigma_rad, bias, bias, bias;
    // The rotation tangent is in the body frame: for a level start, body z
    // is the world vertical (yaw), x and y the roll / pitch axes.
    prior_.sqrt_information = s_diag.asDiagonal();
    prior_.active = true;
    newest_cov_ = s_diag.head<kPoseDim>().cwiseInverse().cwiseAbs2().asDiagonal();
  } else {
    predict_new_node(in, fresh);
    if (count_ == config_.window_nodes) {
      marginalize_oldest();
      report.marginalized = true;
    }
  }

  // The GPS fix: anchor, or gate against the predicted antenna position.
  if (fresh.input.gps.active) {
    const Se3 pred = se3_from_params(fresh.pose.data());
    const Eigen::Vector3d antenna = pred * fresh.input.gps.lever_arm_body_m;
    const Eigen::Vector3d innovation = fresh.input.gps.antenna_position_world_m - antenna;
    if (!anchored_) {
      shift_window(innovation, fresh);
      anchored_ = true;
      report.gps_anchored_now = true;
    } else {
      const Eigen::Matrix3d s = fresh.input.gps.sqrt_information;
      const Eigen::Matrix3d gps_cov = (s.transpose() * s).inverse();
      const Eigen::Matrix3d r_wb = pred.rotation();
      const double dt_s = count_ > 0 ? static_cast<double>(in.t_ns - newest_time_ns()) / kNsPerS : 0.0;
      const Eigen::Matrix3d innov_cov = gps_cov + r_wb * newest_cov_.topLeftCorner<3, 3>() * r_wb.transpose() +
                                        config_.gate_growth_m2_s * std::max(dt_s, 0.0) * Eigen::Matrix3d::Identity();
      const double chi2 = innovation.dot(innov_cov.ldlt().solve(innovation));
      if (chi2 <= config_.gps_gate_chi2) {
        gated_run_ = 0;
      } else {
        if (gated_run_ == 0) gated_run_start_ns_ = in.t_ns;
        ++gated_run_;
        const double run_span_s = static_cast<double>(in.t_ns - gated_run_start_ns_) / kNsPerS;
        if (config_.gps_relock_fixes > 0 && gated_run_ >= config_.gps_relock_fixes &&
            run_span_s >= config_.gps_relock_span_s) {
          shift_window(innovation, fresh);
          gated_run_ = 0;
          report.gps_relocked = true;
        } else {
          fresh.input.gps.active = false;
          report.gps_gated = true;
        }
      }
    }
  }

  node(count_) = fresh;
  ++count_;
  Level& level = *levels_[static_cast<std::size_t>(count_ - 1)];
  load(level);
  if (Status st = level.lm.restart(config_.lm); !st) {
    --count_;
    return st;
  }
  report.initial_cost = level.lm.cost();
  const Se3 oldest_before = se3_from_params(node(0).pose.data());
  while (level.lm.step()) {
  }
  store(level);
  if (config_.hold_gauge_without_gps && count_ >= 2) report.gauge_held = hold_gauge(oldest_before);
  report.nodes = count_;
  report.vo_predicted = !in.vo.active && count_ > 1;
  report.iterations = level.lm.iterations();
  report.final_cost = level.lm.cost();
  report.reason = level.lm.reason();
  for (std::size_t i = 0; i < level.vo.size(); ++i) {
    if (level.vo[i]->measurement().active && level.lm.factor_weight(level.vo_id[i]) < config_.rejected_weight) {
      ++report.vo_downweighted;
    }
  }
  if (!level.vo.empty() && in.vo.active) report.newest_vo_weight = level.lm.factor_weight(level.vo_id.back());
  for (std::size_t i = 0; i < level.gps.size(); ++i) {
    if (level.gps[i]->measurement().active && level.lm.factor_weight(level.gps_id[i]) < config_.rejected_weight) {
      ++report.gps_downweighted;
    }
  }
  double cov[kPoseDim * kPoseDim];
  report.covariance_ok = level.lm.marginal_covariance(level.pose[static_cast<std::size_t>(count_ - 1)], cov);
  if (report.covariance_ok) {
    for (int r = 0; r < kPoseDim; ++r) {
      for (int c = 0; c < kPoseDim; ++c) newest_cov_(r, c) = cov[r * kPoseDim + c];
    }
  }
  return report;
}

}  // namespace rivermap::state_estimator
