// SE(3) pose-graph factor and graph optimization (see pose_graph.hpp).
#include "modules/state_estimator/pose_graph.hpp"

#include <unordered_map>
#include <utility>

namespace rivermap::state_estimator {

std::array<double, Se3Manifold::kAmbient> se3_to_params(const Se3& t) {
  return {t.t_m.x(), t.t_m.y(), t.t_m.z(), t.q.x(), t.q.y(), t.q.z(), t.q.w()};
}

Se3 se3_from_params(const double* p) {
  return Se3{Eigen::Quaterniond(p[6], p[3], p[4], p[5]), Eigen::Vector3d(p[0], p[1], p[2])};
}

Vector6d pose_graph_residual(const Se3& t_i, const Se3& t_j, const Se3& z, Matrix6d* jacobian_i,
                             Matrix6d* jacobian_j) {
  const Se3 a = t_i.inverse() * t_j;
  const Se3 z_inv = z.inverse();
  Se3 e = z_inv * a;
  if (e.q.w() < 0.0) e.q.coeffs() = -e.q.coeffs();
  Vector6d r;
  r.head<3>() = e.t_m;
  r.tail<3>() = 2.0 * e.q.vec();
  if (jacobian_i == nullptr && jacobian_j == nullptr) return r;
  const Eigen::Matrix3d q_mat = e.q.w() * Eigen::Matrix3d::Identity() + skew(e.q.vec());
  if (jacobian_i != nullptr) {
    const Eigen::Matrix3d rz_t = z_inv.rotation();
    jacobian_i->setZero();
    jacobian_i->block<3, 3>(0, 0) = -rz_t;
    jacobian_i->block<3, 3>(0, 3) = rz_t * skew(a.t_m);
    jacobian_i->block<3, 3>(3, 3) = -q_mat * a.rotation().transpose();
  }
  if (jacobian_j != nullptr) {
    jacobian_j->setZero();
    jacobian_j->block<3, 3>(0, 0) = e.rotation();
    jacobian_j->block<3, 3>(3, 3) = q_mat;
  }
  return r;
}

bool RelativePoseFactor::evaluate(const double* const* params, double* residual, double* const* jacobians) const {
  const Se3 t_i = se3_from_params(params[0]);
  const Se3 t_j = se3_from_params(params[1]);
  Matrix6d j_i;
  Matrix6d j_j;
  const bool want_i = jacobians != nullptr && jacobians[0] != nullptr;
  const bool want_j = jacobians != nullptr && jacobians[1] != nullptr;
  const Vector6d r = pose_graph_residual(t_i, t_j, z_, want_i ? &j_i : nullptr, want_j ? &j_j : nullptr);
  for (int k = 0; k < 6; ++k) residual[k] = r[k];
  // Row-major output (Eigen's default storage is column-major).
  using RowMajor6d = Eigen::Matrix<double, 6, 6, Eigen::RowMajor>;
  if (want_i) Eigen::Map<RowMajor6d>{jacobians[0]} = j_i;
  if (want_j) Eigen::Map<RowMajor6d>{jacobians[1]} = j_j;
  return r.allFinite();
}

Result<PoseGraphResult> optimize_pose_graph(const PoseGraph& graph, const LmOptions& options) {
  if (graph.vertices.empty()) return Status(ErrorCode::kInvalidArgument, "pose graph has no vertices");
  Problem problem;
  auto manifold = std::make_shared<Se3Manifold>();
  std::unordered_map<int, VariableId> var_of_id;
  int fixed_id = graph.vertices.front().id;
  VariableId fixed_var = 0;
  for (const PoseGraphVertex& v : graph.vertices) {
    const auto params = se3_to_params(v.pose);
    Result<VariableId> id = problem.add_variable(params, manifold);
    if (!id) return id.status();
    if (!var_of_id.emplace(v.id, *id).second) {
      return Status(ErrorCode::kInvalidArgument, "duplicate vertex id " + std::to_string(v.id));
    }
    if (v.id <= fixed_id) {
      fixed_id = v.id;
      fixed_var = *id;
    }
  }
  if (Status st = problem.set_constant(fixed_var); !st) return st;
  for (std::size_t k = 0; k < graph.edges.size(); ++k) {
    const PoseGraphEdge& e = graph.edges[k];
    const auto i = var_of_id.find(e.from_id);
    const auto j = var_of_id.find(e.to_id);
    if (i == var_of_id.end() || j == var_of_id.end()) {
      return Status(ErrorCode::kInvalidArgument, "edge " + std::to_string(k) + " names an unknown vertex");
    }
    const std::array<VariableId, 2> vars = {i->second, j->second};
    Result<FactorId> f = problem.add_factor(std::make_unique<RelativePoseFactor>(e.measurement), vars,
                                            e.information, graph.edge_loss);
    if (!f) return Status(f.status().code(), "edge " + std::to_string(k) + ": " + f.status().message());
  }
  SparseLm solver;
  Result<LmReport> report = solver.solve(problem, options);
  if (!report) return report.status();
  PoseGraphResult out;
  out.optimized = graph;
  for (std::size_t k = 0; k < graph.vertices.size(); ++k) {
    out.optimized.vertices[k].pose = se3_from_params(problem.value(static_cast<VariableId>(k)).data());
  }
  out.report = std::move(report.value());
  out.fixed_vertex_id = fixed_id;
  return out;
}

}  // namespace rivermap::state_estimator
