// Sliding-window estimator: known answers on a synthetic trajectory (exact
// measurements give the truth back), the marginalization against a batch
// solve of the whole trajectory (the Schur prior is exact at the optimum),
// the GPS innovation gate on a 50 m jump, covariance growth through a VO
// outage, the re-anchoring after a gate lock-out, bad input, and no heap
// allocation per node.
#include "modules/state_estimator/sliding_window.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "modules/state_estimator/pose_graph.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::state_estimator {
namespace {

constexpr double kFrameDtS = 1.0 / 15.0;  // camera rate
constexpr std::int64_t kFrameDtNs = 66'666'667;
constexpr double kVoSigmaM = 0.02;
constexpr double kVoSigmaRad = 0.002;
constexpr double kGyroSigmaRad = 0.001;
constexpr double kGravitySigmaRad = 0.01;
constexpr double kGpsSigmaM = 2.5;
constexpr double kAltSigmaM = 0.05;
constexpr int kGpsEvery = 5;  // nodes

// A meandering climb along the river: 3 m/s, yaw following the course,
// small roll and pitch.
Se3 truth(int k) {
  const double t = k * kFrameDtS;
  const double yaw = 0.3 + 0.2 * std::sin(0.3 * t);
  const double roll = 0.05 * std::sin(0.7 * t);
  const double pitch = 0.04 * std::cos(0.5 * t);
  Se3 x;
  x.q = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) * Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
        Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX());
  x.t_m = Eigen::Vector3d(3.0 * t + 100.0, 20.0 * std::sin(0.1 * t) - 50.0, 4.0 + 0.5 * std::sin(0.4 * t));
  return x;
}

struct Noise {
  double vo = 0.0;   // fraction of the sigmas applied
  double gps = 0.0;
  std::mt19937 rng{7};
  std::normal_distribution<double> n{0.0, 1.0};
  Eigen::Vector3d v3(double s) { return Eigen::Vector3d(n(rng), n(rng), n(rng)) * s; }
};

const Eigen::Vector3d kLever(0.1, 0.0, -0.2);

NodeInput make_input(int k, Noise& noise, bool vo = true, bool gps = true) {
  NodeInput in;
  in.t_ns = 1'000'000'000 + k * kFrameDtNs;
  const Se3 x = truth(k);
  if (k > 0) {
    const Se3 rel = truth(k - 1).inverse() * x;
    if (vo) {
      in.vo.translation_m = rel.t_m + noise.v3(kVoSigmaM * noise.vo);
      in.vo.rotation = (rel.q * so3_exp(noise.v3(kVoSigmaRad * noise.vo))).normalized();
      Vector6d s;
      s << 1 / kVoSigmaM, 1 / kVoSigmaM, 1 / kVoSigmaM, 1 / kVoSigmaRad, 1 / kVoSigmaRad, 1 / kVoSigmaRad;
      in.vo.sqrt_information = s.asDiagonal();
      in.vo.active = true;
    }
    in.gyro.delta_q = rel.q;
    in.gyro.d_rotation_d_bias = -kFrameDtS * Eigen::Matrix3d::Identity();
    in.gyro.sqrt_information = Eigen::Matrix3d::Identity() / kGyroSigmaRad;
    in.gyro.active = true;
  }
  EXPECT_TRUE(in.gravity.set_gravity_direction(x.q.conjugate() * Eigen::Vector3d(0, 0, -1)));
  in.gravity.sqrt_information = Eigen::Matrix2d::Identity() / kGravitySigmaRad;
  in.gravity.active = true;
  if (gps && k % kGpsEvery == 0) {
    in.gps.lever_arm_body_m = kLever;
    in.gps.antenna_position_world_m = x * kLever + noise.v3(kGpsSigmaM * noise.gps);
    in.gps.sqrt_information = Eigen::Matrix3d::Identity() / kGpsSigmaM;
    in.gps.active = true;
  }
  in.altimeter.height_above_water_m = x.t_m.z();
  in.altimeter.water_level_z_m = 0.0;
  in.altimeter.sqrt_information = 1.0 / kAltSigmaM;
  in.altimeter.active = true;
  return in;
}

SlidingWindowConfig config_for(int nodes) {
  SlidingWindowConfig c;
  c.window_nodes = nodes;
  c.start_orientation = truth(0).q;
  c.lm.max_iterations = 20;
  return c;
}

double position_error(const SlidingWindow& w, int k) { return (w.newest_position_m() - truth(k).t_m).norm(); }
double rotation_error(const SlidingWindow& w, int k) {
  return so3_log(truth(k).q.conjugate() * w.newest_orientation()).norm();
}

TEST(SlidingWindow, ExactMeasurementsGiveTheTrajectoryBack) {
  SlidingWindow w;
  ASSERT_TRUE(w.configure(config_for(10)).is_ok());
  Noise noise;
  int marginalized = 0;
  for (int k = 0; k < 60; ++k) {
    auto r = w.add_node(make_input(k, noise));
    ASSERT_TRUE(r.is_ok()) << r.status().message();
    marginalized += r->marginalized ? 1 : 0;
    EXPECT_TRUE(r->covariance_ok) << k;
    EXPECT_EQ(r->vo_downweighted, 0);
    EXPECT_FALSE(r->gps_gated) << k;
    EXPECT_LT(position_error(w, k), 1e-6) << k;
    EXPECT_LT(rotation_error(w, k), 1e-8) << k;
    EXPECT_LT(w.newest_bias_rad_s().norm(), 1e-8) << k;
  }
  EXPECT_EQ(w.size(), 10);
  EXPECT_EQ(marginalized, 50);
  EXPECT_TRUE(w.anchored());
  // Every node of the window, not only the newest.
  for (int i = 0; i < w.size(); ++i) EXPECT_LT((w.node_position_m(i) - truth(50 + i).t_m).norm(), 1e-6) << i;
}

// At the optimum, marginalizing the oldest node by the Schur complement
// keeps exactly the information the batch problem has: the newest node's
// covariance from a 5-node window equals that of the whole 40-node batch.
TEST(SlidingWindow, MarginalizationKeepsTheBatchCovariance) {
  constexpr int kNodes = 40;
  SlidingWindow window;
  SlidingWindow batch;
  ASSERT_TRUE(window.configure(config_for(5)).is_ok());
  ASSERT_TRUE(batch.configure(config_for(kNodes)).is_ok());
  Noise n1;
  Noise n2;
  for (int k = 0; k < kNodes; ++k) {
    ASSERT_TRUE(window.add_node(make_input(k, n1)).is_ok());
    ASSERT_TRUE(batch.add_node(make_input(k, n2)).is_ok());
  }
  const Matrix6d& a = window.newest_covariance();
  const Matrix6d& b = batch.newest_covariance();
  EXPECT_LT((a - b).norm() / b.norm(), 1e-6) << "window\n" << a << "\nbatch\n" << b;
  // Dropping instead of marginalizing would lose the older GPS fixes: the
  // covariance would be larger. It is not the start prior's either.
  EXPECT_LT(a(0, 0), 4.0 * kGpsSigmaM * kGpsSigmaM);
}

TEST(SlidingWindow, AFiftyMetreGpsJumpIsGatedAndTheEstimateHolds) {
  SlidingWindow w;
  ASSERT_TRUE(w.configure(config_for(20)).is_ok());
  Noise noise;
  noise.vo = 1.0;
  noise.gps = 1.0;
  int gated = 0;
  int gated_at_jump = 0;
  double worst_m = 0.0;
  for (int k = 0; k < 300; ++k) {
    NodeInput in = make_input(k, noise);
    const bool jump = k >= 150 && k < 160 && in.gps.active;
    if (jump) in.gps.antenna_position_world_m += Eigen::Vector3d(50.0, 0.0, 0.0);
    auto r = w.add_node(in);
    ASSERT_TRUE(r.is_ok()) << r.status().message();
    gated += r->gps_gated ? 1 : 0;
    gated_at_jump += (jump && r->gps_gated) ? 1 : 0;
    if (k >= 100) worst_m = std::max(worst_m, position_error(w, k));
  }
  EXPECT_EQ(gated_at_jump, 2);  // both jumped fixes in 150..159 (every 5th node)
  EXPECT_EQ(gated, 2);          // and no honest fix
  EXPECT_LT(worst_m, 3.0);
  std::printf("worst position error after 100 nodes: %.3f m, gated fixes %d\n", worst_m, gated);
}

TEST(SlidingWindow, AVoOutageGrowsTheCovarianceAndTheGyroCarriesTheAttitude) {
  // A well-known start yaw, so that the position variance grows by the
  // edges' translation noise, not by yaw uncertainty times distance.
  SlidingWindowConfig c = config_for(10);
  c.start_yaw_sigma_rad = 1e-3;
  SlidingWindow w;
  ASSERT_TRUE(w.configure(c).is_ok());
  Noise noise;
  // GPS anchors the first 30 nodes, then VO and GPS are both lost.
  for (int k = 0; k < 30; ++k) ASSERT_TRUE(w.add_node(make_input(k, noise, true, true)).is_ok());
  const double outage_var_m2 = 3.0 * std::pow(c.outage_speed_sigma_m_s * kFrameDtS, 2);  // per edge, trace
  double last_var = w.newest_covariance().topLeftCorner<3, 3>().trace();
  // Compare displacements (the anchor's own error is the GPS noise).
  const Eigen::Vector3d start_est = w.newest_position_m();
  const Eigen::Vector3d start_truth = truth(29).t_m;
  for (int k = 30; k < 45; ++k) {
    auto r = w.add_node(make_input(k, noise, false, false));
    ASSERT_TRUE(r.is_ok());
    EXPECT_TRUE(r->vo_predicted);
    EXPECT_TRUE(r->covariance_ok);
    const double var = w.newest_covariance().topLeftCorner<3, 3>().trace();
    // Each predicted edge adds about its own variance (the altimeter holds z).
    EXPECT_GT(var - last_var, 0.5 * outage_var_m2) << k;
    EXPECT_LT(var - last_var, 1.5 * outage_var_m2) << k;
    last_var = var;
    // Exact gyro and gravity; the constant-velocity edge pulls a little.
    EXPECT_LT(rotation_error(w, k), 2e-3) << k;
    // The prediction at the last velocity: on this smooth path, within a
    // few centimetres per frame of outage.
    const Eigen::Vector3d moved_est = w.newest_position_m() - start_est;
    EXPECT_LT((moved_est - (truth(k).t_m - start_truth)).norm(), 0.05 * (k - 29)) << k;
  }
  // VO back: the growth per frame drops to the VO's.
  auto back = w.add_node(make_input(45, noise, true, false));
  ASSERT_TRUE(back.is_ok());
  EXPECT_FALSE(back->vo_predicted);
  const double var_back = w.newest_covariance().topLeftCorner<3, 3>().trace();
  EXPECT_LT(var_back - last_var, 0.2 * outage_var_m2);
}

// VO and GPS are lost together at node kOut while the vehicle slows from
// 3 m/s to 0.9 m/s along the same path; the window goes on at the old
// velocity (the constant-velocity edge). When the fixes come back the
// estimate is 48.6 m off (measured) with a covariance of a few metres, so
// each fix fails the gate. Returns the error at the last node, the worst
// error over the last kTail nodes and the number of gated and re-anchoring
// fixes.
struct LockOut {
  double final_m = 0.0, tail_worst_m = 0.0;
  int gated = 0, relocked = 0;
};
LockOut gps_lock_out(int relock_fixes) {
  constexpr int kOut = 60, kBack = 300, kEnd = 450, kTail = 60;
  constexpr double kSlowFraction = 0.3;
  SlidingWindowConfig c = config_for(20);
  c.gps_relock_fixes = relock_fixes;
  SlidingWindow w;
  EXPECT_TRUE(w.configure(c).is_ok());
  Noise noise;
  noise.vo = 1.0;
  noise.gps = 1.0;
  const auto slowed = [&](int k) {
    return k < kOut ? truth(k).t_m : Eigen::Vector3d(truth(kOut).t_m + kSlowFraction * (truth(k).t_m - truth(kOut).t_m));
  };
  LockOut out;
  for (int k = 0; k < kEnd; ++k) {
    const bool lost = k >= kOut;
    NodeInput in = make_input(k, noise, !lost, !lost || k >= kBack);
    if (in.gps.active) {
      in.gps.antenna_position_world_m += slowed(k) - truth(k).t_m;
    }
    in.altimeter.height_above_water_m = slowed(k).z();
    auto r = w.add_node(in);
    EXPECT_TRUE(r.is_ok()) << k;
    if (!r) return out;
    out.gated += r->gps_gated ? 1 : 0;
    out.relocked += r->gps_relocked ? 1 : 0;
    const double err_m = (w.newest_position_m() - slowed(k)).norm();
    if (k >= kEnd - kTail) out.tail_worst_m = std::max(out.tail_worst_m, err_m);
    out.final_m = err_m;
  }
  return out;
}

TEST(SlidingWindow, AGateLockOutIsEndedByReAnchoringOnTheFixes) {
  const LockOut never = gps_lock_out(0);
  const LockOut relock = gps_lock_out(SlidingWindowConfig{}.gps_relock_fixes);
  std::printf("after the outage: without re-anchoring final %.2f m, %d fixes gated; with it final %.2f m, worst of "
              "the last 4 s %.2f m, %d gated, %d re-anchored\n",
              never.final_m, never.gated, relock.final_m, relock.tail_worst_m, relock.gated, relock.relocked);
  // The fault: every one of the 30 fixes after the outage is gated and the
  // error keeps growing (2.1 m/s for 26 s).
  EXPECT_EQ(never.gated, 30);
  EXPECT_GT(never.final_m, 40.0);
  // Re-anchored on the sixth gated fix (the fifth spans only 1.33 s), then
  // the fixes are used again. The window still carries the old velocity in
  // its constant-velocity edges, which the fixes wear down slowly (when
  // measured: 5.78 m at the end, 7.69 m at worst over the last 4 s): so
  // within 3 sigma of the GPS at the end and 4 sigma over the last 4 s.
  EXPECT_GE(relock.relocked, 1);
  EXPECT_LT(relock.final_m, 3.0 * kGpsSigmaM);
  EXPECT_LT(relock.tail_worst_m, 4.0 * kGpsSigmaM);
}

// A gyro with a constant bias (the simulator's 0.2 deg/s class) and noisy
// VO: the window estimates the bias and the attitude does not drift with it.
TEST(SlidingWindow, AGyroBiasIsEstimatedAndTheHeadingDoesNotDrift) {
  const Eigen::Vector3d bias_rad_s(0.002, -0.001, 0.0035);
  SlidingWindowConfig c = config_for(20);
  c.start_bias_sigma_rad_s = 0.005;
  SlidingWindow w;
  ASSERT_TRUE(w.configure(c).is_ok());
  Noise noise;
  noise.vo = 0.1;  // 2 mm / 0.2 mrad per frame: the simulator's VO class
  double worst_rad = 0.0;
  for (int k = 0; k < 900; ++k) {  // 60 s
    NodeInput in = make_input(k, noise, true, false);
    if (in.gyro.active) {
      // Measured rate = true + bias: dR_meas = dR_true Exp(bias dt) (constant rates).
      in.gyro.delta_q = (in.gyro.delta_q * so3_exp(bias_rad_s * kFrameDtS)).normalized();
    }
    ASSERT_TRUE(w.add_node(in).is_ok());
    if (k >= 300) worst_rad = std::max(worst_rad, rotation_error(w, k));
  }
  std::printf("bias estimate %.5f %.5f %.5f (true %.5f %.5f %.5f), worst attitude error after 20 s %.4f rad\n",
              w.newest_bias_rad_s().x(), w.newest_bias_rad_s().y(), w.newest_bias_rad_s().z(), bias_rad_s.x(),
              bias_rad_s.y(), bias_rad_s.z(), worst_rad);
  EXPECT_LT((w.newest_bias_rad_s() - bias_rad_s).norm(), 5e-4);
  // Holding the unobserved heading (no GPS here) freezes the heading error
  // the bias made before it was estimated: 0.012-0.030 rad over seeds 1-6,
  // against 0.004-0.017 with the heading left free (where the window turns
  // away on real VO + gyro: WithoutGpsTheUnobservedHeadingIsHeld).
  EXPECT_LT(worst_rad, 0.035);
}

// Without GPS the heading is a gauge: every factor but the weak start prior
// is invariant under a rotation about the vertical. With VO and gyro that
// disagree by their noise (and many LM iterations), the window used to turn
// away (0.87 rad in 45 s on the simulator); held, it keeps the heading of
// the relative edges (see "Gauge" in sliding_window.hpp).
double heading_drift_without_gps(bool hold) {
  SlidingWindowConfig c = config_for(20);
  c.start_yaw_sigma_rad = 3.2;  // the module's default: the heading is left to GPS
  c.lm.max_iterations = 50;
  c.hold_gauge_without_gps = hold;
  SlidingWindow w;
  EXPECT_TRUE(w.configure(c).is_ok());
  Noise noise;
  noise.vo = 0.5;
  std::normal_distribution<double> n01(0.0, 1.0);
  double worst_rad = 0.0;
  for (int k = 0; k < 600; ++k) {  // 40 s
    NodeInput in = make_input(k, noise, true, false);
    in.altimeter.active = false;
    if (in.gyro.active) {
      const Eigen::Vector3d e(n01(noise.rng), n01(noise.rng), n01(noise.rng));
      in.gyro.delta_q = (in.gyro.delta_q * so3_exp(e * (0.5 * kGyroSigmaRad))).normalized();
    }
    const Result<WindowUpdateReport> r = w.add_node(in);
    EXPECT_TRUE(r.is_ok());
    if (!r) return INFINITY;
    if (hold && k > 0) {
      EXPECT_TRUE(r->gauge_held);
    }
    const Eigen::Vector3d x_est = w.newest_orientation() * Eigen::Vector3d::UnitX();
    const Eigen::Vector3d x_true = truth(k).q * Eigen::Vector3d::UnitX();
    const double d = std::remainder(std::atan2(x_est.y(), x_est.x()) - std::atan2(x_true.y(), x_true.x()), 2.0 * M_PI);
    worst_rad = std::max(worst_rad, std::abs(d));
  }
  return worst_rad;
}

TEST(SlidingWindow, WithoutGpsTheUnobservedHeadingIsHeld) {
  const double held_rad = heading_drift_without_gps(true);
  const double free_rad = heading_drift_without_gps(false);
  std::printf("worst heading error over 40 s without GPS: held %.4f rad, free %.4f rad\n", held_rad, free_rad);
  // VO (0.5 of 2 mrad) and gyro (0.5 of 1 mrad) per frame: a chain of 600
  // edges random-walks by ~0.45 mrad * sqrt(600) = 0.011 rad (1 sigma); the
  // free window turned by 0.55 rad.
  EXPECT_LT(held_rad, 0.04);
  EXPECT_GT(free_rad, 4.0 * held_rad);  // the fault the hold removes is still there without it
}

TEST(SlidingWindow, BadInputIsRefusedAndLeavesTheWindowAsItWas) {
  SlidingWindow w;
  SlidingWindowConfig bad = config_for(1);
  const Status st = w.configure(bad);
  EXPECT_FALSE(st.is_ok());
  EXPECT_NE(st.message().find("window_nodes"), std::string::npos);
  ASSERT_TRUE(w.configure(config_for(5)).is_ok());
  Noise noise;
  for (int k = 0; k < 8; ++k) ASSERT_TRUE(w.add_node(make_input(k, noise)).is_ok());
  const Eigen::Vector3d before = w.newest_position_m();
  // Out of order, repeated time.
  NodeInput old = make_input(7, noise);
  EXPECT_FALSE(w.add_node(old).is_ok());
  old.t_ns -= kFrameDtNs;
  EXPECT_FALSE(w.add_node(old).is_ok());
  // NaN in an active measurement.
  NodeInput nan = make_input(8, noise);
  nan.vo.translation_m.x() = std::nan("");
  EXPECT_FALSE(w.add_node(nan).is_ok());
  NodeInput inf = make_input(8, noise);
  inf.gps.active = true;
  inf.gps.antenna_position_world_m.y() = INFINITY;
  EXPECT_FALSE(w.add_node(inf).is_ok());
  EXPECT_EQ(w.size(), 5);
  EXPECT_EQ((w.newest_position_m() - before).norm(), 0.0);
  // And it carries on.
  ASSERT_TRUE(w.add_node(make_input(8, noise)).is_ok());
  EXPECT_LT(position_error(w, 8), 1e-6);
}

TEST(SlidingWindow, AddingANodeDoesNotAllocate) {
  SlidingWindow w;
  ASSERT_TRUE(w.configure(config_for(20)).is_ok());
  Noise noise;
  noise.vo = 1.0;
  noise.gps = 1.0;
  std::vector<NodeInput> inputs;
  for (int k = 0; k < 60; ++k) inputs.push_back(make_input(k, noise));
  std::uint64_t allocations = 0;
  int ok = 0;
  {
    rivermap::test::AllocationScope scope;
    for (const NodeInput& in : inputs) ok += w.add_node(in).is_ok() ? 1 : 0;
    allocations = scope.allocations();
  }
  EXPECT_EQ(ok, 60);
  EXPECT_EQ(allocations, 0u);
}

}  // namespace
}  // namespace rivermap::state_estimator
