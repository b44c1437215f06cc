// End to end against the simulator: 10 s of the smoke mission (2 s hover, then
// flight along the river at up to 4.5 m/s), rendered at 5 Hz and at 15 Hz,
// replayed through the module; the relative poses are chained from the true
// pose at the first pair and compared with rt/gt/pose (slerp/lerp at each
// image time). Reports the end-point drift in % of the distance travelled, the
// per-frame translation error, and CPU time per pair.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

#include "modules/stereo_vo/stereo_vo.hpp"
#include "platform/record/recording.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tools/sim/sim.hpp"

namespace rivermap::modules {
namespace {

constexpr std::uint64_t kSeed = 1;
constexpr double kDuration_s = 10.0;
constexpr double kMaxDrift_pct = 5.0;  // the brief's sane bound; the measured value is printed

struct Gt {
  std::uint64_t t;
  Eigen::Vector3d p;
  Eigen::Quaterniond q;
};

vo::Rigid gt_at(const std::vector<Gt>& gt, std::uint64_t t) {
  auto it = std::lower_bound(gt.begin(), gt.end(), t, [](const Gt& g, std::uint64_t x) { return g.t < x; });
  if (it == gt.begin()) return vo::Rigid{it->q.toRotationMatrix(), it->p};
  if (it == gt.end()) return vo::Rigid{gt.back().q.toRotationMatrix(), gt.back().p};
  const Gt& b = *it;
  const Gt& a = *(it - 1);
  const double f = static_cast<double>(t - a.t) / static_cast<double>(std::max<std::uint64_t>(b.t - a.t, 1));
  return vo::Rigid{a.q.slerp(f, b.q).toRotationMatrix(), a.p + f * (b.p - a.p)};
}

struct Report {
  int frames = 0, ok = 0;
  double path_m = 0, drift_m = 0, drift_pct = 0, frame_err_mean_mm = 0, frame_err_rms_mm = 0, frame_rel_pct = 0;
  double rot_err_deg_mean = 0, cpu_ms = 0, inliers = 0;
};

Report run(double rate_hz, const std::string& yaml_extra = "") {
  const std::string path =
      "/tmp/rivermap_stereo_vo_" + std::to_string(::getpid()) + "_" + std::to_string(static_cast<int>(rate_hz)) + ".mcap";
  sim::SimReport rep;
  EXPECT_TRUE(sim::simulate(sim::SimOptions{.mission = sim::Mission::kSmoke, .seed = kSeed, .duration_limit_s = kDuration_s,
                                            .camera_rate_hz = rate_hz},
                            path, &rep)
                  .is_ok());
  std::vector<Gt> gt;
  {
    record::McapInput in;
    EXPECT_TRUE(in.open(path).is_ok());
    runtime::InputSource::Item item{};
    msg::PoseEstimate m;
    while (in.next(item)) {
      if (item.topic != msgs::TopicId::gt_pose) continue;
      EXPECT_TRUE(msgs::topic_info(item.topic).codec->deserialize(item.cdr, &m).is_ok());
      gt.push_back({m.timestamp_sample(), Eigen::Vector3d(m.position_m()[0], m.position_m()[1], m.position_m()[2]),
                    Eigen::Quaterniond(m.orientation_q()[0], m.orientation_q()[1], m.orientation_q()[2], m.orientation_q()[3])});
    }
  }
  EXPECT_GT(gt.size(), 100u);
  Result<config::Config> cfg = config::Config::load_string("stereo_vo:\n  seed: 1\n" + yaml_extra, "sim.yaml");
  EXPECT_TRUE(cfg.is_ok());
  StereoVo module;
  struct Sink final : runtime::OutputSink {
    const StereoVo* vo = nullptr;
    std::vector<msg::VisualOdometry> out;
    double cpu_ms = 0;
    void on_output(const msgs::TopicInfo& topic, const void* m, std::span<const std::byte>) override {
      if (topic.id != msgs::TopicId::visual_odometry) return;
      out.push_back(*static_cast<const msg::VisualOdometry*>(m));
      const vo::FrameResult& r = vo->odometry().last();
      cpu_ms += r.cpu_detect_ms + r.cpu_match_ms + r.cpu_motion_ms;
    }
  } sink;
  sink.vo = &module;
  runtime::ReplayScheduler scheduler(*cfg);
  scheduler.add_module(module);
  scheduler.add_sink(sink);
  EXPECT_TRUE(scheduler.configure().is_ok());
  record::McapInput in;
  EXPECT_TRUE(in.open(path).is_ok());
  EXPECT_TRUE(scheduler.run(in).is_ok());
  scheduler.stop();
  std::remove(path.c_str());

  std::string label = yaml_extra.empty() ? "default" : yaml_extra;
  std::replace(label.begin(), label.end(), '\n', ' ');
  Report r;
  r.frames = static_cast<int>(sink.out.size());
  if (sink.out.empty()) return r;
  // Chain: pose[t] = pose[t_prev] * rel, from the true pose at the first reference.
  std::map<std::uint64_t, vo::Rigid> pose;
  const std::uint64_t t0 = sink.out.front().timestamp_sample_prev_ns();
  pose[t0] = gt_at(gt, t0);
  double err_sum = 0, err2_sum = 0, rel_sum = 0, rot_sum = 0, inl = 0;
  Eigen::Vector3d bias = Eigen::Vector3d::Zero();
  double hover_err = 0;
  int n_hover = 0;
  int n_err = 0;
  std::uint64_t t_last = t0;
  for (const msg::VisualOdometry& o : sink.out) {
    const auto it = pose.find(o.timestamp_sample_prev_ns());
    if (it == pose.end()) continue;
    const Eigen::Quaterniond q(o.rotation_q()[0], o.rotation_q()[1], o.rotation_q()[2], o.rotation_q()[3]);
    const vo::Rigid rel{q.toRotationMatrix(), Eigen::Vector3d(o.translation_m()[0], o.translation_m()[1], o.translation_m()[2])};
    pose[o.timestamp_sample()] = it->second * rel;
    t_last = o.timestamp_sample();
    if (o.status() != msg::VO_STATUS_OK) continue;
    ++r.ok;
    inl += o.inlier_count();
    const vo::Rigid truth = gt_at(gt, o.timestamp_sample_prev_ns()).inverse() * gt_at(gt, o.timestamp_sample());
    const double e = (rel.t - truth.t).norm();
    bias += rel.t - truth.t;
    if (truth.t.norm() < 0.05) hover_err += e, ++n_hover;
    err_sum += e, err2_sum += e * e, ++n_err;
    if (truth.t.norm() > 0.05) rel_sum += 100.0 * e / truth.t.norm();
    rot_sum += vo::so3_log(rel.r * truth.r.transpose()).norm() * 180.0 / 3.14159265358979;
  }
  // Distance travelled: the gt polyline between the first and last pair.
  Eigen::Vector3d last = gt_at(gt, t0).t;
  for (const Gt& g : gt) {
    if (g.t <= t0 || g.t > t_last) continue;
    r.path_m += (g.p - last).norm();
    last = g.p;
  }
  r.drift_m = (pose[t_last].t - gt_at(gt, t_last).t).norm();
  r.drift_pct = 100.0 * r.drift_m / std::max(r.path_m, 1e-9);
  r.frame_err_mean_mm = 1e3 * err_sum / std::max(n_err, 1);
  r.frame_err_rms_mm = 1e3 * std::sqrt(err2_sum / std::max(n_err, 1));
  r.frame_rel_pct = rel_sum / std::max(n_err, 1);
  r.rot_err_deg_mean = rot_sum / std::max(n_err, 1);
  r.cpu_ms = sink.cpu_ms / std::max(r.frames, 1);
  bias /= std::max(n_err, 1);
  std::printf("  mean per-frame translation error (body FRD) %.1f %.1f %.1f mm; while hovering (%d pairs, step < 5 cm) |dt| %.1f mm\n",
              1e3 * bias.x(), 1e3 * bias.y(), 1e3 * bias.z(), n_hover, 1e3 * hover_err / std::max(n_hover, 1));
  r.inliers = inl / std::max(r.ok, 1);
  std::printf("sim smoke %.0f Hz %s: %d pairs (%d OK), %.1f m flown, end drift %.3f m = %.2f %%, per-frame |dt| mean %.1f mm "
              "(rms %.1f, %.2f %% of the step), |dR| mean %.3f deg, %.0f inliers, %.1f ms CPU per pair\n",
              rate_hz, label.c_str(), r.frames, r.ok, r.path_m, r.drift_m, r.drift_pct,
              r.frame_err_mean_mm, r.frame_err_rms_mm, r.frame_rel_pct, r.rot_err_deg_mean, r.inliers, r.cpu_ms);
  return r;
}

TEST(SimVo, At5HzDriftsLessThanFivePercent) {
  const Report r = run(5.0);
  EXPECT_GE(r.frames, 45);
  EXPECT_GE(r.ok, r.frames * 9 / 10);
  EXPECT_GT(r.path_m, 10.0);
  EXPECT_LT(r.drift_pct, kMaxDrift_pct);
  if (std::getenv("VO_SIM_ABLATION") != nullptr) run(5.0, "  kalman: false\n");
}

TEST(SimVo, At15HzDriftsLessThanFivePercent) {
  const Report r = run(15.0);
  EXPECT_GE(r.frames, 140);
  EXPECT_GE(r.ok, r.frames * 9 / 10);
  EXPECT_LT(r.drift_pct, kMaxDrift_pct);
  if (std::getenv("VO_SIM_ABLATION") != nullptr) run(15.0, "  kalman: false\n");
}

}  // namespace
}  // namespace rivermap::modules
