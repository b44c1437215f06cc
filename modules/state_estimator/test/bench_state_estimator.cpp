// Benchmarks of the sliding-window estimator (issue: "a window update (20
// nodes, with GPS) takes <= 5 ms", one core) and a side-by-side of our sparse
// LM (sparse_lm.hpp) with Ceres Solver on identical problems.
//
// BM_WindowUpdate
//   SlidingWindow of 20 nodes (default SlidingWindowConfig), steady state:
//   the window is filled with 40 nodes first (untimed), then every iteration
//   is one add_node() of a 15 Hz node with noisy VO (2 cm / 2 mrad), gyro
//   (1 mrad per frame, constant true bias), gravity direction (10 mrad),
//   altimeter (5 cm) and a GPS fix (2.5 m) on every 5th node. Building the
//   NodeInput is excluded (PauseTiming). Counters: LM iterations per update,
//   p50 / p99 of the update time (steady_clock around add_node()).
//
// BM_Solve/<solver>/<problem>  (solver: ours, ours_supernodal, ours_restart, ceres)
//   The same problem given to both solvers. Problems:
//     window20   N = 20 poses + 20 gyro biases, the window's factors
//                (estimator_factors.hpp: prior, VO with Cauchy(3), gyro,
//                bias random walk, inclinometer, altimeter, GPS with
//                Cauchy(3) on every 5th node), noisy measurements, initial
//                values = dead reckoning of the noisy VO, perturbed.
//     circle200  test_graphs.hpp make_circle_graph: 200 poses, a loop
//                closure every 5 poses, noisy measurements.
//     sphere250  10 rings x 25 poses on a 20 m sphere, odometry along the
//                rings plus an edge to the same pose of the next ring;
//                initial values = composed noisy odometry.
//     grid256    an 8 x 8 x 4 lattice (2 m), snake-order odometry plus all
//                lattice neighbours; initial values = composed odometry.
//   The pose graphs are written as g2o files (RIVERMAP_BENCH_G2O_DIR, default
//   $TMPDIR/rivermap_bench_g2o) and read back, so that both solvers see exactly
//   the graph that `rivermap posegraph FILE.g2o` sees (the vertex with the
//   lowest id fixed, no robust loss).
//
//   What is timed (both solvers alike): the SOLVE from the same initial values
//   every iteration, problem construction excluded. ours = a fresh SparseLm:
//   prepare() (pattern, block AMD, cholmod_analyze) + step() loop + finish();
//   ceres = ceres::Solve() (its preprocessing, ordering and symbolic analysis
//   + iterations). ours_restart = SparseLm::restart() on the prepared
//   pattern + step() loop, which is what SlidingWindow does per node (no
//   Ceres equivalent). ours_supernodal = ours with
//   LmOptions::linear_solver = kSupernodal (CHOLMOD supernodal + BLAS).
//   Resetting the values (memcpy) is inside the timing for both (negligible).
//
//   Same cost: Ceres gets one ceres::CostFunction per factor that calls our
//   Factor::evaluate() (and whitens with the same square root of the
//   information as our Problem does), the same robust loss, and the same
//   retraction (CeresManifold below). Our cost is F = 1/2 sum rho(s) with
//   Cauchy rho(s) = d^2 log(1 + s / d^2) (sparse_lm.hpp); ceres::CauchyLoss(a)
//   is rho(s) = a^2 log(1 + s / a^2) and Ceres' cost is also 1/2 sum rho(s),
//   so CauchyLoss(d) is our Cauchy with scale d. Before any timing the
//   initial costs of both are compared (relative difference <= 1e-12), then
//   both are solved once and the final costs compared (<= 1e-6 relative);
//   either failing makes every benchmark of that problem SkipWithError.
//   Tolerances (both): max 100 iterations, relative cost decrease 1e-12,
//   gradient max-norm 1e-10, step 1e-14 (ours: LmOptions' defaults, i.e. what
//   `rivermap posegraph` uses; Ceres: function / gradient / parameter
//   tolerance, the last relative to |x| where ours is absolute). Ceres:
//   LEVENBERG_MARQUARDT, SPARSE_NORMAL_CHOLESKY with
//   SUITE_SPARSE, num_threads = 1 (run with OMP_NUM_THREADS=1 as well).
//
// Without Ceres at configure time (RIVERMAP_HAVE_CERES undefined) only
// BM_WindowUpdate and the ours / ours_supernodal / ours_restart solves are
// built (the table shows n/a for Ceres).
//
// benchmark::DoNotOptimize is only given const lvalues here: Google
// Benchmark 1.7.1's non-const overload ("+m,r" asm constraint) corrupted a
// double with GCC 12 -O3 (the value read back afterwards was garbage).
//
// At the end a summary table: per problem the median over the repetitions of
// CPU time per solve, ours vs Ceres, their ratio, both final costs.
#include <benchmark/benchmark.h>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <numbers>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "modules/state_estimator/estimator_factors.hpp"
#include "modules/state_estimator/g2o_io.hpp"
#include "modules/state_estimator/pose_graph.hpp"
#include "modules/state_estimator/sliding_window.hpp"
#include "modules/state_estimator/sparse_lm.hpp"
#include "modules/state_estimator/test/test_graphs.hpp"

#ifdef RIVERMAP_HAVE_CERES
#include <ceres/ceres.h>
#endif

namespace {

namespace se = rivermap::state_estimator;
using se::Se3;
using se::Vector6d;

// ---------------------------------------------------------------------------
// Synthetic boat trajectory and sensors (15 Hz camera frames).

constexpr double kFrameDtS = 1.0 / 15.0;
constexpr std::int64_t kFrameDtNs = 66'666'667;
constexpr double kVoSigmaM = 0.02;
constexpr double kVoSigmaRad = 0.002;
constexpr double kGyroSigmaRad = 0.001;     // per frame-to-frame rotation
constexpr double kGravitySigmaRad = 0.01;
constexpr double kGpsSigmaM = 2.5;
constexpr double kAltSigmaM = 0.05;
constexpr int kGpsEvery = 5;
constexpr int kWindowNodes = 20;

// A boat going up a winding river at about 2.5 m/s: the course swings
// +-35 deg, the hull rolls and pitches a few degrees, the camera height
// above the water bobs by 0.2 m.
Se3 boat_truth(int k) {
  const double t = k * kFrameDtS;
  const double yaw = 1.1 + 0.6 * std::sin(0.05 * t) + 0.05 * std::sin(0.9 * t);
  const double roll = 0.04 * std::sin(1.3 * t + 0.2);
  const double pitch = 0.025 * std::sin(0.8 * t);
  Se3 x;
  x.q = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) * Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
        Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX());
  // Position: integrate the course analytically enough for a benchmark
  // (the exact path does not matter, only that it is smooth).
  x.t_m = Eigen::Vector3d(2.5 * t * std::cos(1.1) - 12.0 * std::cos(0.05 * t),
                          2.5 * t * std::sin(1.1) + 30.0 * std::sin(0.05 * t), 1.5 + 0.2 * std::sin(0.6 * t));
  return x;
}

const Eigen::Vector3d kGpsLever(0.3, 0.0, -0.8);
const Eigen::Vector3d kAltLever(0.5, 0.0, 0.1);
const Eigen::Vector3d kTrueBias(0.002, -0.0015, 0.001);  // rad/s

struct Sensors {
  std::mt19937_64 rng{2026};
  std::normal_distribution<double> n{0.0, 1.0};
  Eigen::Vector3d v3(double s) { return Eigen::Vector3d(n(rng), n(rng), n(rng)) * s; }

  se::NodeInput node(int k) {
    se::NodeInput in;
    in.t_ns = 5'000'000'000 + static_cast<std::int64_t>(k) * kFrameDtNs;
    const Se3 x = boat_truth(k);
    if (k > 0) {
      const Se3 rel = boat_truth(k - 1).inverse() * x;
      in.vo.translation_m = rel.t_m + v3(kVoSigmaM);
      in.vo.rotation = (rel.q * se::so3_exp(v3(kVoSigmaRad))).normalized();
      Vector6d s;
      s << Eigen::Vector3d::Constant(1.0 / kVoSigmaM), Eigen::Vector3d::Constant(1.0 / kVoSigmaRad);
      in.vo.sqrt_information = s.asDiagonal();
      in.vo.active = true;
      // dR(b) = dR(b_hat) Exp(J_b (b - b_hat)), J_b = -dt I, b_hat = 0:
      // the gyro integrated without bias correction reads rel Exp(dt b).
      in.gyro.delta_q = (rel.q * se::so3_exp(kFrameDtS * kTrueBias) * se::so3_exp(v3(kGyroSigmaRad))).normalized();
      in.gyro.bias_hat_rad_s.setZero();
      in.gyro.d_rotation_d_bias = -kFrameDtS * Eigen::Matrix3d::Identity();
      in.gyro.sqrt_information = Eigen::Matrix3d::Identity() / kGyroSigmaRad;
      in.gyro.active = true;
    }
    const Eigen::Vector3d g_body = x.q.conjugate() * Eigen::Vector3d(0.0, 0.0, -1.0);
    in.gravity.set_gravity_direction(se::so3_exp(v3(kGravitySigmaRad)) * g_body);
    in.gravity.sqrt_information = Eigen::Matrix2d::Identity() / kGravitySigmaRad;
    in.gravity.active = true;
    if (k % kGpsEvery == 0) {
      in.gps.lever_arm_body_m = kGpsLever;
      in.gps.antenna_position_world_m = x * kGpsLever + v3(kGpsSigmaM);
      in.gps.sqrt_information = Eigen::Matrix3d::Identity() / kGpsSigmaM;
      in.gps.active = true;
    }
    in.altimeter.lever_arm_body_m = kAltLever;
    in.altimeter.water_level_z_m = 0.0;
    in.altimeter.height_above_water_m = (x * kAltLever).z() + kAltSigmaM * n(rng);
    in.altimeter.sqrt_information = 1.0 / kAltSigmaM;
    in.altimeter.active = true;
    return in;
  }
};

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const auto i = static_cast<std::size_t>(std::min<double>(static_cast<double>(v.size() - 1),
                                                           std::floor(p * static_cast<double>(v.size()))));
  return v[i];
}

// ---------------------------------------------------------------------------
// BM_WindowUpdate

void BM_WindowUpdate(benchmark::State& state) {
  se::SlidingWindowConfig config;
  config.window_nodes = kWindowNodes;
  config.start_orientation = boat_truth(0).q;
  se::SlidingWindow window;
  if (rivermap::Status st = window.configure(config); !st) {
    state.SkipWithError(st.message().c_str());
    return;
  }
  Sensors sensors;
  int k = 0;
  for (; k < 2 * kWindowNodes; ++k) {
    auto r = window.add_node(sensors.node(k));
    if (!r) {
      state.SkipWithError(r.status().message().c_str());
      return;
    }
  }
  std::vector<double> update_s;
  update_s.reserve(1u << 16);
  std::int64_t lm_iterations = 0, updates = 0, gated = 0;
  double position_err_sum = 0.0;
  for (auto _ : state) {
    state.PauseTiming();
    const se::NodeInput in = sensors.node(k);
    state.ResumeTiming();
    const auto t0 = std::chrono::steady_clock::now();
    auto r = window.add_node(in);
    const auto t1 = std::chrono::steady_clock::now();
    if (!r) {
      state.SkipWithError(r.status().message().c_str());
      break;
    }
    benchmark::DoNotOptimize(std::as_const(r->final_cost));
    update_s.push_back(std::chrono::duration<double>(t1 - t0).count());
    lm_iterations += r->iterations;
    gated += r->gps_gated ? 1 : 0;
    ++updates;
    state.PauseTiming();
    position_err_sum += (window.newest_position_m() - boat_truth(k).t_m).norm();
    ++k;
    state.ResumeTiming();
  }
  const double n = static_cast<double>(std::max<std::int64_t>(updates, 1));
  state.counters["lm_iters_per_update"] = static_cast<double>(lm_iterations) / n;
  state.counters["p50_ms"] = 1e3 * percentile(update_s, 0.5);
  state.counters["p99_ms"] = 1e3 * percentile(update_s, 0.99);
  state.counters["max_ms"] = update_s.empty() ? 0.0 : 1e3 * *std::max_element(update_s.begin(), update_s.end());
  state.counters["gps_gated"] = static_cast<double>(gated);
  state.counters["newest_pos_err_m"] = position_err_sum / n;
}
BENCHMARK(BM_WindowUpdate)->Unit(benchmark::kMillisecond);

// ---------------------------------------------------------------------------
// A problem description from which both solvers' problems are built.

enum class ManifoldKind { kSe3, kEuclidean3 };

struct VarSpec {
  std::vector<double> initial;  // ambient
  ManifoldKind kind = ManifoldKind::kSe3;
  bool constant = false;
};

struct FactorSpec {
  std::function<std::unique_ptr<se::Factor>()> make;
  std::vector<int> vars;
  Eigen::MatrixXd information;  // residual_dim square
  se::RobustLoss loss;
};

struct ProblemSpec {
  std::string name;
  std::vector<VarSpec> vars;
  std::vector<FactorSpec> factors;
};

[[maybe_unused]] int ambient_of(ManifoldKind k) { return k == ManifoldKind::kSe3 ? se::Se3Manifold::kAmbient : 3; }
[[maybe_unused]] int tangent_of(ManifoldKind k) { return k == ManifoldKind::kSe3 ? se::Se3Manifold::kTangent : 3; }

std::vector<double> pose_params(const Se3& t) {
  const auto p = se::se3_to_params(t);
  return {p.begin(), p.end()};
}

// The window problem (see the header comment).
ProblemSpec make_window_spec() {
  ProblemSpec spec;
  spec.name = "window20";
  Sensors sensors;
  sensors.rng.seed(77);
  constexpr int k0 = 300;  // somewhere along the river
  std::vector<se::NodeInput> in;
  for (int i = 0; i < kWindowNodes; ++i) in.push_back(sensors.node(k0 + i));
  // Initial values: node 0 from the prior's linearization point, then dead
  // reckoning of the noisy VO, each pose perturbed by 0.2 m / 0.02 rad.
  std::mt19937_64 rng(5);
  const Se3 prior_pose = se::se3_plus(boat_truth(k0), se::test::random_delta(rng, 0.5, 0.02));
  Se3 dr = prior_pose;
  std::vector<int> pose(kWindowNodes), bias(kWindowNodes);
  for (int i = 0; i < kWindowNodes; ++i) {
    const auto si = static_cast<std::size_t>(i);
    if (i > 0) dr = dr * Se3{in[si].vo.rotation, in[si].vo.translation_m};
    const Se3 init = i == 0 ? dr : se::se3_plus(dr, se::test::random_delta(rng, 0.2, 0.02));
    pose[si] = static_cast<int>(spec.vars.size());
    spec.vars.push_back({pose_params(init), ManifoldKind::kSe3, false});
    bias[si] = static_cast<int>(spec.vars.size());
    spec.vars.push_back({{0.0, 0.0, 0.0}, ManifoldKind::kEuclidean3, false});
  }
  const auto identity = [](int m) { return Eigen::MatrixXd::Identity(m, m); };
  const se::RobustLoss cauchy3{se::LossKind::kCauchy, 3.0};
  se::PosePriorMeasurement prior;
  prior.t_lin_m = prior_pose.t_m;
  prior.q_lin = prior_pose.q;
  se::Vector9d s;
  s << Eigen::Vector3d::Constant(1.0 / 1.0), Eigen::Vector3d::Constant(1.0 / 0.05),
      Eigen::Vector3d::Constant(1.0 / 0.005);
  prior.sqrt_information = s.asDiagonal();
  prior.active = true;
  spec.factors.push_back({[prior] { return std::make_unique<se::PosePriorFactor>(prior); },
                          {pose[0], bias[0]}, identity(9), {}});
  const double bias_walk_sqrt_info = 1.0 / (1e-4 * std::sqrt(kFrameDtS));
  for (int i = 0; i < kWindowNodes; ++i) {
    const auto si = static_cast<std::size_t>(i);
    const se::NodeInput& n = in[si];
    spec.factors.push_back({[m = n.gravity] { return std::make_unique<se::InclinometerFactor>(m); },
                            {pose[si]}, identity(2), {}});
    if (n.gps.active) {
      spec.factors.push_back({[m = n.gps] { return std::make_unique<se::GpsPositionFactor>(m); },
                              {pose[si]}, identity(3), cauchy3});
    }
    spec.factors.push_back({[m = n.altimeter] { return std::make_unique<se::AltimeterFactor>(m); },
                            {pose[si]}, identity(1), {}});
    if (i + 1 < kWindowNodes) {
      const se::NodeInput& next = in[si + 1];
      spec.factors.push_back({[m = next.vo] { return std::make_unique<se::VoRelativePoseFactor>(m); },
                              {pose[si], pose[si + 1]}, identity(6), cauchy3});
      spec.factors.push_back({[m = next.gyro] { return std::make_unique<se::GyroRotationFactor>(m); },
                              {pose[si], pose[si + 1], bias[si]}, identity(3), {}});
      se::BiasRandomWalkMeasurement bw;
      bw.sqrt_information = Eigen::Matrix3d::Identity() * bias_walk_sqrt_info;
      bw.active = true;
      spec.factors.push_back({[bw] { return std::make_unique<se::BiasRandomWalkFactor>(bw); },
                              {bias[si], bias[si + 1]}, identity(3), {}});
    }
  }
  return spec;
}

// A pose graph as the problem optimize_pose_graph builds (lowest id fixed).
ProblemSpec spec_from_graph(const std::string& name, const se::PoseGraph& g) {
  ProblemSpec spec;
  spec.name = name;
  std::map<int, int> var_of_id;
  int lowest = g.vertices.front().id;
  for (const auto& v : g.vertices) {
    var_of_id[v.id] = static_cast<int>(spec.vars.size());
    spec.vars.push_back({pose_params(v.pose), ManifoldKind::kSe3, false});
    lowest = std::min(lowest, v.id);
  }
  spec.vars[static_cast<std::size_t>(var_of_id[lowest])].constant = true;
  for (const auto& e : g.edges) {
    spec.factors.push_back({[z = e.measurement] { return std::make_unique<se::RelativePoseFactor>(z); },
                            {var_of_id[e.from_id], var_of_id[e.to_id]}, e.information, g.edge_loss});
  }
  return spec;
}

Vector6d noise6(std::mt19937_64& rng, double sm, double sr) { return se::test::random_delta(rng, sm, sr); }

se::Matrix6d info6(double sigma_m, double sigma_rad) {
  se::Matrix6d info = se::Matrix6d::Zero();
  info.diagonal() << Eigen::Vector3d::Constant(1.0 / (sigma_m * sigma_m)),
      Eigen::Vector3d::Constant(1.0 / (sigma_rad * sigma_rad));
  return info;
}

// Edges from a ground truth with noisy measurements; vertices initialized by
// composing the noisy measurements of the `odometry` edges (one per pose
// after the first, in order).
se::PoseGraph graph_from_truth(const std::vector<Se3>& truth, const std::vector<std::pair<int, int>>& odometry,
                               const std::vector<std::pair<int, int>>& closures, double sigma_m, double sigma_rad,
                               std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  se::PoseGraph g;
  const se::Matrix6d info = info6(sigma_m, sigma_rad);
  auto edge = [&](int i, int j) {
    se::PoseGraphEdge e;
    e.from_id = i;
    e.to_id = j;
    const Se3 z = truth[static_cast<std::size_t>(i)].inverse() * truth[static_cast<std::size_t>(j)];
    e.measurement = se::se3_plus(z, noise6(rng, sigma_m, sigma_rad));
    e.information = info;
    g.edges.push_back(e);
  };
  for (const auto& [i, j] : odometry) edge(i, j);
  for (const auto& [i, j] : closures) edge(i, j);
  std::vector<Se3> init(truth.size());
  init[0] = truth[0];
  for (std::size_t k = 0; k < odometry.size(); ++k) {
    const auto& e = g.edges[k];
    init[static_cast<std::size_t>(e.to_id)] = init[static_cast<std::size_t>(e.from_id)] * e.measurement;
  }
  for (std::size_t i = 0; i < truth.size(); ++i) g.vertices.push_back({static_cast<int>(i), init[i]});
  return g;
}

se::PoseGraph make_sphere_graph() {
  constexpr int kRings = 10, kPerRing = 25;
  constexpr double kRadius = 20.0;
  std::vector<Se3> truth;
  for (int r = 0; r < kRings; ++r) {
    const double lat = std::numbers::pi * (r + 1) / (kRings + 1);
    for (int p = 0; p < kPerRing; ++p) {
      const double lon = 2.0 * std::numbers::pi * p / kPerRing;
      const Eigen::Vector3d normal(std::sin(lat) * std::cos(lon), std::sin(lat) * std::sin(lon), std::cos(lat));
      const Eigen::Vector3d east(-std::sin(lon), std::cos(lon), 0.0);
      Eigen::Matrix3d rot;
      rot.col(0) = east;
      rot.col(2) = normal;
      rot.col(1) = normal.cross(east);
      truth.push_back(Se3{Eigen::Quaterniond(rot).normalized(), kRadius * normal});
    }
  }
  std::vector<std::pair<int, int>> odo, loops;
  for (int i = 1; i < kRings * kPerRing; ++i) odo.emplace_back(i - 1, i);
  for (int r = 0; r + 1 < kRings; ++r) {
    for (int p = 0; p < kPerRing; ++p) loops.emplace_back(r * kPerRing + p, (r + 1) * kPerRing + p);
  }
  return graph_from_truth(truth, odo, loops, 0.05, 0.01, 11);
}

se::PoseGraph make_grid_graph() {
  constexpr int kNx = 8, kNy = 8, kNz = 4;
  constexpr double kStep = 2.0;
  // Snake order: x forward / backward per row, rows forward / backward per layer.
  std::vector<std::array<int, 3>> cells;
  for (int z = 0; z < kNz; ++z) {
    for (int yy = 0; yy < kNy; ++yy) {
      const int y = z % 2 == 0 ? yy : kNy - 1 - yy;
      for (int xx = 0; xx < kNx; ++xx) cells.push_back({yy % 2 == 0 ? xx : kNx - 1 - xx, y, z});
    }
  }
  std::map<std::array<int, 3>, int> index;
  std::vector<Se3> truth;
  for (std::size_t i = 0; i < cells.size(); ++i) {
    const auto& c = cells[i];
    index[c] = static_cast<int>(i);
    const double yaw = 0.3 * c[0] - 0.2 * c[1] + 0.5 * c[2];
    truth.push_back(Se3{se::so3_exp(Eigen::Vector3d(0.05 * std::sin(1.0 * i), 0.04 * std::cos(0.7 * i), yaw)),
                        kStep * Eigen::Vector3d(c[0], c[1], c[2])});
  }
  std::vector<std::pair<int, int>> odo, loops;
  for (int i = 1; i < static_cast<int>(cells.size()); ++i) odo.emplace_back(i - 1, i);
  for (std::size_t i = 0; i < cells.size(); ++i) {
    for (int axis = 0; axis < 3; ++axis) {
      auto n = cells[i];
      ++n[static_cast<std::size_t>(axis)];
      const auto it = index.find(n);
      if (it == index.end()) continue;
      const int a = static_cast<int>(i), b = it->second;
      if (std::abs(a - b) == 1) continue;  // already an odometry edge
      loops.emplace_back(std::min(a, b), std::max(a, b));
    }
  }
  return graph_from_truth(truth, odo, loops, 0.05, 0.01, 12);
}

se::PoseGraph make_circle() {
  se::test::SyntheticOptions o;
  o.poses = 200;
  o.radius_m = 30.0;
  o.loop_every = 5;
  o.meas_sigma_m = 0.02;
  o.meas_sigma_rad = 0.005;
  o.info_translation = 1.0 / (o.meas_sigma_m * o.meas_sigma_m);
  o.info_rotation = 1.0 / (o.meas_sigma_rad * o.meas_sigma_rad);
  o.init_sigma_m = 0.3;
  o.init_sigma_rad = 0.1;
  o.seed = 3;
  return se::test::make_circle_graph(o).graph;
}

// ---------------------------------------------------------------------------
// Our problem from a spec.

struct OursProblem {
  se::Problem problem;
  std::vector<se::VariableId> ids;
  std::vector<std::vector<double>> initial;

  void reset() {
    for (std::size_t v = 0; v < ids.size(); ++v) {
      auto dst = problem.mutable_value(ids[v]);
      std::copy(initial[v].begin(), initial[v].end(), dst.begin());
    }
  }
};

bool build_ours(const ProblemSpec& spec, OursProblem& out, std::string& error) {
  auto se3 = std::make_shared<se::Se3Manifold>();
  auto r3 = std::make_shared<se::EuclideanManifold>(3);
  for (const VarSpec& v : spec.vars) {
    std::shared_ptr<const se::Manifold> m = v.kind == ManifoldKind::kSe3 ? std::shared_ptr<const se::Manifold>(se3)
                                                                          : std::shared_ptr<const se::Manifold>(r3);
    auto id = out.problem.add_variable(v.initial, m);
    if (!id) {
      error = id.status().message();
      return false;
    }
    if (v.constant) (void)out.problem.set_constant(*id);
    out.ids.push_back(*id);
    out.initial.push_back(v.initial);
  }
  for (const FactorSpec& f : spec.factors) {
    std::vector<se::VariableId> vars;
    for (int v : f.vars) vars.push_back(out.ids[static_cast<std::size_t>(v)]);
    auto id = out.problem.add_factor(f.make(), vars, f.information, f.loss);
    if (!id) {
      error = id.status().message();
      return false;
    }
  }
  return true;
}

se::LmOptions lm_options() { return se::LmOptions{}; }  // the defaults: see the header comment

#ifdef RIVERMAP_HAVE_CERES
// ---------------------------------------------------------------------------
// Ceres side.
//
// Manifold. Our Jacobians are w.r.t. the LOCAL (tangent) coordinates of the
// retraction x (+) delta. Ceres wants a CostFunction Jacobian J_amb w.r.t.
// the ambient parameters and multiplies it by the Manifold's PlusJacobian
// P = d Plus(x, delta) / d delta at delta = 0 (ambient x tangent) to get the
// tangent Jacobian it actually uses: J_tan = J_amb P. Ceres never uses J_amb
// on its own. So we return the padded J_amb = [J_local | 0] (m x ambient:
// our tangent columns first, zero columns for the remaining ambient
// coordinates) and declare P = [I_t; 0] (ambient x tangent), which gives
// J_amb P = J_local exactly. Plus is our own retraction (Se3Manifold::plus:
// R' = R Exp(dtheta), t' = t + R dt; EuclideanManifold: x + d), so both
// solvers move along the same curves. For the Euclidean blocks P = I and the
// padding is empty. Minus (used by Ceres only for diagnostics, not by the
// solve) is the inverse retraction (se3_minus), and MinusJacobian is [I_t 0]
// to match (MinusJacobian P = I, the consistency Ceres documents).
class CeresManifold final : public ceres::Manifold {
 public:
  explicit CeresManifold(ManifoldKind kind) : kind_(kind), r3_(3) {}
  int AmbientSize() const override { return ambient_of(kind_); }
  int TangentSize() const override { return tangent_of(kind_); }
  bool Plus(const double* x, const double* delta, double* x_plus_delta) const override {
    if (kind_ == ManifoldKind::kSe3) {
      se3_.plus(x, delta, x_plus_delta);
    } else {
      r3_.plus(x, delta, x_plus_delta);
    }
    return true;
  }
  bool PlusJacobian(const double*, double* jacobian) const override {
    const int a = AmbientSize(), t = TangentSize();
    for (int r = 0; r < a; ++r) {
      for (int c = 0; c < t; ++c) jacobian[r * t + c] = r == c ? 1.0 : 0.0;
    }
    return true;
  }
  bool Minus(const double* y, const double* x, double* y_minus_x) const override {
    if (kind_ == ManifoldKind::kSe3) {
      const Vector6d d = se::se3_minus(se::se3_from_params(y), se::se3_from_params(x));
      for (int k = 0; k < 6; ++k) y_minus_x[k] = d[k];
    } else {
      for (int k = 0; k < 3; ++k) y_minus_x[k] = y[k] - x[k];
    }
    return true;
  }
  bool MinusJacobian(const double*, double* jacobian) const override {
    const int a = AmbientSize(), t = TangentSize();
    for (int r = 0; r < t; ++r) {
      for (int c = 0; c < a; ++c) jacobian[r * a + c] = r == c ? 1.0 : 0.0;
    }
    return true;
  }

 private:
  ManifoldKind kind_;
  se::Se3Manifold se3_;
  se::EuclideanManifold r3_;
};

// One of our factors as a Ceres cost function: r_w = L r, J_w = L J_local
// padded to the ambient size, L upper triangular with L^T L = information
// (the same whitening as Problem::add_factor; skipped for identity).
class CeresFactor final : public ceres::CostFunction {
 public:
  static constexpr int kMaxVars = 3;
  CeresFactor(std::unique_ptr<se::Factor> f, std::vector<ManifoldKind> kinds, const Eigen::MatrixXd& information)
      : f_(std::move(f)), kinds_(std::move(kinds)) {
    m_ = f_->residual_dim();
    set_num_residuals(m_);
    for (ManifoldKind k : kinds_) mutable_parameter_block_sizes()->push_back(ambient_of(k));
    if (!information.isIdentity(0.0)) {
      const Eigen::LLT<Eigen::MatrixXd> llt(information);
      sqrt_info_ = llt.matrixU();
      whiten_ = true;
    }
  }
  bool valid() const { return static_cast<int>(kinds_.size()) <= kMaxVars && m_ <= se::kMaxResidualDim; }

  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    const int nv = static_cast<int>(kinds_.size());
    std::array<std::array<double, se::kMaxResidualDim * se::kMaxTangentDim>, kMaxVars> local;
    std::array<double*, se::kMaxFactorVariables> jl{};
    for (int k = 0; k < nv; ++k) {
      const auto ks = static_cast<std::size_t>(k);
      if (jacobians != nullptr && jacobians[k] != nullptr) jl[ks] = local[ks].data();
    }
    std::array<double, se::kMaxResidualDim> r{};
    if (!f_->evaluate(parameters, r.data(), jl.data())) return false;
    using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
    Eigen::Map<Eigen::VectorXd> rw(residuals, m_);
    const Eigen::Map<const Eigen::VectorXd> rr(r.data(), m_);
    if (whiten_) {
      rw.noalias() = sqrt_info_.triangularView<Eigen::Upper>() * rr;
    } else {
      rw = rr;
    }
    for (int k = 0; k < nv; ++k) {
      if (jl[static_cast<std::size_t>(k)] == nullptr) continue;
      const int t = tangent_of(kinds_[static_cast<std::size_t>(k)]);
      const int a = ambient_of(kinds_[static_cast<std::size_t>(k)]);
      Eigen::Map<RowMat> ja(jacobians[k], m_, a);
      const Eigen::Map<const RowMat> jt(jl[static_cast<std::size_t>(k)], m_, t);
      if (whiten_) {
        ja.leftCols(t).noalias() = sqrt_info_.triangularView<Eigen::Upper>() * jt;
      } else {
        ja.leftCols(t) = jt;
      }
      ja.rightCols(a - t).setZero();
    }
    return true;
  }

 private:
  std::unique_ptr<se::Factor> f_;
  std::vector<ManifoldKind> kinds_;
  int m_ = 0;
  bool whiten_ = false;
  Eigen::MatrixXd sqrt_info_;
};

struct CeresSide {
  std::unique_ptr<ceres::Problem> problem;
  std::vector<std::vector<double>> values;   // parameter storage (Ceres points into it)
  std::vector<std::vector<double>> initial;
  CeresManifold se3{ManifoldKind::kSe3};
  CeresManifold r3{ManifoldKind::kEuclidean3};
  std::vector<std::unique_ptr<ceres::LossFunction>> losses;

  void reset() {
    for (std::size_t v = 0; v < values.size(); ++v) std::copy(initial[v].begin(), initial[v].end(), values[v].begin());
  }
};

bool build_ceres(const ProblemSpec& spec, CeresSide& out, std::string& error) {
  ceres::Problem::Options po;
  po.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  po.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  po.cost_function_ownership = ceres::TAKE_OWNERSHIP;
  out.problem = std::make_unique<ceres::Problem>(po);
  out.values.clear();
  for (const VarSpec& v : spec.vars) {
    out.values.push_back(v.initial);
    out.initial.push_back(v.initial);
  }
  for (std::size_t v = 0; v < spec.vars.size(); ++v) {
    CeresManifold* m = spec.vars[v].kind == ManifoldKind::kSe3 ? &out.se3 : &out.r3;
    out.problem->AddParameterBlock(out.values[v].data(), static_cast<int>(out.values[v].size()), m);
    if (spec.vars[v].constant) out.problem->SetParameterBlockConstant(out.values[v].data());
  }
  for (const FactorSpec& f : spec.factors) {
    std::vector<ManifoldKind> kinds;
    std::vector<double*> blocks;
    for (int v : f.vars) {
      kinds.push_back(spec.vars[static_cast<std::size_t>(v)].kind);
      blocks.push_back(out.values[static_cast<std::size_t>(v)].data());
    }
    auto* cost = new CeresFactor(f.make(), kinds, f.information);
    if (!cost->valid()) {
      delete cost;
      error = "factor with too many variables for CeresFactor";
      return false;
    }
    ceres::LossFunction* loss = nullptr;
    switch (f.loss.kind) {
      case se::LossKind::kNone:
        break;
      case se::LossKind::kCauchy:
        out.losses.push_back(std::make_unique<ceres::CauchyLoss>(f.loss.scale));
        loss = out.losses.back().get();
        break;
      case se::LossKind::kHuber:
        // Ours: rho = 2 d sqrt(s) - d^2 beyond d^2; ceres::HuberLoss(a) is the same.
        out.losses.push_back(std::make_unique<ceres::HuberLoss>(f.loss.scale));
        loss = out.losses.back().get();
        break;
    }
    out.problem->AddResidualBlock(cost, loss, blocks);
  }
  return true;
}

ceres::Solver::Options ceres_options() {
  ceres::Solver::Options o;
  o.minimizer_type = ceres::TRUST_REGION;
  o.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  o.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
  o.sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
  o.num_threads = 1;
  o.max_num_iterations = 100;
  o.function_tolerance = 1e-12;
  o.gradient_tolerance = 1e-10;
  o.parameter_tolerance = 1e-14;
  o.logging_type = ceres::SILENT;
  o.minimizer_progress_to_stdout = false;
  return o;
}
#endif  // RIVERMAP_HAVE_CERES

// ---------------------------------------------------------------------------
// Per problem: the spec, the one-off verification and its results.

struct Entry {
  ProblemSpec spec;
  std::string g2o_path;  // pose graphs: the file both solvers read
  bool verified = false;
  bool ok = false;
  std::string error;
  double ours_initial = 0.0, ours_final = 0.0;
  int ours_iterations = 0;
  int ours_factorizations = 0;  // numeric factorizations of our solve (1 warm-up + one per iteration)
  std::string ours_reason;
  double posegraph_final = -1.0;  // optimize_pose_graph (= rivermap posegraph) on the g2o file
  double ceres_initial = 0.0, ceres_final = 0.0;
  int ceres_iterations = 0;
  std::string ceres_reason;
};

std::vector<Entry>& entries() {
  static std::vector<Entry> e;
  return e;
}

double rel_diff(double a, double b) { return std::abs(a - b) / std::max({std::abs(a), std::abs(b), 1e-300}); }

void verify(Entry& e) {
  if (e.verified) return;
  e.verified = true;
  OursProblem ours;
  if (!build_ours(e.spec, ours, e.error)) return;
  if (!ours.problem.evaluate_cost(e.ours_initial)) {
    e.error = "our initial cost not evaluable";
    return;
  }
  se::SparseLm lm;
  auto rep = lm.solve(ours.problem, lm_options());
  if (!rep) {
    e.error = "our solve: " + rep.status().message();
    return;
  }
  e.ours_final = rep->final_cost;
  e.ours_iterations = rep->iterations;
  e.ours_factorizations = rep->factorize_calls;
  e.ours_reason = se::stop_reason_name(rep->reason);
  if (!e.g2o_path.empty()) {
    auto g = se::read_g2o_file(e.g2o_path);
    if (g) {
      auto r = se::optimize_pose_graph(*g, se::LmOptions{});
      if (r) e.posegraph_final = r->report.final_cost;
    }
  }
#ifdef RIVERMAP_HAVE_CERES
  CeresSide ceres_side;
  if (!build_ceres(e.spec, ceres_side, e.error)) return;
  if (!ceres_side.problem->Evaluate(ceres::Problem::EvaluateOptions(), &e.ceres_initial, nullptr, nullptr, nullptr)) {
    e.error = "Ceres initial cost not evaluable";
    return;
  }
  if (rel_diff(e.ours_initial, e.ceres_initial) > 1e-12) {
    char buf[160];
    std::snprintf(buf, sizeof buf, "initial costs differ: ours %.17g, Ceres %.17g", e.ours_initial, e.ceres_initial);
    e.error = buf;
    return;
  }
  ceres::Solver::Options co = ceres_options();
  std::string why;
  if (!co.IsValid(&why)) {
    e.error = "Ceres options: " + why;
    return;
  }
  ceres::Solver::Summary summary;
  ceres::Solve(co, ceres_side.problem.get(), &summary);
  e.ceres_final = summary.final_cost;
  e.ceres_iterations = summary.num_successful_steps + summary.num_unsuccessful_steps;
  e.ceres_reason = ceres::TerminationTypeToString(summary.termination_type);
  if (summary.termination_type != ceres::CONVERGENCE) {
    e.error = "Ceres did not converge: " + summary.message;
    return;
  }
  if (rel_diff(e.ours_final, e.ceres_final) > 1e-6) {
    char buf[160];
    std::snprintf(buf, sizeof buf, "final costs differ: ours %.17g, Ceres %.17g", e.ours_final, e.ceres_final);
    e.error = buf;
    return;
  }
#endif
  e.ok = true;
}

enum class Solver { kOurs, kOursSupernodal, kOursRestart, kCeres };

void BM_Solve(benchmark::State& state, std::size_t index, Solver solver) {
  Entry& e = entries()[index];
  verify(e);
  if (!e.ok) {
    state.SkipWithError(e.error.c_str());
    return;
  }
  int iterations = 0;
  double final_cost = 0.0;
  if (solver != Solver::kCeres) {
    OursProblem ours;
    std::string err;
    if (!build_ours(e.spec, ours, err)) {
      state.SkipWithError(err.c_str());
      return;
    }
    se::LmOptions opt = lm_options();
    if (solver == Solver::kOursSupernodal) opt.linear_solver = se::LinearSolver::kSupernodal;
    se::SparseLm warm;  // ours_restart: prepared once, untimed
    if (solver == Solver::kOursRestart && !warm.prepare(ours.problem, opt)) {
      state.SkipWithError("prepare failed");
      return;
    }
    for (auto _ : state) {
      ours.reset();
      if (solver != Solver::kOursRestart) {
        se::SparseLm lm;
        auto rep = lm.solve(ours.problem, opt);
        if (!rep) {
          state.SkipWithError(rep.status().message().c_str());
          break;
        }
        iterations = rep->iterations;
        final_cost = rep->final_cost;
      } else {
        if (!warm.restart(opt)) {
          state.SkipWithError("restart failed");
          break;
        }
        while (warm.step()) {
        }
        iterations = warm.iterations();
        final_cost = warm.cost();
      }
      benchmark::DoNotOptimize(std::as_const(final_cost));
    }
  } else {
#ifdef RIVERMAP_HAVE_CERES
    CeresSide c;
    std::string err;
    if (!build_ceres(e.spec, c, err)) {
      state.SkipWithError(err.c_str());
      return;
    }
    const ceres::Solver::Options co = ceres_options();
    ceres::Solver::Summary summary;
    for (auto _ : state) {
      c.reset();
      ceres::Solve(co, c.problem.get(), &summary);
      final_cost = summary.final_cost;
      iterations = summary.num_successful_steps + summary.num_unsuccessful_steps;
      benchmark::DoNotOptimize(std::as_const(final_cost));
      if (rel_diff(final_cost, e.ceres_final) > 1e-6) {
        std::fprintf(stderr, "%s: Ceres final cost %.17g in a timed solve (verified %.17g), %s\n", e.spec.name.c_str(),
                     final_cost, e.ceres_final, summary.BriefReport().c_str());
      }
    }
#endif
  }
  state.counters["solver_iterations"] = iterations;
  state.counters["final_cost"] = final_cost;
  state.counters["factors"] = static_cast<double>(e.spec.factors.size());
  state.counters["variables"] = static_cast<double>(e.spec.vars.size());
}

// Captures the per-run CPU / real times for the summary table: the "median"
// aggregate when repetitions are run (also with
// --benchmark_report_aggregates_only), else the median of the runs.
class SummaryReporter final : public benchmark::ConsoleReporter {
 public:
  void ReportRuns(const std::vector<Run>& runs) override {
    benchmark::ConsoleReporter::ReportRuns(runs);
    for (const Run& r : runs) {
      if (r.error_occurred) continue;
      const std::string& name = r.run_name.function_name;
      // GetAdjusted*Time(): per iteration, in the benchmark's unit (ms here).
      const double to_s = 1.0 / benchmark::GetTimeUnitMultiplier(r.time_unit);
      if (r.run_type == Run::RT_Aggregate && r.aggregate_name == "median") {
        agg_cpu_[name] = r.GetAdjustedCPUTime() * to_s;
        agg_real_[name] = r.GetAdjustedRealTime() * to_s;
      } else if (r.run_type == Run::RT_Iteration && r.iterations > 0) {
        cpu_[name].push_back(r.GetAdjustedCPUTime() * to_s);
        real_[name].push_back(r.GetAdjustedRealTime() * to_s);
      }
    }
  }
  // Median seconds per iteration, or -1 when the benchmark did not run.
  double cpu(const std::string& name) const { return pick(agg_cpu_, cpu_, name); }
  double real(const std::string& name) const { return pick(agg_real_, real_, name); }

 private:
  static double pick(const std::map<std::string, double>& agg, const std::map<std::string, std::vector<double>>& m,
                     const std::string& name) {
    if (const auto a = agg.find(name); a != agg.end()) return a->second;
    const auto it = m.find(name);
    if (it == m.end() || it->second.empty()) return -1.0;
    std::vector<double> v = it->second;
    std::sort(v.begin(), v.end());
    const std::size_t n = v.size();
    return n % 2 == 1 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
  }
  std::map<std::string, double> agg_cpu_, agg_real_;
  std::map<std::string, std::vector<double>> cpu_, real_;
};

std::string fmt_ms(double s) {
  if (s < 0) return "-";
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3f", 1e3 * s);
  return buf;
}

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;

  // The problems. Pose graphs go through a g2o file (written, read back).
  const char* dir_env = std::getenv("RIVERMAP_BENCH_G2O_DIR");
  const std::filesystem::path dir =
      dir_env != nullptr && *dir_env != '\0' ? std::filesystem::path(dir_env)
                                            : std::filesystem::temp_directory_path() / "rivermap_bench_g2o";
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  {
    Entry e;
    e.spec = make_window_spec();
    entries().push_back(std::move(e));
  }
  const std::vector<std::pair<std::string, se::PoseGraph>> graphs = {
      {"circle200", make_circle()}, {"sphere250", make_sphere_graph()}, {"grid256", make_grid_graph()}};
  for (const auto& [name, g] : graphs) {
    const std::string path = (dir / (name + ".g2o")).string();
    if (rivermap::Status st = se::write_g2o_file(path, g); !st) {
      std::fprintf(stderr, "cannot write %s: %s\n", path.c_str(), st.message().c_str());
      return 1;
    }
    auto back = se::read_g2o_file(path);
    if (!back) {
      std::fprintf(stderr, "cannot read %s back: %s\n", path.c_str(), back.status().message().c_str());
      return 1;
    }
    Entry e;
    e.spec = spec_from_graph(name, *back);
    e.g2o_path = path;
    entries().push_back(std::move(e));
  }

  std::vector<std::pair<Solver, std::string>> solvers = {
      {Solver::kOurs, "ours"}, {Solver::kOursSupernodal, "ours_supernodal"}, {Solver::kOursRestart, "ours_restart"}};
#ifdef RIVERMAP_HAVE_CERES
  solvers.emplace_back(Solver::kCeres, "ceres");
#endif
  for (std::size_t i = 0; i < entries().size(); ++i) {
    for (const auto& [s, sname] : solvers) {
      const std::string name = "BM_Solve/" + sname + "/" + entries()[i].spec.name;
      benchmark::RegisterBenchmark(name.c_str(), [i, s = s](benchmark::State& st) { BM_Solve(st, i, s); })
          ->Unit(benchmark::kMillisecond);
    }
  }

  SummaryReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();

  std::printf("\nSummary: median over the repetitions of the time per solve, CPU time (real time in brackets).\n"
              "ratio = Ceres time / our default (simplicial) solve; the issue asks for >= 3.\n");
  std::printf("%-10s %5s %6s | %-18s %-18s %-18s %-18s | %-13s | %-24s %-24s %-9s | %s\n", "problem", "vars",
              "factrs", "ours ms", "ours_supernodal ms", "ours_restart ms", "ceres ms", "ratio", "ours final cost",
              "ceres final cost", "rel diff", "iterations ours/ceres (our factorizations), stop");
  const auto cell = [&](const std::string& name) {
    return fmt_ms(reporter.cpu(name)) + " (" + fmt_ms(reporter.real(name)) + ")";
  };
  for (const Entry& e : entries()) {
    if (!e.verified) continue;
    const std::string n = e.spec.name;
    const double oc = reporter.cpu("BM_Solve/ours/" + n), orr = reporter.real("BM_Solve/ours/" + n);
    const double cc = reporter.cpu("BM_Solve/ceres/" + n), cr = reporter.real("BM_Solve/ceres/" + n);
    char ratio[32] = "-";
    if (oc > 0 && cc > 0) std::snprintf(ratio, sizeof ratio, "%.2f (%.2f)", cc / oc, cr / orr);
    const bool have_ceres = !e.ceres_reason.empty();  // Ceres solved it (built with Ceres, verified)
    char ceres_cost[40] = "n/a", diff[24] = "n/a";
    if (have_ceres) {
      std::snprintf(ceres_cost, sizeof ceres_cost, "%.17g", e.ceres_final);
      std::snprintf(diff, sizeof diff, "%.2e", rel_diff(e.ours_final, e.ceres_final));
    }
    std::printf("%-10s %5zu %6zu | %-18s %-18s %-18s %-18s | %-13s | %-24.17g %-24s %-9s | %d/%d (%d), %s/%s%s%s\n",
                n.c_str(), e.spec.vars.size(), e.spec.factors.size(), cell("BM_Solve/ours/" + n).c_str(),
                cell("BM_Solve/ours_supernodal/" + n).c_str(), cell("BM_Solve/ours_restart/" + n).c_str(),
                cell("BM_Solve/ceres/" + n).c_str(), ratio, e.ours_final, ceres_cost, diff, e.ours_iterations,
                e.ceres_iterations, e.ours_factorizations, e.ours_reason.c_str(),
                have_ceres ? e.ceres_reason.c_str() : "n/a", e.ok ? "" : ", FAILED: ", e.ok ? "" : e.error.c_str());
    if (!e.g2o_path.empty()) {
      std::printf("           g2o %s: initial cost %.17g, optimize_pose_graph (rivermap posegraph) final %.17g\n",
                  e.g2o_path.c_str(), e.ours_initial, e.posegraph_final);
    }
  }
  return 0;
}
