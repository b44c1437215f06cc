// End to end on the simulator: 10 s of the smoke mission (hover 2 s, then
// the centerline at 1.5-4.5 m/s) replayed through laser_registration (ground
// truth poses, true mount) and velocity_limits. Checks: no NaN; against every
// true obstacle (rt/gt/obstacles) the published limit toward it never lets
// the vehicle exceed eq. 6's physics at its true distance (tools/eval
// limit_violations = 0, and the stricter "limit <= physics" count); and the
// vehicle is not stopped for no reason (forward-limit distribution). Then
// 14 s with a thick branch by the path (sim --path-obstacles), checked in the
// module's own map against the time the vehicle is within stopping distance.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "modules/laser_registration/laser_registration.hpp"
#include "modules/velocity_limits/velocity_limits.hpp"
#include "platform/record/recording.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tools/eval/eval.hpp"
#include "tools/sim/sim.hpp"

namespace rivermap::modules {
namespace {

constexpr std::uint64_t kSeed = 7;
constexpr double kDuration_s = 10.0;
constexpr double kWarmup_s = 2.0;  // after the first limits: the sweep has covered the sphere twice

std::string list(const double* v, int n) {
  std::string s = "[";
  char b[40];
  for (int i = 0; i < n; ++i) {
    std::snprintf(b, sizeof b, "%s%.17g", i ? ", " : "", v[i]);
    s += b;
  }
  return s + "]";
}

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(p * static_cast<double>(v.size() - 1))];
}

// The recording's ground truth: mount, trajectory, obstacles.
struct Truth {
  msg::LaserMountTruth mount;
  std::vector<eval::PoseSample> gt;
  std::vector<eval::Obstacle> obstacles;
};

void read_truth(const std::string& path, Truth& t) {
  record::McapInput in;
  ASSERT_TRUE(in.open(path).is_ok());
  runtime::InputSource::Item item{};
  msg::PoseEstimate pose;
  msg::GtObstacleList list_msg;
  while (in.next(item)) {
    const msgs::TopicCodec& codec = *msgs::topic_info(item.topic).codec;
    if (item.topic == msgs::TopicId::gt_laser_mount) {
      ASSERT_TRUE(codec.deserialize(item.cdr, &t.mount).is_ok());
    } else if (item.topic == msgs::TopicId::gt_pose) {
      ASSERT_TRUE(codec.deserialize(item.cdr, &pose).is_ok());
      eval::PoseSample s;
      s.t_ns = pose.timestamp_sample();
      for (int i = 0; i < 3; ++i) s.position_m[i] = pose.position_m()[i], s.velocity_m_s[i] = pose.velocity_m_s()[i];
      for (int i = 0; i < 4; ++i) s.orientation_q[i] = pose.orientation_q()[i];
      t.gt.push_back(s);
    } else if (item.topic == msgs::TopicId::gt_obstacles) {
      ASSERT_TRUE(codec.deserialize(item.cdr, &list_msg).is_ok());
      for (const msg::GtObstacle& o : list_msg.obstacles()) {
        eval::Obstacle e;
        e.kind = static_cast<eval::ObstacleKind>(o.kind());
        for (int i = 0; i < 3; ++i) e.p0_m[i] = o.p0_m()[i], e.p1_m[i] = o.p1_m()[i];
        e.radius_m = o.radius_m();
        t.obstacles.push_back(e);
      }
    }
  }
}

// Both modules on the simulator's pose and true mount.
Result<config::Config> sim_config(const msg::LaserMountTruth& mount) {
  const std::string yaml = "laser_registration:\n  pose_source: ground_truth\n  mount_translation_m: " +
                           list(mount.t_true_m().data(), 3) + "\n  mount_rotation_q: " + list(mount.q_true().data(), 4) +
                           "\n  base_translation_m: " + list(mount.t_body_base_m().data(), 3) +
                           "\n  base_rotation_q: " + list(mount.q_body_base().data(), 4) +
                           "\nvelocity_limits:\n  pose_source: ground_truth\n";
  return config::Config::load_string(yaml, "sim.yaml");
}

TEST(SimVelocityLimits, NoViolationsAndNotStoppedForNoReason) {
  const std::string path = "/tmp/rivermap_velocity_limits_" + std::to_string(::getpid()) + ".mcap";
  sim::SimReport rep;
  ASSERT_TRUE(sim::simulate(sim::SimOptions{.mission = sim::Mission::kSmoke, .seed = kSeed, .duration_limit_s = kDuration_s,
                                            .camera_rate_hz = 0.5},
                            path, &rep)
                  .is_ok());
  Truth truth;
  read_truth(path, truth);
  const std::vector<eval::PoseSample>& gt = truth.gt;
  const std::vector<eval::Obstacle>& obstacles = truth.obstacles;
  ASSERT_GT(gt.size(), 1000u);
  ASSERT_FALSE(obstacles.empty());

  Result<config::Config> cfg = sim_config(truth.mount);
  ASSERT_TRUE(cfg.is_ok()) << cfg.status().to_string();

  struct Sink final : runtime::OutputSink {
    std::vector<eval::LimitSample> limits;
    std::vector<double> forward;
    std::size_t nan = 0, fail_safe = 0;
    std::array<std::size_t, 5> reasons{};
    void on_output(const msgs::TopicInfo& topic, const void* m, std::span<const std::byte>) override {
      if (topic.id != msgs::TopicId::velocity_limits) return;
      const auto& l = *static_cast<const msg::VelocityLimits*>(m);
      eval::LimitSample s;
      s.t_ns = l.timestamp();  // in force from its publication
      bool finite = std::isfinite(l.max_speed_up_m_s()) && std::isfinite(l.max_speed_down_m_s());
      for (std::size_t i = 0; i < eval::kLimitSectors; ++i) {
        s.max_speed_m_s[i] = l.max_speed_m_s()[i];
        finite = finite && std::isfinite(l.max_speed_m_s()[i]);
      }
      nan += finite ? 0 : 1;
      s.increment_deg = l.increment_deg();
      s.angle_offset_deg = l.angle_offset_deg();
      s.max_speed_up_m_s = l.max_speed_up_m_s();
      s.max_speed_down_m_s = l.max_speed_down_m_s();
      s.fail_safe = l.fail_safe();
      fail_safe += l.fail_safe() ? 1 : 0;
      ++reasons[static_cast<std::size_t>(l.reason())];
      limits.push_back(s);
    }
  } sink;

  LaserRegistration registration;
  VelocityLimitsModule limits;
  runtime::ReplayScheduler scheduler(*cfg);
  scheduler.add_module(registration);
  scheduler.add_module(limits);
  scheduler.add_sink(sink);
  ASSERT_TRUE(scheduler.configure().is_ok());
  record::McapInput in;
  ASSERT_TRUE(in.open(path).is_ok());
  ASSERT_TRUE(scheduler.run(in).is_ok());
  scheduler.stop();
  std::remove(path.c_str());

  ASSERT_GT(sink.limits.size(), 300u);
  EXPECT_EQ(sink.nan, 0u);
  const eval::SafetyParams sp{};
  const eval::LimitResult r = eval::limit_violations(gt, obstacles, sink.limits, sp);

  // Strict: the published limit toward each true obstacle within range is at
  // most eq. 6's physics at its true distance (whatever the vehicle's speed).
  // Up to the end of the gt span; after warm-up.
  const std::uint64_t t_first = sink.limits.front().t_ns;
  std::size_t strict = 0, strict_msgs = 0, worst_i = 0;
  double worst_excess = 0;
  std::vector<double> fwd;
  std::array<std::size_t, 16> zero_per_s{};
  std::size_t fwd_zero = 0, fail_safe_after = 0;
  for (std::size_t i = 0; i < sink.limits.size(); ++i) {
    const eval::LimitSample& l = sink.limits[i];
    const std::optional<eval::PoseSample> s = eval::interpolate(gt, l.t_ns);
    if (!s) continue;
    const bool warm = static_cast<double>(l.t_ns - t_first) / 1e9 > kWarmup_s;
    if (warm) {
      fwd.push_back(l.fail_safe ? 0.0 : l.max_speed_m_s[0]);
      const bool zero = l.fail_safe || l.max_speed_m_s[0] <= 0.0f;
      fwd_zero += zero ? 1 : 0;
      zero_per_s[std::min<std::size_t>(static_cast<std::size_t>((l.t_ns - t_first) / kNsPerSecond), 15)] += zero ? 1 : 0;
      fail_safe_after += l.fail_safe ? 1 : 0;
    }
    ++strict_msgs;
    bool bad = false;
    for (const eval::Obstacle& o : obstacles) {
      const eval::SurfacePoint p = eval::distance_to_surface(o, s->position_m);
      if (!(p.distance_m > 0.0) || p.distance_m > sp.range_m) continue;
      const eval::Vec3 u{p.nearest_m[0] - s->position_m[0], p.nearest_m[1] - s->position_m[1], p.nearest_m[2] - s->position_m[2]};
      const double n = std::sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
      const double lim = eval::published_limit_m_s(l, s->orientation_q, {u[0] / n, u[1] / n, u[2] / n});
      const double excess = lim - eval::safe_speed_m_s(p.distance_m, sp);
      if (excess > 1e-6) {
        bad = true;
        if (excess > worst_excess) worst_excess = excess, worst_i = i;
      }
    }
    strict += bad ? 1 : 0;
  }
  std::printf("limits %zu (fail-safe %zu, reasons none/obstacle/detection/stale/fault %zu/%zu/%zu/%zu/%zu), obstacles %zu\n",
              sink.limits.size(), sink.fail_safe, sink.reasons[0], sink.reasons[1], sink.reasons[2], sink.reasons[3],
              sink.reasons[4], obstacles.size());
  std::printf("eval limit_violations %zu of %zu messages; strict (limit > physics toward a true obstacle) %zu of %zu, worst excess %.3f m/s at %.2f s\n",
              r.violations, r.messages, strict, strict_msgs, worst_excess,
              static_cast<double>(sink.limits[worst_i].t_ns - t_first) / 1e9);
  std::printf("forward limit after %.0f s warm-up (%zu msgs): zero %zu (fail-safe %zu), p5 %.3f p50 %.3f p95 %.3f max %.3f m/s\n",
              kWarmup_s, fwd.size(), fwd_zero, fail_safe_after, percentile(fwd, 0.05), percentile(fwd, 0.5),
              percentile(fwd, 0.95), percentile(fwd, 1.0));
  std::printf("forward zero per mission second:");
  for (std::size_t z : zero_per_s) std::printf(" %zu", z);
  std::printf("\n");
  std::printf("map nodes %zu, window shrinks %llu, clouds %llu\n", limits.map().node_count(),
              static_cast<unsigned long long>(limits.counters().window_shrunk),
              static_cast<unsigned long long>(limits.counters().clouds));
  EXPECT_EQ(r.violations, 0u);
  EXPECT_EQ(strict, 0u);
  EXPECT_EQ(fail_safe_after, 0u);
  EXPECT_LT(static_cast<double>(fwd_zero), 0.1 * static_cast<double>(fwd.size()));
}

// Issue 4 in the module's own map: smoke seed 7 with `--path-obstacles` has a
// 8.6 cm branch from the bank to 1.03 m beside the path at x = 36 m, passed
// at 11.1 s at 4.12 m/s. An occupied voxel next to its axis (within one voxel,
// over the 6 m of it nearest the flight) must be in the map from before the
// vehicle is within stopping distance of it (eval's rule, eq. 6) to the end,
// never erased by the free rays that pass beside it.
TEST(SimVelocityLimits, ABranchByThePathIsOccupiedInTheMapBeforeStoppingDistance) {
  constexpr double kFlight_s = 14.0;
  constexpr double kNearPath_m = 3.0;   // the part of the branch checked, each way from its point nearest the flight
  constexpr double kAxisStep_m = 0.05;
  constexpr double kPathBranchMin_m = 0.05;  // issue 4's thickness
  const std::string path = "/tmp/rivermap_velocity_limits_path_" + std::to_string(::getpid()) + ".mcap";
  sim::SimReport rep;
  ASSERT_TRUE(sim::simulate(sim::SimOptions{.mission = sim::Mission::kSmoke, .seed = kSeed, .duration_limit_s = kFlight_s,
                                            .camera_rate_hz = 0.5, .path_obstacles = true},
                            path, &rep)
                  .is_ok());
  EXPECT_GE(rep.path_obstacles, 1);
  Truth truth;
  read_truth(path, truth);
  ASSERT_GT(truth.gt.size(), 1000u);

  struct Branch {
    std::vector<Eigen::Vector3d> axis_m;
    std::uint64_t first_ns = 0;  // first output with it in the map (0: not yet)
    std::size_t lost = 0;        // outputs after that without it
  };
  std::vector<Branch> branches;
  for (const eval::Obstacle& o : truth.obstacles) {
    if (o.kind != eval::ObstacleKind::kBranch || 2.0 * o.radius_m < kPathBranchMin_m) continue;
    const Eigen::Vector3d a(o.p0_m[0], o.p0_m[1], o.p0_m[2]), b(o.p1_m[0], o.p1_m[1], o.p1_m[2]);
    const double len = (b - a).norm();
    double best_d = 1e9, best_u = 0;
    for (const eval::PoseSample& g : truth.gt) {
      const Eigen::Vector3d p(g.position_m[0], g.position_m[1], g.position_m[2]);
      const double u = std::clamp((p - a).dot(b - a) / (len * len), 0.0, 1.0);
      const double d = (p - (a + u * (b - a))).norm();
      if (d < best_d) best_d = d, best_u = u;
    }
    if (best_d > kNearPath_m) continue;  // a later one, beyond this flight
    Branch br;
    for (double s_m = -kNearPath_m; s_m <= kNearPath_m; s_m += kAxisStep_m) {
      const double u = best_u + s_m / len;
      if (u >= 0.0 && u <= 1.0) br.axis_m.push_back(a + u * (b - a));
    }
    branches.push_back(br);
  }
  ASSERT_EQ(branches.size(), 1u);

  Result<config::Config> cfg = sim_config(truth.mount);
  ASSERT_TRUE(cfg.is_ok()) << cfg.status().to_string();
  LaserRegistration registration;
  VelocityLimitsModule limits;
  eval::ThinObstacleDetector in_map(truth.obstacles, truth.gt, eval::SafetyParams{}.range_m, 0.15);
  struct Sink final : runtime::OutputSink {
    const VelocityLimitsModule* module = nullptr;
    std::vector<Branch>* branches = nullptr;
    eval::ThinObstacleDetector* detector = nullptr;
    double res_m = 0.1;
    void on_output(const msgs::TopicInfo& topic, const void* m, std::span<const std::byte>) override {
      if (topic.id != msgs::TopicId::velocity_limits) return;
      const std::uint64_t t_ns = static_cast<const msg::VelocityLimits*>(m)->timestamp();
      for (Branch& br : *branches) {
        const Eigen::Vector3d* hit = nullptr;
        for (const Eigen::Vector3d& p : br.axis_m) {
          for (int k = 0; k < 27 && hit == nullptr; ++k) {
            const Eigen::Vector3d q = p + res_m * Eigen::Vector3d(k % 3 - 1, (k / 3) % 3 - 1, k / 9 - 1);
            if (module->map().fine_state(q) == velocity_limits::CellState::kOccupied) hit = &p;
          }
          if (hit != nullptr) break;
        }
        if (hit != nullptr) {
          const eval::Vec3 on_axis{hit->x(), hit->y(), hit->z()};
          detector->add_points(std::span<const eval::Vec3>(&on_axis, 1), t_ns);
          if (br.first_ns == 0) br.first_ns = t_ns;
        } else if (br.first_ns != 0) {
          ++br.lost;
        }
      }
    }
  } sink;
  sink.module = &limits;
  sink.branches = &branches;
  sink.detector = &in_map;
  runtime::ReplayScheduler scheduler(*cfg);
  scheduler.add_module(registration);
  scheduler.add_module(limits);
  scheduler.add_sink(sink);
  ASSERT_TRUE(scheduler.configure().is_ok());
  sink.res_m = limits.map().config().resolution_m;
  record::McapInput in;
  ASSERT_TRUE(in.open(path).is_ok());
  ASSERT_TRUE(scheduler.run(in).is_ok());
  scheduler.stop();
  std::remove(path.c_str());

  const eval::StoppingResult r = in_map.mapped_before_stopping(truth.gt, eval::SafetyParams{}, kPathBranchMin_m);
  std::printf("path branch: in the map from %.3f s, lost in %zu outputs after; reached %zu, in the map in time %zu, lead %.3f s, "
              "%.3f m away when first in the map\n",
              static_cast<double>(branches[0].first_ns - truth.gt.front().t_ns) / 1e9, branches[0].lost, r.reached,
              r.mapped_in_time, r.min_lead_s.value_or(-1.0), r.min_detect_distance_m.value_or(-1.0));
  EXPECT_EQ(r.reached, 1u);
  EXPECT_EQ(r.mapped_in_time, 1u);
  ASSERT_TRUE(r.min_lead_s.has_value());
  EXPECT_GT(*r.min_lead_s, 2.0);  // 4.799 s when written
  ASSERT_TRUE(r.min_detect_distance_m.has_value());
  EXPECT_GT(*r.min_detect_distance_m, 10.0);  // 25.409 m when written
  EXPECT_EQ(branches[0].lost, 0u);
}

}  // namespace
}  // namespace rivermap::modules
