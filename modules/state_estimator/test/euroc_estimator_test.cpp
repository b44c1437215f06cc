// The state estimator on the real EuRoC V1_01 excerpt
// (../shared/data/euroc_v101_micro: 95 stereo pairs, IMU at 200 Hz, 4.7 s,
// the MAV standing on the ground; no GPS, no altimeter). The excerpt is
// imported with the import library into a temporary MCAP (as `rivermap
// import euroc` does) and replayed through StereoVo + StateEstimator in the
// deterministic scheduler (as `rivermap run` does); rt/estimation/pose is
// compared with the excerpt's ground truth (body = IMU frame, x up; world =
// Vicon, z up).
//
// Measured, printed, and bounded:
// - the gravity direction of the first node (VO + IMU): g_est = R^T (0,0,-1)
//   with R = world <- body of the first published pose, against the ground
//   truth's g_gt = R_gt^T (0,0,-1) at its first pose (the excerpt's ground
//   truth starts 1.0 s after the first node; also printed: the first node
//   inside the ground truth's span, R_gt slerped at its time). The
//   angle between them, and its components about the two body axes
//   orthogonal to gravity: theta = angle * unit(g_gt x g_est) (the rotation
//   taking g_gt to g_est, in body, orthogonal to g_gt), roll = theta . f
//   about the forward axis f (body +z, the optical axis, projected onto the
//   plane orthogonal to g_gt), pitch = theta . l about l = g_gt x f (lateral).
//   Both are free of the yaw, which nothing observes here.
// - ATE and drift of the positions, VO only (use_imu false) and VO + IMU:
//   every estimate is mapped into the ground truth's world by the one SE(3)
//   that puts the first estimated pose on the ground truth's (first-pose
//   alignment); ATE = RMS |p - p_gt(t)| over the estimates inside the ground
//   truth's span; drift = |p_last - p_gt(t_last)| / (t_last - t_first).
// Skips, with a message, when the excerpt is absent.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <unistd.h>

#include <Eigen/Geometry>

#include "modules/state_estimator/state_estimator.hpp"
#include "modules/stereo_vo/stereo_vo.hpp"
#include "platform/record/recording.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tools/import/euroc.hpp"

namespace rivermap::modules {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kRadToDeg = 180.0 / kPi;

// Bounds (measured on this excerpt, see docs/benchmarks.md):
// - The accelerometer's mean specific force itself disagrees with the ground
//   truth's vertical by 2.71 deg (euroc.hpp, GravityCheck: the Vicon
//   attitude's own error / the IMU's mounting); the first node takes one
//   accelerometer sample (noise ~0.1 deg). Measured: 2.7 deg. 4 deg leaves
//   1.3 deg for noise, and fails on a sign or axis error (>= 90 deg) and
//   on a start that ignores the accelerometer (the FRD level start, body z
//   down, is 68 deg off here).
constexpr double kMaxGravityAngleDeg = 4.0;
// - The MAV moves 3.2 mm at most over the excerpt; the VO alone: ATE 5.44 mm,
//   drift 2.18 mm/s, budget ATE <= 10 mm (docs/benchmarks.md). Measured here
//   (first-pose aligned over the ground truth's 3.65 s): ATE 5.5-5.7 mm, drift
//   2.7 mm/s for both variants (the IMU gives the estimator no accelerometer
//   integration, so no position help). Bounds: the VO's 10 mm ATE budget and
//   5 mm/s (about twice the measured drift).
constexpr double kMaxDriftMmS = 5.0;
constexpr double kMaxAteMm = 10.0;

std::string data_dir() {
  const char* e = std::getenv("RIVERMAP_EUROC_DIR");
  return std::string(e != nullptr && *e != '\0' ? e : RIVERMAP_EUROC_EXCERPT_DEFAULT);
}

struct Pose {
  TimeNs t_ns = 0;
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();  // world <- body
};

class PoseSink final : public runtime::OutputSink {
 public:
  void on_output(const msgs::TopicInfo& topic, const void* msg, std::span<const std::byte>) override {
    if (topic.id != msgs::TopicId::pose) return;
    const auto& m = *static_cast<const msg::PoseEstimate*>(msg);
    Pose p;
    p.t_ns = m.timestamp_sample();
    p.p = Eigen::Vector3d(m.position_m()[0], m.position_m()[1], m.position_m()[2]);
    p.q = Eigen::Quaterniond(m.orientation_q()[0], m.orientation_q()[1], m.orientation_q()[2], m.orientation_q()[3])
              .normalized();
    poses.push_back(p);
  }
  std::vector<Pose> poses;
};

// Ground truth in mission time (t_mission = t_euroc - t_first + 1 s).
std::vector<Pose> ground_truth(const import::EurocDataset& d, std::uint64_t t_first_euroc_ns) {
  std::vector<Pose> gt;
  for (const import::GtSample& s : d.gt) {
    if (s.t_euroc_ns < t_first_euroc_ns) continue;
    gt.push_back({s.t_euroc_ns - t_first_euroc_ns + kNsPerSecond, s.p_world_body_m, s.q_world_body.normalized()});
  }
  return gt;
}

std::optional<Pose> interpolate(const std::vector<Pose>& gt, TimeNs t) {
  if (gt.empty() || t < gt.front().t_ns || t > gt.back().t_ns) return std::nullopt;
  auto b = std::lower_bound(gt.begin(), gt.end(), t, [](const Pose& p, TimeNs v) { return p.t_ns < v; });
  if (b->t_ns == t || b == gt.begin()) return *b;
  const auto a = b - 1;
  const double u = static_cast<double>(t - a->t_ns) / static_cast<double>(b->t_ns - a->t_ns);
  return Pose{t, (1.0 - u) * a->p + u * b->p, a->q.slerp(u, b->q)};
}

struct RunResult {
  std::size_t poses = 0, used = 0;
  double ate_mm = 0, end_mm = 0, drift_mm_s = 0, span_s = 0, est_motion_mm = 0;
  double gravity_deg = 0, roll_deg = 0, pitch_deg = 0, along_g_deg = 0;
  double last_gravity_deg = 0;
  double gt_lag_s = 0, est_motion_all_mm = 0, span_all_s = 0;
  double aligned_gravity_deg = 0, aligned_roll_deg = 0, aligned_pitch_deg = 0, aligned_along_deg = 0;
  StateEstimator::Counters counters;
};

// Angle (deg) from g_gt to g_est, and its components about the two axes of
// the plane orthogonal to g_gt: forward f = unit(z - (z . g_gt) g_gt) (the
// optical axis, body +z, made horizontal) and lateral l = g_gt x f. With
// theta = angle * unit(g_gt x g_est) (orthogonal to g_gt): roll = theta . f,
// pitch = theta . l, roll^2 + pitch^2 = angle^2. along = theta . x_body
// (the up axis of the EuRoC body) is printed for reference only.
void gravity_error(const Eigen::Quaterniond& q_est, const Eigen::Quaterniond& q_gt, double& angle_deg,
                   double& roll_deg, double& pitch_deg, double& along_deg) {
  const Eigen::Vector3d down(0, 0, -1);
  const Eigen::Vector3d g_est = q_est.conjugate() * down;
  const Eigen::Vector3d g_gt = q_gt.conjugate() * down;
  const Eigen::Vector3d c = g_gt.cross(g_est);
  const double angle = std::atan2(c.norm(), g_gt.dot(g_est));
  const Eigen::Vector3d theta = c.norm() > 0 ? Eigen::Vector3d(angle * c.normalized()) : Eigen::Vector3d::Zero();
  const Eigen::Vector3d z = Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d f = (z - z.dot(g_gt) * g_gt).normalized();
  const Eigen::Vector3d l = g_gt.cross(f);
  angle_deg = angle * kRadToDeg;
  roll_deg = theta.dot(f) * kRadToDeg;
  pitch_deg = theta.dot(l) * kRadToDeg;
  along_deg = theta.x() * kRadToDeg;
}

RunResult run(const std::string& mcap, const std::vector<Pose>& gt, bool use_imu) {
  RunResult res;
  const std::string yaml = std::string("state_estimator:\n  use_imu: ") + (use_imu ? "true" : "false") +
                           "\n  use_gps: false\n  use_altimeter: false\n"
                           "  gyro_noise_density_rad_s_sqrt_hz: 1.6968e-4\n"
                           "  gyro_bias_walk_rad_s2_sqrt_hz: 1.9393e-5\n";
  Result<config::Config> cfg = config::Config::load_string(yaml, "euroc_estimator.yaml");
  EXPECT_TRUE(cfg.is_ok());
  if (!cfg.is_ok()) return res;
  StereoVo vo;
  StateEstimator est;
  PoseSink sink;
  {
    runtime::ReplayScheduler scheduler(*cfg);
    scheduler.add_module(vo);
    scheduler.add_module(est);
    scheduler.add_sink(sink);
    const Status cst = scheduler.configure();
    EXPECT_TRUE(cst.is_ok()) << cst.to_string();
    if (!cst.is_ok()) return res;
    record::McapInput input;
    const Status ost = input.open(mcap);
    EXPECT_TRUE(ost.is_ok()) << ost.to_string();
    if (!ost.is_ok()) return res;
    const Status rst = scheduler.run(input);
    EXPECT_TRUE(rst.is_ok()) << rst.to_string();
    scheduler.stop();
  }
  res.counters = est.counters();
  res.poses = sink.poses.size();
  if (sink.poses.empty()) return res;
  // The excerpt's ground truth starts 1.05 s after the first pair: the first
  // node's gravity is compared with the first ground-truth attitude (the MAV
  // stands still: the ground truth turns 0.27 deg in all).
  const Pose& node0 = sink.poses.front();
  gravity_error(node0.q, gt.front().q, res.gravity_deg, res.roll_deg, res.pitch_deg, res.along_g_deg);
  res.gt_lag_s = 1e-9 * (static_cast<double>(gt.front().t_ns) - static_cast<double>(node0.t_ns));
  res.est_motion_all_mm = 1e3 * (sink.poses.back().p - node0.p).norm();
  res.span_all_s = 1e-9 * static_cast<double>(sink.poses.back().t_ns - node0.t_ns);
  // The first estimate inside the ground truth's span is the alignment pose.
  auto first_it = std::find_if(sink.poses.begin(), sink.poses.end(),
                               [&](const Pose& p) { return interpolate(gt, p.t_ns).has_value(); });
  EXPECT_TRUE(first_it != sink.poses.end()) << "no estimate inside the ground truth's span";
  if (first_it == sink.poses.end()) return res;
  const Pose& first = *first_it;
  const std::optional<Pose> gt0 = interpolate(gt, first.t_ns);
  gravity_error(first.q, gt0->q, res.aligned_gravity_deg, res.aligned_roll_deg, res.aligned_pitch_deg, res.aligned_along_deg);
  // First-pose alignment: world_gt <- world_est.
  const Eigen::Quaterniond qa = gt0->q * first.q.conjugate();
  const Eigen::Vector3d ta = gt0->p - qa * first.p;
  double sum2 = 0;
  const Pose* last = nullptr;
  Eigen::Vector3d last_err = Eigen::Vector3d::Zero();
  for (const Pose& p : sink.poses) {
    const std::optional<Pose> g = interpolate(gt, p.t_ns);
    if (!g) continue;
    const Eigen::Vector3d e = qa * p.p + ta - g->p;
    sum2 += e.squaredNorm();
    ++res.used;
    last = &p;
    last_err = e;
  }
  if (last == nullptr) return res;
  const std::optional<Pose> gl = interpolate(gt, last->t_ns);
  double dummy = 0;
  gravity_error(last->q, gl->q, res.last_gravity_deg, dummy, dummy, dummy);
  res.ate_mm = 1e3 * std::sqrt(sum2 / static_cast<double>(res.used));
  res.end_mm = 1e3 * last_err.norm();
  res.span_s = 1e-9 * static_cast<double>(last->t_ns - first.t_ns);
  res.drift_mm_s = res.span_s > 0 ? res.end_mm / res.span_s : 0.0;
  res.est_motion_mm = 1e3 * (last->p - first.p).norm();
  std::printf("EuRoC V1_01 excerpt, state_estimator %s: first node %.3f s before the first gt pose; over all %zu poses "
              "(%.3f s) the estimate moved %.2f mm (%.2f mm/s); at the first node in the gt span: gravity %.3f deg "
              "(roll %+.3f, pitch %+.3f; theta . x_body %+.3f)\n",
              use_imu ? "VO + IMU" : "VO only", res.gt_lag_s, res.poses, res.span_all_s, res.est_motion_all_mm,
              res.span_all_s > 0 ? res.est_motion_all_mm / res.span_all_s : 0.0, res.aligned_gravity_deg,
              res.aligned_roll_deg, res.aligned_pitch_deg, res.aligned_along_deg);
  std::printf("EuRoC V1_01 excerpt, state_estimator %s (no GPS, no altimeter): %zu poses (%zu in the gt span, "
              "%.3f s), ATE (first-pose aligned) %.2f mm, end error %.2f mm, drift %.2f mm/s, estimate moved %.2f mm; "
              "gravity vs gt at the first node %.3f deg (roll about forward %+.3f, pitch about lateral %+.3f; "
              "theta . x_body %+.3f), at the last node %.3f deg; VO ok %llu failed %llu, gyro edges %llu, "
              "inclinometer %llu, solver failures %llu\n",
              use_imu ? "VO + IMU" : "VO only", res.poses, res.used, res.span_s, res.ate_mm, res.end_mm,
              res.drift_mm_s, res.est_motion_mm, res.gravity_deg, res.roll_deg, res.pitch_deg, res.along_g_deg,
              res.last_gravity_deg, static_cast<unsigned long long>(res.counters.vo_ok),
              static_cast<unsigned long long>(res.counters.vo_failed),
              static_cast<unsigned long long>(res.counters.gyro_edges),
              static_cast<unsigned long long>(res.counters.inclinometer),
              static_cast<unsigned long long>(res.counters.solver_failures));
  return res;
}

TEST(EurocEstimator, GravityInitAndStationaryDrift) {
  const std::string dir = data_dir();
  if (!std::filesystem::exists(dir + "/mav0/cam0/data.csv")) {
    GTEST_SKIP() << "EuRoC excerpt not found at " << dir << " (set RIVERMAP_EUROC_DIR)";
  }
  const std::filesystem::path tmp =
      std::filesystem::temp_directory_path() / ("rivermap_euroc_estimator_" + std::to_string(::getpid()) + ".mcap");
  import::ImportReport report;
  const Status ist = import::import_euroc(dir, tmp.string(), import::EurocOptions{}, &report);
  ASSERT_TRUE(ist.is_ok()) << ist.to_string();
  Result<import::EurocDataset> d = import::load_euroc(dir);
  ASSERT_TRUE(d.is_ok()) << d.status().to_string();
  const std::vector<Pose> gt = ground_truth(*d, report.t_first_euroc_ns);
  ASSERT_GE(gt.size(), 10u);
  std::printf("EuRoC import: %zu pairs, %zu IMU samples, %zu gt poses (%s); mean accelerometer vs gt up %.3f deg\n",
              report.stereo_pairs, report.imu_samples, gt.size(), import::gt_source_name(report.gt_source),
              report.gravity.angle_deg);
  const Eigen::Vector3d g_gt_body = gt.front().q.conjugate() * Eigen::Vector3d(0, 0, -1);
  std::printf("ground truth gravity in the body at the first gt pose: (%+.4f, %+.4f, %+.4f); accelerometer down "
              "(mean): (%+.4f, %+.4f, %+.4f)\n",
              g_gt_body.x(), g_gt_body.y(), g_gt_body.z(), -report.gravity.up_body_imu.x(),
              -report.gravity.up_body_imu.y(), -report.gravity.up_body_imu.z());

  const RunResult vo = run(tmp.string(), gt, false);
  const RunResult imu = run(tmp.string(), gt, true);
  std::filesystem::remove(tmp);

  for (const RunResult* r : {&vo, &imu}) {
    EXPECT_GE(r->poses, 90u);
    EXPECT_GE(r->used, 60u);
    EXPECT_EQ(r->counters.solver_failures, 0u);
    EXPECT_LT(r->ate_mm, kMaxAteMm);
    EXPECT_LT(r->drift_mm_s, kMaxDriftMmS);
  }
  EXPECT_GT(imu.counters.inclinometer, 0u);
  EXPECT_GT(imu.counters.gyro_edges, 0u);
  // The initialization's gravity direction (VO + IMU: from the accelerometer).
  EXPECT_LT(imu.gravity_deg, kMaxGravityAngleDeg);
  EXPECT_LT(imu.last_gravity_deg, kMaxGravityAngleDeg);
  // Not far from the accelerometer's own disagreement with the ground truth.
  EXPECT_NEAR(imu.gravity_deg, report.gravity.angle_deg, 1.0);
}

}  // namespace
}  // namespace rivermap::modules
