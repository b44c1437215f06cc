#include "modules/laser_registration/laser_registration.hpp"

#include <cmath>
#include <string>

namespace rivermap::modules {

namespace {
constexpr std::size_t kScanDepth = 2;    // scans waiting for this module (25 ms apart)
constexpr std::size_t kPoseDepth = 16;   // poses waiting: 200 Hz, several per 25 ms step
constexpr TimeNs kCheckPeriod_ns = 20 * kNsPerMs;  // pending-scan timeout check, 50 Hz
constexpr double kUnitTolerance = 1e-3;  // config quaternions must be unit to this
constexpr double kMinPoseNorm = 0.5;     // a pose quaternion further from unit is garbage

TimeNs seconds_to_ns(double s) { return static_cast<TimeNs>(std::llround(s * static_cast<double>(kNsPerSecond))); }

Result<Eigen::Quaterniond> unit_quaternion(const config::Section& cfg, const char* key) {
  const std::span<const double> v = cfg.get_doubles(key);
  const Eigen::Quaterniond q(v[0], v[1], v[2], v[3]);
  if (std::fabs(q.norm() - 1.0) > kUnitTolerance) {
    return Status(ErrorCode::kConfig, "key '" + cfg.name() + "." + key + "' is not a unit quaternion (w, x, y, z)");
  }
  return q.normalized();
}

Eigen::Vector3d vec3(std::span<const double> v) { return Eigen::Vector3d(v[0], v[1], v[2]); }

TimeNs last_step_ns(const msg::LaserScan& s) {
  return s.timestamp_sample() + static_cast<TimeNs>(s.ranges_m().size() - 1) * s.time_increment_ns();
}
}  // namespace

Status LaserRegistration::configure(runtime::ModuleContext& ctx) {
  ctx_ = &ctx;
  Result<config::Section> cfg = ctx.config().section(spec().name, kParams);
  if (!cfg) return cfg.status();
  Result<Eigen::Quaterniond> q_m = unit_quaternion(*cfg, "mount_rotation_q");
  if (!q_m) return q_m.status();
  Result<Eigen::Quaterniond> q_bb = unit_quaternion(*cfg, "base_rotation_q");
  if (!q_bb) return q_bb.status();
  geometry_ = LaserGeometry{.t_body_base_m = vec3(cfg->get_doubles("base_translation_m")),
                            .q_body_base = *q_bb,
                            .t_base_laser_m = vec3(cfg->get_doubles("mount_translation_m")),
                            .q_base_laser = *q_m};
  filter_ = RegistrationFilter{.min_range_m = cfg->get_double("min_range_m"),
                               .max_range_m = cfg->get_double("max_range_m"),
                               .drop_water = cfg->get_bool("drop_water"),
                               .water_plane_z_m = cfg->get_double("water_plane_z_m"),
                               .water_band_m = cfg->get_double("water_band_m"),
                               .free_rays = cfg->get_bool("free_rays"),
                               .no_return_free_m = cfg->get_double("no_return_free_m")};
  pose_wait_ns_ = seconds_to_ns(cfg->get_double("pose_wait_s"));
  stall_scans_ = cfg->get_int("stall_scans");

  poses_.reserve(static_cast<std::size_t>(std::ceil(cfg->get_double("pose_history_s") * cfg->get_double("pose_rate_hz"))));
  slots_.resize(static_cast<std::size_t>(cfg->get_int("pending_scans")));
  for (Slot& s : slots_) {
    s.scan.ranges_m().reserve(msg::LASER_SCAN_MAX_STEPS);
    s.scan.intensities().reserve(msg::LASER_SCAN_MAX_STEPS);
  }
  cloud_.points().reserve(msg::LASER_SCAN_MAX_STEPS);
  cloud_.frame(msg::FRAME_WORLD_ENU);

  Result<runtime::Publisher<msg::PointCloud>> pub = ctx.advertise(msgs::topics::registered_cloud);
  if (!pub) return pub.status();
  pub_ = *pub;
  Status st = ctx.subscribe(msgs::topics::laser_scan, kScanDepth, [this](const msg::LaserScan& m) { on_scan(m); });
  if (!st) return st;
  const bool truth = cfg->get_string("pose_source") == "ground_truth";
  st = ctx.subscribe(truth ? msgs::topics::gt_pose : msgs::topics::pose_highrate, kPoseDepth,
                     [this](const msg::PoseEstimate& m) { on_pose(m); });
  if (!st) return st;
  return ctx.add_timer(kCheckPeriod_ns, [this](TimeNs now) { check_pending(now); });
}

std::size_t LaserRegistration::pending() const {
  std::size_t n = 0;
  for (const Slot& s : slots_) n += s.used ? 1u : 0u;
  return n;
}

void LaserRegistration::fault(runtime::Severity severity, std::uint16_t code, const char* text) {
  ctx_->report_fault(severity, code, text);
  fault_active_ = true;
}

bool LaserRegistration::covered(const msg::LaserScan& scan) const {
  return !poses_.empty() && poses_.newest_ns() >= last_step_ns(scan);
}

void LaserRegistration::on_scan(const msg::LaserScan& scan) {
  ++counters_.scans;
  const ScanCheck check = check_scan(scan);
  if (check != ScanCheck::kOk) {
    ++counters_.bad_scans;
    fault(runtime::Severity::kError, kFaultBadScan, scan_check_name(check));
    return;
  }
  // A sweep that does not turn leaves the map a single scan plane.
  if (scan.sweep_angle_start_rad() == scan.sweep_angle_end_rad()) {
    ++same_angle_run_;
    ++counters_.stalled_scans;
    if (same_angle_run_ == stall_scans_) fault(runtime::Severity::kError, kFaultSweepStalled, "sweep not turning");
  } else {
    same_angle_run_ = 0;
  }
  if (covered(scan)) {
    register_and_publish(scan);
    return;
  }
  Slot* slot = nullptr;
  for (Slot& s : slots_) {
    if (!s.used) { slot = &s; break; }
  }
  if (slot == nullptr) {  // all waiting: the oldest gives way
    slot = &slots_[0];
    for (Slot& s : slots_) {
      if (s.scan.timestamp_sample() < slot->scan.timestamp_sample()) slot = &s;
    }
    ++counters_.slots_full;
    fault(runtime::Severity::kWarning, kFaultSlotsFull, "scans waiting for poses: oldest dropped");
  }
  slot->scan = scan;  // vectors reserved to the bound in configure: no allocation
  slot->arrival_ns = ctx_->clock().now_ns();
  slot->used = true;
}

void LaserRegistration::on_pose(const msg::PoseEstimate& m) {
  const auto& p = m.position_m();
  const auto& q = m.orientation_q();
  const Eigen::Quaterniond quat(q[0], q[1], q[2], q[3]);
  const bool finite = std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]) && std::isfinite(quat.norm());
  if (!finite || m.frame() != msg::FRAME_WORLD_ENU || quat.norm() < kMinPoseNorm ||
      !poses_.push(BodyPose{.t_ns = m.timestamp_sample(), .p_m = Eigen::Vector3d(p[0], p[1], p[2]),
                            .q = quat.normalized()})) {
    ++counters_.bad_poses;
    return;
  }
  // Register every waiting scan the poses now cover, oldest first.
  for (;;) {
    Slot* next = nullptr;
    for (Slot& s : slots_) {
      if (s.used && covered(s.scan) && (next == nullptr || s.scan.timestamp_sample() < next->scan.timestamp_sample())) {
        next = &s;
      }
    }
    if (next == nullptr) break;
    next->used = false;
    register_and_publish(next->scan);
  }
}

void LaserRegistration::check_pending(TimeNs now_ns) {
  for (Slot& s : slots_) {
    if (!s.used || now_ns - s.arrival_ns <= pose_wait_ns_) continue;
    s.used = false;
    if (poses_.empty()) {
      ++counters_.no_pose_scans;
      fault(runtime::Severity::kWarning, kFaultNoPose, "no pose yet: scan dropped");
    } else {
      ++counters_.pose_timeouts;
      fault(runtime::Severity::kWarning, kFaultPoseTimeout, "no pose after the scan's last step: scan dropped");
    }
  }
}

void LaserRegistration::register_and_publish(const msg::LaserScan& scan) {
  RegistrationCounts c;
  const RegisterResult r = register_scan(scan, geometry_, scan.sweep_angle_start_rad(), scan.sweep_angle_end_rad(),
                                         poses_, filter_, cloud_, c);
  if (r == RegisterResult::kBadScan) {  // checked on arrival; kept for the library's contract
    ++counters_.bad_scans;
    fault(runtime::Severity::kError, kFaultBadScan, "scan rejected by registration");
    return;
  }
  if (r == RegisterResult::kNoPose) {
    ++counters_.no_pose_scans;
    fault(runtime::Severity::kWarning, kFaultPoseTooOld, "scan older than the pose history: dropped");
    return;
  }
  counters_.points += c.registered;
  counters_.no_return += c.no_return;
  counters_.errors += c.errors;
  counters_.too_near += c.too_near;
  counters_.too_far += c.too_far;
  counters_.water += c.water;
  counters_.no_pose_points += c.no_pose;
  if (const Status st = pub_.publish(cloud_); !st) {
    fault(runtime::Severity::kError, kFaultPublish, "registered_cloud publish failed");
    return;
  }
  ++counters_.clouds;
  if (fault_active_ && same_angle_run_ < stall_scans_) {
    ctx_->clear_fault();
    fault_active_ = false;
  }
}

}  // namespace rivermap::modules
