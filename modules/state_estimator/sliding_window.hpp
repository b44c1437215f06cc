// rivermap::state_estimator — the incremental sliding-window graph of the
// paper's Section V (eq. 8 solved by LM, eq. 9), with the oldest state
// marginalized into a prior (Schur complement) instead of dropped.
//
// Nodes: s_k = (T_world_body_k, gyro bias b_k) at the camera frames t_k.
// Edges, per node k (estimator_factors.hpp):
//   between k-1 and k: VO relative pose (robust loss), preintegrated gyro
//                      rotation, gyro-bias random walk;
//   global (edges to the paper's fictitious zero state, i.e. unary):
//                      inclinometer (roll, pitch), GPS antenna position
//                      (robust loss + innovation gate), altimeter height;
//   the oldest node:   the prior (start prior, then the marginalization
//                      prior of everything that left the window).
//
// Fixed structure: a window of n nodes always has the same variables and
// factor slots; a missing measurement is an inactive factor (zero residual).
// configure() builds one Problem per fill level n = 1..N (the window fills
// at the start) and prepares each once: the pattern, the block AMD and
// CHOLMOD's symbolic factorization of every level exist before the first
// node, and each add_node() only restarts the solver on the matching level
// (SparseLm::restart). After the window is full it always uses level N.
//
// Marginalization: when node N+1 arrives, the factors touching the oldest
// node (its prior, its unary factors, the edges to node 1) are linearized at
// the current estimate (with their IRLS weights); the Schur complement of
// the oldest (pose, bias) gives H_p, g_p on node 1's (pose, bias), stored as
// r = S d + r0 with S^T S = H_p (eigen square root, eigenvalues below
// kPriorEigenFloor dropped) and S^T r0 = g_p (PosePriorFactor). The
// linearization point is not fixed afterwards (no first-estimate Jacobians):
// a known approximation of sliding-window smoothers.
//
// Gauge: without a GPS fix in the window, the heading and the horizontal
// position are unobserved (every other factor is invariant under a rotation
// about the world vertical and a horizontal shift), and only the prior's
// weak start information holds them. LM then moved them freely: on the
// simulator's river2km the heading of VO + gyro turned by 0.87 rad in 45 s,
// more with more iterations, while VO alone stayed within 0.008 rad. So,
// when no fix is in the window, each solve is followed by the rotation about
// the vertical and the horizontal shift that put the oldest node back at its
// heading and horizontal position before the solve (the gauge fixing of
// sliding-window VIO smoothers). The relative geometry, the height, roll,
// pitch and biases are untouched; with a fix in the window GPS moves them.
//
// VO outage: a node without VO gets the constant-velocity prediction as its
// VO edge, with a covariance that grows with the gap, so that the position
// stays defined and its covariance grows while the gyro, the inclinometer,
// the altimeter and GPS carry on.
//
// Anchoring: without a start position, the window starts at the world
// origin; the first accepted GPS fix shifts the whole window (translations
// and the prior's linearization point) onto it. Later fixes pass the
// innovation gate: chi^2 of (fix - predicted antenna position) against
// (GPS covariance + the newest position covariance + growth) above
// gps_gate_chi2 makes the fix inactive and counts it as rejected; accepted
// fixes still carry a robust loss.
//
// Re-anchoring: the gate trusts the window's covariance. When the window is
// wrong by more than it thinks (a long VO outage on the constant-velocity
// edge while GPS is lost: the position error grows with the velocity error
// times the time, the covariance only with its square root), every later
// fix fails the gate and the estimate never comes back: a lock-out. So
// gps_relock_fixes consecutive gated fixes that span gps_relock_span_s
// shift the window onto the last of them, as the first fix does, and that
// fix is used. A GPS fault that lasts as long (a multipath walk, not a
// jump) then moves the estimate too: with no other absolute reference the
// fixes that agree with each other for that long are taken as the truth.
//
// Memory: everything is allocated in configure(); add_node() performs no
// heap allocation (test/sliding_window_test.cpp).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include "modules/state_estimator/estimator_factors.hpp"
#include "modules/state_estimator/sparse_lm.hpp"
#include "platform/core/status.hpp"

namespace rivermap::state_estimator {

// Eigenvalues of the marginalization prior's information below this
// fraction of the largest are treated as unobserved (not inverted).
inline constexpr double kPriorEigenFloor = 1e-12;

struct SlidingWindowConfig {
  int window_nodes = 20;                                 // N >= 2
  LmOptions lm = default_lm_options();
  RobustLoss vo_loss{LossKind::kCauchy, 3.0};            // whitened units (sigma)
  RobustLoss gps_loss{LossKind::kCauchy, 3.0};
  double rejected_weight = 0.25;                         // final IRLS weight below: counted as rejected
  double gps_gate_chi2 = 16.27;                          // 3 dof, 0.1 % tail
  double gate_growth_m2_s = 1.0;                         // [m^2/s] position variance growth since the last solve
  // Gate lock-out (see "Re-anchoring"): this many consecutive gated fixes,
  // the first and the last at least gps_relock_span_s apart, re-anchor the
  // window on the last of them (0: never).
  int gps_relock_fixes = 5;
  double gps_relock_span_s = 1.5;
  // Start prior on the first node.
  double start_position_sigma_m = 100.0;                 // gauge about the origin: GPS fixes take over
  double start_roll_pitch_sigma_rad = 0.2;
  double start_yaw_sigma_rad = 0.5;
  double start_bias_sigma_rad_s = 0.02;
  Eigen::Quaterniond start_orientation = Eigen::Quaterniond::Identity();  // world <- body
  // A node without VO gets the constant-velocity prediction as its edge,
  // with these sigmas (translation: per second of gap).
  double outage_speed_sigma_m_s = 2.0;
  double outage_rotation_sigma_rad = 1.0;
  // Hold the unobserved heading and horizontal position (see "Gauge" above)
  // while no GPS fix is in the window.
  bool hold_gauge_without_gps = true;
  // Gyro-bias random walk density [rad/s^2/sqrt(Hz)] (bias factor S = I / (sigma sqrt(dt))).
  double bias_random_walk_rad_s2_sqrt_hz = 1e-4;

  static LmOptions default_lm_options() {
    LmOptions o;
    o.max_iterations = 10;
    o.function_tolerance = 1e-10;
    o.gradient_tolerance = 1e-9;
    return o;
  }
};

// What arrives with node k. vo and gyro are the edge from node k-1 (ignored
// for the first node); any measurement may be inactive.
struct NodeInput {
  std::int64_t t_ns = 0;                  // [ns] mission clock
  RelativePoseMeasurement vo;             // body_{k-1} <- body_k
  GyroRotationMeasurement gyro;           // body_{k-1} <- body_k
  InclinometerMeasurement gravity;
  GpsPositionMeasurement gps;
  AltimeterMeasurement altimeter;
};

struct WindowUpdateReport {
  int nodes = 0;                    // in the window after the update
  int iterations = 0;
  double initial_cost = 0.0;
  double final_cost = 0.0;
  StopReason reason = StopReason::kNotStarted;
  bool marginalized = false;        // the oldest node went into the prior
  bool gps_gated = false;           // this node's fix failed the innovation gate
  bool vo_predicted = false;        // no VO: the edge is the constant-velocity prediction
  bool gps_anchored_now = false;    // this node's fix anchored the window
  bool gps_relocked = false;        // this node's fix re-anchored the window after a gate lock-out
  int vo_downweighted = 0;          // active VO edges in the window with weight < rejected_weight
  double newest_vo_weight = 1.0;    // IRLS weight of the VO edge into this node (1: none or not down-weighted)
  int gps_downweighted = 0;         // active fixes in the window with weight < rejected_weight
  bool covariance_ok = false;
  bool gauge_held = false;          // no fix in the window: heading and horizontal position held (see "Gauge")
};

class SlidingWindow {
 public:
  SlidingWindow();
  ~SlidingWindow();
  SlidingWindow(const SlidingWindow&) = delete;
  SlidingWindow& operator=(const SlidingWindow&) = delete;

  // Validates the config (errors name the field) and allocates everything.
  Status configure(const SlidingWindowConfig& config);
  // Empties the window (keeps the allocations).
  void reset();
  // The orientation (world <- body) the next first node starts from and its
  // prior is centred on (e.g. roll and pitch from the inclinometer); reset()
  // returns to the config's.
  void set_start_orientation(const Eigen::Quaterniond& q_world_body);

  // Adds node k and solves. Errors (state unchanged): not configured, t_ns
  // not after the newest node's, a non-finite active measurement.
  Result<WindowUpdateReport> add_node(const NodeInput& input);

  int size() const;
  bool anchored() const;
  std::int64_t newest_time_ns() const;
  // Newest node: T_world_body, bias, and the 6x6 marginal covariance over
  // the local coordinates [dt (body, m); dtheta (body, rad)].
  Eigen::Vector3d newest_position_m() const;
  Eigen::Quaterniond newest_orientation() const;
  Eigen::Vector3d newest_bias_rad_s() const;
  const Matrix6d& newest_covariance() const;
  // Node i of the window (0 = oldest).
  std::int64_t node_time_ns(int i) const;
  Eigen::Vector3d node_position_m(int i) const;
  Eigen::Quaterniond node_orientation(int i) const;

 private:
  struct Level;
  struct Node {
    std::int64_t t_ns = 0;
    NodeInput input;
    std::array<double, Se3Manifold::kAmbient> pose{};
    Eigen::Vector3d bias = Eigen::Vector3d::Zero();
  };
  Node& node(int i);
  const Node& node(int i) const;
  void predict_new_node(const NodeInput& in, Node& out) const;
  void marginalize_oldest();
  // Moves every node, the new one and the prior's linearization point by shift_m (world).
  void shift_window(const Eigen::Vector3d& shift_m, Node& fresh);
  // The "Gauge" rule after a solve; false (nothing moved) with a fix in the window.
  bool hold_gauge(const Se3& oldest_before);
  void load(Level& level);
  void store(const Level& level);

  SlidingWindowConfig config_;
  bool configured_ = false;
  std::vector<Node> ring_;
  int head_ = 0;  // ring index of the oldest node
  int count_ = 0;
  bool anchored_ = false;
  int gated_run_ = 0;                   // consecutive gated fixes
  std::int64_t gated_run_start_ns_ = 0;  // [ns] the first of them
  PosePriorMeasurement prior_;
  Eigen::Quaterniond start_orientation_ = Eigen::Quaterniond::Identity();
  Matrix6d newest_cov_ = Matrix6d::Identity();
  std::vector<std::unique_ptr<Level>> levels_;  // levels_[n - 1]: n nodes
};

}  // namespace rivermap::state_estimator
