// End to end against the simulator: 3 s of the smoke mission replayed through
// the module with ground-truth poses; every registered point must lie on the
// world's surfaces. The distance of a point from the surface: from the true
// laser origin at the point's time (true mount), cast a ray through the point
// with the simulator's World; the range gap times the incidence cosine is the
// point's distance from the surface's tangent plane at the hit.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "modules/laser_registration/laser_registration.hpp"
#include "platform/record/recording.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tools/sim/sim.hpp"
#include "tools/sim/trajectory.hpp"
#include "tools/sim/world.hpp"

namespace rivermap::modules {
namespace {

constexpr std::uint64_t kSeed = 5;
constexpr double kDuration_s = 3.0;
constexpr TimeNs kSimStart_ns = kNsPerSecond;  // the simulator's mission clock at t = 0
constexpr double kOnSurface_m = 0.04;          // > 3 sigma of the far range noise (17 mm) + sweep quantisation
constexpr double kRayMax_m = 60.0;
constexpr double kProbe_m = 0.1;  // [m] axis probes from a point, beyond kOnSurface_m

struct Scan {
  float sweep0 = NAN, sweep1 = NAN;
};

class SimRegistration : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    path_ = "/tmp/rivermap_laser_registration_" + std::to_string(::getpid()) + ".mcap";
    sim::SimReport rep;
    ASSERT_TRUE(sim::simulate(sim::SimOptions{.mission = sim::Mission::kSmoke, .seed = kSeed, .duration_limit_s = kDuration_s},
                              path_, &rep)
                    .is_ok());
    record::McapInput in;
    ASSERT_TRUE(in.open(path_).is_ok());
    runtime::InputSource::Item item{};
    msg::LaserScan scan;
    while (in.next(item)) {
      const msgs::TopicCodec& codec = *msgs::topic_info(item.topic).codec;
      if (item.topic == msgs::TopicId::gt_laser_mount) {
        ASSERT_TRUE(codec.deserialize(item.cdr, &mount_).is_ok());
      } else if (item.topic == msgs::TopicId::laser_scan) {
        ASSERT_TRUE(codec.deserialize(item.cdr, &scan).is_ok());
        if (scans_.size() <= scan.scan_seq()) scans_.resize(scan.scan_seq() + 1);
        scans_[scan.scan_seq()] = Scan{scan.sweep_angle_start_rad(), scan.sweep_angle_end_rad()};
      }
    }
    ASSERT_GT(scans_.size(), 100u);
  }
  static void TearDownTestSuite() { std::remove(path_.c_str()); }

  static std::string list(const std::array<double, 3>& v) {
    char b[160];
    std::snprintf(b, sizeof b, "[%.17g, %.17g, %.17g]", v[0], v[1], v[2]);
    return b;
  }
  static std::string list(const std::array<double, 4>& v) {
    char b[200];
    std::snprintf(b, sizeof b, "[%.17g, %.17g, %.17g, %.17g]", v[0], v[1], v[2], v[3]);
    return b;
  }

  // Replays the recording with the given mount in the config; returns the
  // along-beam distance of every registered point from the world's surface.
  static std::vector<double> surface_errors(const std::array<double, 3>& t_m, const std::array<double, 4>& q_m) {
    const std::string yaml = "laser_registration:\n  pose_source: ground_truth\n  mount_translation_m: " + list(t_m) +
                             "\n  mount_rotation_q: " + list(q_m) + "\n  base_translation_m: " +
                             list(mount_.t_body_base_m()) + "\n  base_rotation_q: " + list(mount_.q_body_base()) + "\n";
    Result<config::Config> cfg = config::Config::load_string(yaml, "sim.yaml");
    EXPECT_TRUE(cfg.is_ok()) << cfg.status().to_string();
    const sim::World world(sim::WorldParams{.length_m = 300.0, .seed = kSeed});
    const sim::Trajectory traj(world, false, kSeed);
    const LaserGeometry truth{
        .t_body_base_m = Eigen::Vector3d(mount_.t_body_base_m()[0], mount_.t_body_base_m()[1], mount_.t_body_base_m()[2]),
        .q_body_base = Eigen::Quaterniond(mount_.q_body_base()[0], mount_.q_body_base()[1], mount_.q_body_base()[2],
                                          mount_.q_body_base()[3]),
        .t_base_laser_m = Eigen::Vector3d(mount_.t_true_m()[0], mount_.t_true_m()[1], mount_.t_true_m()[2]),
        .q_base_laser = Eigen::Quaterniond(mount_.q_true()[0], mount_.q_true()[1], mount_.q_true()[2], mount_.q_true()[3])};

    struct Sink final : runtime::OutputSink {
      const sim::World* world;
      const sim::Trajectory* traj;
      const LaserGeometry* truth;
      std::vector<double> errors;
      std::uint64_t clouds = 0;
      void on_output(const msgs::TopicInfo& topic, const void* m, std::span<const std::byte>) override {
        if (topic.id != msgs::TopicId::registered_cloud) return;
        const auto& cloud = *static_cast<const msg::PointCloud*>(m);
        ++clouds;
        const Scan& s = scans_.at(cloud.scan_seq());
        const double s0 = s.sweep0, span = unwrap_sweep_end(s.sweep0, s.sweep1) - s.sweep0;
        for (const msg::CloudPoint& p : cloud.points()) {
          if (p.kind() != msg::POINT_RETURN) continue;  // free-space rays: not on a surface
          const TimeNs t = cloud.timestamp_sample() + static_cast<TimeNs>(p.dt_ns());
          Eigen::Vector3d body;
          Eigen::Quaterniond q;
          traj->pose(static_cast<double>(t - kSimStart_ns) / 1e9, body, q);
          // The step index from its time; the true laser origin at that step.
          const double i = std::round(static_cast<double>(p.dt_ns()) / 17361.0);
          Eigen::Vector3d o_b, d_b;
          laser_beam_body(*truth, s0 + span * i / (msg::LASER_SCAN_MAX_STEPS - 1), 0.0, o_b, d_b);
          const Eigen::Vector3d o = body + q * o_b;
          const Eigen::Vector3d v = Eigen::Vector3d(p.x_m(), p.y_m(), p.z_m()) - o;
          const sim::Hit hit = world->raycast(o, v.normalized(), kRayMax_m);
          // Distance from the surface along its normal (the local plane at the
          // hit): the along-beam gap scaled by the incidence cosine. Along the
          // beam alone, grazing returns magnify the encoder's 1.5 mrad steps.
          double e = hit.surface == sim::Surface::kNone
                         ? INFINITY
                         : std::fabs(v.norm() - hit.range_m) * std::fabs(v.normalized().dot(hit.normal));
          // Near edges and thin branches the ray through the point may pass
          // the surface the beam hit: probe along the axes from the point too
          // (each probe's range bounds the distance to the nearest surface).
          const Eigen::Vector3d pt = o + v;
          for (int axis = 0; axis < 3 && e > kOnSurface_m; ++axis) {
            for (double sign : {-1.0, 1.0}) {
              const sim::Hit h = world->raycast(pt, sign * Eigen::Vector3d::Unit(axis), kProbe_m);
              if (h.surface != sim::Surface::kNone) e = std::min(e, h.range_m);
            }
          }
          errors.push_back(e);
        }
      }
    } sink;
    sink.world = &world;
    sink.traj = &traj;
    sink.truth = &truth;
    LaserRegistration module;
    runtime::ReplayScheduler scheduler(*cfg);
    scheduler.add_module(module);
    scheduler.add_sink(sink);
    EXPECT_TRUE(scheduler.configure().is_ok());
    record::McapInput in;
    EXPECT_TRUE(in.open(path_).is_ok());
    EXPECT_TRUE(scheduler.run(in).is_ok());
    scheduler.stop();
    // Every scan registered, none waited too long.
    // The last scan's last step is after the last pose of the recording.
    EXPECT_EQ(module.counters().clouds, scans_.size() - 1);
    EXPECT_EQ(module.counters().pose_timeouts, 0u);
    EXPECT_EQ(module.counters().bad_scans, 0u);
    EXPECT_GT(module.counters().water, 0u);
    std::printf("clouds %llu points %llu water %llu no_return %llu\n",
                static_cast<unsigned long long>(sink.clouds), static_cast<unsigned long long>(module.counters().points),
                static_cast<unsigned long long>(module.counters().water),
                static_cast<unsigned long long>(module.counters().no_return));
    return sink.errors;
  }

  static double fraction_within(const std::vector<double>& e, double tol) {
    return static_cast<double>(std::count_if(e.begin(), e.end(), [tol](double x) { return x <= tol; })) /
           static_cast<double>(e.size());
  }
  static double percentile(std::vector<double> e, double p) {
    std::sort(e.begin(), e.end());
    return e[static_cast<std::size_t>(p * static_cast<double>(e.size() - 1))];
  }

  static inline std::string path_;
  static inline msg::LaserMountTruth mount_;
  static inline std::vector<Scan> scans_;
};

TEST_F(SimRegistration, PointsLieOnTheWorldsSurfacesWithTheTrueMount) {
  const std::vector<double> truth = surface_errors(mount_.t_true_m(), mount_.q_true());
  ASSERT_GT(truth.size(), 20000u);
  const double within = fraction_within(truth, kOnSurface_m);
  std::printf("true mount: %.3f%% of %zu points within %.0f mm; p50 %.1f mm p95 %.1f mm p99 %.1f mm\n", 100 * within,
              truth.size(), 1000 * kOnSurface_m, 1000 * percentile(truth, 0.5), 1000 * percentile(truth, 0.95),
              1000 * percentile(truth, 0.99));
  EXPECT_GE(within, 0.99);

  // The hand-measured mount (0.8 deg / 8 mm off) puts the far points visibly off the surfaces.
  const std::vector<double> nominal = surface_errors(mount_.t_nominal_m(), mount_.q_nominal());
  const double within_nominal = fraction_within(nominal, kOnSurface_m);
  std::printf("nominal mount: %.3f%% within %.0f mm; p50 %.1f mm p95 %.1f mm p99 %.1f mm\n", 100 * within_nominal,
              1000 * kOnSurface_m, 1000 * percentile(nominal, 0.5), 1000 * percentile(nominal, 0.95),
              1000 * percentile(nominal, 0.99));
  EXPECT_GT(percentile(nominal, 0.95), 2.0 * percentile(truth, 0.95));
  EXPECT_LT(within_nominal, within);
}

}  // namespace
}  // namespace rivermap::modules
