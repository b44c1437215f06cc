// rivermap::state_estimator — SE(3) pose graphs: the relative-pose factor and
// the optimization of a whole graph with the sparse LM (sparse_lm.hpp).
//
// Relative-pose factor between poses T_i = T_w_i and T_j = T_w_j with the
// measurement Z = T_i_j (the pose of j in frame i) and information Omega
// (6x6, translation first, like the g2o EDGE_SE3:QUAT):
//   E = Z^-1 (T_i^-1 T_j),   r = [ t_E (m) ; 2 vec(q_E) ]   (6),
// q_E taken with w >= 0 (so that r is continuous up to a 180 degree error).
// The Jacobians are analytic, w.r.t. the right-applied local coordinates
// [dt; dtheta] of each pose (se3.hpp): with A = T_i^-1 T_j, R_Z the rotation
// of Z, R_E, R_A those of E and A, t_A the translation of A and
// Q(q_E) = w I + [v]_x for q_E = (w, v):
//   dr/d(delta_i) = [ -R_Z^T   R_Z^T [t_A]_x ;  0   -Q R_A^T ]
//   dr/d(delta_j) = [  R_E     0             ;  0    Q       ]
// (from E(delta_i) = Z^-1 D(delta_i)^-1 A, E(delta_j) = E D(delta_j) and
// q_E (x) q(phi) ~ q_E + 1/2 [ -v.phi ; Q phi ]).
//
// optimize_pose_graph(): one Se3Manifold variable per vertex, one factor per
// edge with the graph's robust loss; the vertex with the LOWEST id is held
// fixed (the gauge). The optimized graph has the same vertices (same order,
// same ids) and edges; only the vertex poses change.
#pragma once

#include <vector>

#include "modules/state_estimator/se3.hpp"
#include "modules/state_estimator/sparse_lm.hpp"
#include "platform/core/status.hpp"

namespace rivermap::state_estimator {

struct PoseGraphVertex {
  int id = 0;
  Se3 pose;  // T_w_i
};

struct PoseGraphEdge {
  int from_id = 0;   // i
  int to_id = 0;     // j
  Se3 measurement;   // Z = T_i_j
  Matrix6d information = Matrix6d::Identity();  // translation first
};

struct PoseGraph {
  std::vector<PoseGraphVertex> vertices;  // in file order, unique ids
  std::vector<PoseGraphEdge> edges;
  RobustLoss edge_loss;  // applied to every edge (not stored in g2o files)
};

struct PoseGraphResult {
  PoseGraph optimized;
  LmReport report;           // robust_weights / factor_chi2 are per edge, in edge order
  int fixed_vertex_id = 0;   // the gauge vertex (lowest id)
};

// The residual of one edge (E and r as above); jacobian_i/_j may be null.
Vector6d pose_graph_residual(const Se3& t_i, const Se3& t_j, const Se3& z, Matrix6d* jacobian_i,
                             Matrix6d* jacobian_j);

// The Factor for sparse_lm: variables (T_i, T_j), both Se3Manifold.
class RelativePoseFactor final : public Factor {
 public:
  explicit RelativePoseFactor(const Se3& measurement) : z_(measurement) {}
  int residual_dim() const override { return 6; }
  bool evaluate(const double* const* params, double* residual, double* const* jacobians) const override;

 private:
  Se3 z_;
};

// Ambient layout of an Se3Manifold variable: [tx ty tz qx qy qz qw].
std::array<double, Se3Manifold::kAmbient> se3_to_params(const Se3& t);
Se3 se3_from_params(const double* p);

// Errors: empty graph, an edge naming an unknown vertex, duplicate vertex ids,
// an information matrix that is not positive definite (kInvalidArgument, the
// edge index named); solver failures.
Result<PoseGraphResult> optimize_pose_graph(const PoseGraph& graph, const LmOptions& options);

}  // namespace rivermap::state_estimator
