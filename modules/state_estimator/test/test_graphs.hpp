// Test support: random poses and a synthetic circular pose graph with loop
// closures, built from a known ground truth.
#pragma once

#include <cmath>
#include <cstdint>
#include <numbers>
#include <random>
#include <vector>

#include "modules/state_estimator/pose_graph.hpp"

namespace rivermap::state_estimator::test {

inline Se3 random_pose(std::mt19937_64& rng, double max_translation_m, double max_angle_rad) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Eigen::Vector3d axis(u(rng), u(rng), u(rng));
  axis.normalize();
  const double angle = max_angle_rad * std::abs(u(rng));
  return Se3{so3_exp(angle * axis), max_translation_m * Eigen::Vector3d(u(rng), u(rng), u(rng))};
}

inline Vector6d random_delta(std::mt19937_64& rng, double sigma_m, double sigma_rad) {
  std::normal_distribution<double> n(0.0, 1.0);
  Vector6d d;
  for (int k = 0; k < 3; ++k) d[k] = sigma_m * n(rng);
  for (int k = 3; k < 6; ++k) d[k] = sigma_rad * n(rng);
  return d;
}

struct SyntheticGraph {
  std::vector<Se3> truth;   // T_w_i
  PoseGraph graph;          // measurements (maybe noisy), perturbed initial values
};

struct SyntheticOptions {
  int poses = 50;
  double radius_m = 10.0;
  double climb_m = 0.05;          // per pose along z (a helix: not planar)
  int loop_every = 5;             // pose i (i % loop_every == 0) is closed to pose i + poses/2
  double meas_sigma_m = 0.0;      // measurement noise
  double meas_sigma_rad = 0.0;
  double init_sigma_m = 0.3;      // perturbation of the initial values (not of pose 0)
  double init_sigma_rad = 0.1;
  double info_translation = 100.0;  // 1/sigma^2 [1/m^2]
  double info_rotation = 1000.0;    // [1/rad^2] (of 2 vec(q) ~ rad)
  std::uint64_t seed = 1;
};

inline SyntheticGraph make_circle_graph(const SyntheticOptions& o) {
  std::mt19937_64 rng(o.seed);
  SyntheticGraph s;
  for (int i = 0; i < o.poses; ++i) {
    const double a = 2.0 * std::numbers::pi * i / o.poses;
    const Eigen::Vector3d p(o.radius_m * std::cos(a), o.radius_m * std::sin(a), o.climb_m * i);
    const Eigen::Quaterniond q = so3_exp(Eigen::Vector3d(0.05 * std::sin(3.0 * a), 0.03 * std::cos(2.0 * a),
                                                         a + std::numbers::pi / 2.0));
    s.truth.push_back(Se3{q, p});
  }
  Matrix6d info = Matrix6d::Zero();
  info.diagonal() << o.info_translation, o.info_translation, o.info_translation, o.info_rotation, o.info_rotation,
      o.info_rotation;
  auto add_edge = [&](int i, int j) {
    const Se3 z = s.truth[static_cast<std::size_t>(i)].inverse() * s.truth[static_cast<std::size_t>(j)];
    PoseGraphEdge e;
    e.from_id = i;
    e.to_id = j;
    e.measurement = se3_plus(z, random_delta(rng, o.meas_sigma_m, o.meas_sigma_rad));
    e.information = info;
    s.graph.edges.push_back(e);
  };
  for (int i = 0; i + 1 < o.poses; ++i) add_edge(i, i + 1);
  add_edge(o.poses - 1, 0);
  for (int i = 0; i < o.poses / 2; i += o.loop_every) add_edge(i, i + o.poses / 2);
  for (int i = 0; i < o.poses; ++i) {
    PoseGraphVertex v;
    v.id = i;
    v.pose = i == 0 ? s.truth[0]
                    : se3_plus(s.truth[static_cast<std::size_t>(i)], random_delta(rng, o.init_sigma_m, o.init_sigma_rad));
    s.graph.vertices.push_back(v);
  }
  return s;
}

// Largest translation [m] and rotation [rad] error of the graph's poses vs the truth.
inline void max_pose_error(const PoseGraph& g, const std::vector<Se3>& truth, double& dt_m, double& dr_rad) {
  dt_m = 0.0;
  dr_rad = 0.0;
  for (std::size_t i = 0; i < g.vertices.size(); ++i) {
    const Se3 d = truth[i].inverse() * g.vertices[i].pose;
    dt_m = std::max(dt_m, (g.vertices[i].pose.t_m - truth[i].t_m).norm());
    dr_rad = std::max(dr_rad, so3_log(d.q).norm());
  }
}

}  // namespace rivermap::state_estimator::test
