// Drives the velocity_limits module through the replay scheduler with
// synthetic inputs: poses, laser scans / encoder readings (freshness only) and
// registered clouds cast from the vehicle against a simple world.
#pragma once

#include <Eigen/Geometry>
#include <cmath>
#include <functional>
#include <string>
#include <vector>

#include "modules/velocity_limits/velocity_limits.hpp"
#include "platform/runtime/replay_scheduler.hpp"

namespace rivermap::modules::vltest {

inline constexpr TimeNs kMs = kNsPerMs;
inline constexpr TimeNs kScanPeriod_ns = 25 * kMs;

// world <- FRD body for a level vehicle with yaw psi (body +x azimuth, CCW from east).
inline Eigen::Quaterniond level_q(double yaw_rad) {
  return Eigen::Quaterniond(Eigen::AngleAxisd(yaw_rad, Eigen::Vector3d::UnitZ())) *
         Eigen::Quaterniond(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()));
}

// Casts one ray: returns the range and kind (water plane at z = 0, otherwise
// the world's hit, else no return at no_return_m).
using Caster = std::function<double(const Eigen::Vector3d& o, const Eigen::Vector3d& d, msg::PointKind& kind)>;

struct Sink final : runtime::OutputSink {
  std::vector<msg::VelocityLimits> limits;
  std::vector<TimeNs> limit_times;
  std::vector<msg::CollisionAnswer> answers;
  msg::ObstacleDistance distance;
  bool keep = true;
  std::function<void()> on_limits;  // called at each velocity_limits publication (benchmarks time it)
  void on_output(const msgs::TopicInfo& topic, const void* m, std::span<const std::byte>) override {
    if (on_limits && topic.id == msgs::TopicId::velocity_limits) on_limits();
    if (!keep) return;
    if (topic.id == msgs::TopicId::velocity_limits) {
      limits.push_back(*static_cast<const msg::VelocityLimits*>(m));
      limit_times.push_back(static_cast<TimeNs>(limits.back().timestamp()));
    } else if (topic.id == msgs::TopicId::collision_answer) {
      answers.push_back(*static_cast<const msg::CollisionAnswer*>(m));
    } else if (topic.id == msgs::TopicId::obstacle_distance) {
      distance = *static_cast<const msg::ObstacleDistance*>(m);
    }
  }
};

class Harness {
 public:
  explicit Harness(const std::string& yaml = "")
      : cfg_(yaml.empty() ? config::Config::empty() : *config::Config::load_string(yaml, "test.yaml")), scheduler_(cfg_) {
    scheduler_.add_module(module_);
    scheduler_.add_sink(sink_);
    status_ = scheduler_.configure();
    cloud_.points().reserve(msg::POINT_CLOUD_MAX_POINTS);
    cloud_.frame(msg::FRAME_WORLD_ENU);
  }
  ~Harness() { scheduler_.stop(); }

  Status status() const { return status_; }
  VelocityLimitsModule& module() { return module_; }
  runtime::ReplayScheduler& scheduler() { return scheduler_; }
  Sink& sink() { return sink_; }
  const runtime::HealthState& health() const { return scheduler_.health(0); }

  void pose(TimeNs t, const Eigen::Vector3d& p, double yaw_rad) {
    const Eigen::Quaterniond q = level_q(yaw_rad);
    pose_.timestamp_sample(static_cast<std::uint64_t>(t));
    pose_.frame(msg::FRAME_WORLD_ENU);
    pose_.source(msg::POSE_SOURCE_GROUND_TRUTH);
    pose_.position_m({p.x(), p.y(), p.z()});
    pose_.orientation_q({q.w(), q.x(), q.y(), q.z()});
    check(scheduler_.inject(msgs::TopicId::gt_pose, &pose_, t));
  }
  // One laser scan and its two encoder readings; sweep_rad advances unless frozen.
  void scan(TimeNs t, bool laser = true, bool encoder = true, bool frozen = false) {
    // A frozen (stalled) motor still dithers by one encoder count (4096/rev).
    constexpr double kOneCount_rad = 2 * M_PI / 4096;
    const float a0 = frozen ? 1.0f : static_cast<float>(std::fmod(sweep_rad_, 2 * M_PI));
    if (!frozen) sweep_rad_ += 2 * M_PI / 40.0;
    const float a1 = frozen ? static_cast<float>(1.0 + kOneCount_rad) : static_cast<float>(std::fmod(sweep_rad_, 2 * M_PI));
    if (encoder) {
      enc_.timestamp_sample(static_cast<std::uint64_t>(t));
      enc_.angle_rad(a0);
      enc_.indexed(true);
      check(scheduler_.inject(msgs::TopicId::sweep_encoder, &enc_, t));
    }
    if (laser) {
      scan_.timestamp_sample(static_cast<std::uint64_t>(t));
      scan_.sweep_angle_start_rad(a0);
      scan_.sweep_angle_end_rad(a1);
      check(scheduler_.inject(msgs::TopicId::laser_scan, &scan_, t));
    }
    if (encoder) {
      enc_.angle_rad(a1);
      check(scheduler_.inject(msgs::TopicId::sweep_encoder, &enc_, t));
    }
  }
  // Rays from o over azimuths [az0, az1] and elevations [el0, el1] (world, deg).
  void cloud_fan(TimeNs t, TimeNs sample_t, const Eigen::Vector3d& o, const Caster& cast, double az0, double az1,
                 double daz, double el0, double el1, double del) {
    cloud_.points().clear();
    for (double el = el0; el <= el1 + 1e-9; el += del) {
      for (double az = az0; az <= az1 + 1e-9; az += daz) {
        const double ce = std::cos(el * M_PI / 180), se = std::sin(el * M_PI / 180);
        const Eigen::Vector3d d(ce * std::cos(az * M_PI / 180), ce * std::sin(az * M_PI / 180), se);
        add_ray(o, d, cast);
        if (cloud_.points().size() == msg::POINT_CLOUD_MAX_POINTS) {  // the cloud bound: send, go on
          send_cloud(t, sample_t, o);
          cloud_.points().clear();
        }
      }
    }
    if (!cloud_.points().empty()) send_cloud(t, sample_t, o);
  }
  // One spinning-laser scan: 1081 beams over 270 deg in a plane rolled by roll_rad about world x.
  void cloud_scan(TimeNs t, const Eigen::Vector3d& o, const Caster& cast, double roll_rad, double yaw_rad = 0) {
    prepare_scan(o, cast, roll_rad, yaw_rad);
    send_cloud(t, t - kScanPeriod_ns, o);
  }
  // The two halves of cloud_scan, for timing the module alone.
  void send_prepared(TimeNs t, const Eigen::Vector3d& o) { send_cloud(t, t - kScanPeriod_ns, o); }
  void prepare_scan(const Eigen::Vector3d& o, const Caster& cast, double roll_rad, double yaw_rad = 0) {
    cloud_.points().clear();
    const Eigen::Matrix3d r = Eigen::AngleAxisd(yaw_rad, Eigen::Vector3d::UnitZ()).toRotationMatrix() *
                              Eigen::AngleAxisd(roll_rad, Eigen::Vector3d::UnitX()).toRotationMatrix();
    for (int i = 0; i < 1081; ++i) {
      const double ang = -0.75 * M_PI + 1.5 * M_PI * i / 1080.0;
      add_ray(o, r * Eigen::Vector3d(std::cos(ang), std::sin(ang), 0), cast);
    }
  }
  void query(TimeNs t, msg::CollisionQuery& q) { check(scheduler_.inject(msgs::TopicId::collision_query, &q, t)); }

 private:
  void add_ray(const Eigen::Vector3d& o, const Eigen::Vector3d& d, const Caster& cast) {
    msg::PointKind kind = msg::POINT_NO_RETURN;
    const double r = cast(o, d, kind);
    const Eigen::Vector3d p = o + r * d;
    msg::CloudPoint cp;
    cp.x_m(static_cast<float>(p.x()));
    cp.y_m(static_cast<float>(p.y()));
    cp.z_m(static_cast<float>(p.z()));
    cp.kind(kind);
    cp.dt_ns(0);
    cloud_.points().push_back(cp);
  }
  void send_cloud(TimeNs t, TimeNs sample_t, const Eigen::Vector3d& o) {
    cloud_.timestamp_sample(static_cast<std::uint64_t>(sample_t));
    cloud_.sensor_origin_m({o.x(), o.y(), o.z()});
    check(scheduler_.inject(msgs::TopicId::registered_cloud, &cloud_, t));
  }
  void check(const Status& s) {
    if (!s && status_) status_ = s;
  }
  config::Config cfg_;
  runtime::ReplayScheduler scheduler_;
  VelocityLimitsModule module_;
  Sink sink_;
  Status status_;
  msg::PoseEstimate pose_;
  msg::LaserScan scan_;
  msg::EncoderAngle enc_;
  msg::PointCloud cloud_;
  double sweep_rad_ = 0;
};

// Water at z = 0 and a wall x = wall_x over |y| <= half_width, z in [0, 6];
// no return beyond no_return_m.
inline Caster wall_world(double wall_x, double half_width = 5, double no_return_m = 10) {
  return [=](const Eigen::Vector3d& o, const Eigen::Vector3d& d, msg::PointKind& kind) {
    double best = no_return_m;
    kind = msg::POINT_NO_RETURN;
    if (d.z() < -1e-9) {
      const double t = -o.z() / d.z();
      if (t < best) best = t, kind = msg::POINT_WATER;
    }
    if (d.x() > 1e-9) {
      const double t = (wall_x - o.x()) / d.x();
      const Eigen::Vector3d p = o + t * d;
      if (t > 0 && t < best && std::abs(p.y()) <= half_width && p.z() >= 0 && p.z() <= 6) best = t, kind = msg::POINT_RETURN;
    }
    return best;
  };
}

}  // namespace rivermap::modules::vltest
