#include "modules/velocity_limits/velocity_limits.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

namespace rivermap::modules {

namespace vl = velocity_limits;

namespace {
constexpr std::size_t kCloudDepth = 2;   // clouds waiting (25 ms apart)
constexpr std::size_t kPoseDepth = 16;   // 200 Hz poses, several per step
constexpr std::size_t kScanDepth = 2;
constexpr std::size_t kEncoderDepth = 8;
constexpr std::size_t kQueryDepth = 8;
constexpr float kSectorDeg = 360.0f / static_cast<float>(vl::kSectorCount);
constexpr double kCmPerM = 100.0;
constexpr std::uint16_t kMinDistanceCm = 10;  // the Hokuyo's minimum range
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr std::array<const char*, VelocityLimitsModule::kCauses> kCauseText = {
    "laser scans stale: limits zero", "sweep encoder stale: limits zero", "pose stale: limits zero",
    "registered clouds stale: limits zero", "sweep not turning: limits zero"};

TimeNs seconds_to_ns(double s) { return static_cast<TimeNs>(std::llround(s * static_cast<double>(kNsPerSecond))); }

// False for a kind this build does not know (a corrupt or newer message):
// such a point is skipped, never allowed to clear space.
bool kind_of(msg::PointKind k, vl::PointKind& out) {
  switch (k) {
    case msg::POINT_RETURN: out = vl::PointKind::kReturn; return true;
    case msg::POINT_WATER: out = vl::PointKind::kWater; return true;
    case msg::POINT_NO_RETURN: out = vl::PointKind::kNoReturn; return true;
  }
  return false;
}

bool finite3(const std::array<double, 3>& v) { return std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]); }
}  // namespace

Status VelocityLimitsModule::configure(runtime::ModuleContext& ctx) {
  ctx_ = &ctx;
  Result<config::Section> cfg = ctx.config().section(spec().name, kParams);
  if (!cfg) return cfg.status();
  cspace_m_ = cfg->get_double("cspace_m");
  reaction_s_ = cfg->get_double("reaction_s");
  accel_ = cfg->get_double("accel_m_s2");
  max_speed_ = cfg->get_double("max_speed_m_s");
  range_m_ = cfg->get_double("laser_max_range_m");
  water_z_ = cfg->get_double("water_plane_z_m");
  obstacle_length_m_ = cfg->get_double("min_obstacle_length_m");
  period_ns_ = seconds_to_ns(1.0 / cfg->get_double("publish_rate_hz"));
  // Detected at the first check after stale_s - period: zeros out within stale_s.
  stale_after_ns_ = std::max<TimeNs>(seconds_to_ns(cfg->get_double("stale_s")) - period_ns_, period_ns_);
  stall_count_ = cfg->get_int("sweep_stall_count");

  const vl::DetectionParams dp{.obstacle_length_m = obstacle_length_m_,
                               .max_range_m = range_m_,
                               .confidence = cfg->get_double("confidence"),
                               .cspace_m = cspace_m_,
                               .reaction_s = reaction_s_,
                               .accel_m_s2 = accel_,
                               .scan_rate_hz = cfg->get_double("scan_rate_hz"),
                               .sweep_rate_hz = cfg->get_double("sweep_rate_hz")};
  Result<vl::DetectionEnvelope> env = vl::DetectionEnvelope::build(dp, cfg->get_double("detection_table_step_m"));
  if (!env) return env.status();
  detection_ = std::move(*env);

  vl::LocalMapConfig mc;
  mc.resolution_m = cfg->get_double("map_resolution_m");
  mc.coarse_resolution_m = 4 * mc.resolution_m;
  mc.half_extent_m = cfg->get_double("map_half_extent_m");
  mc.min_half_extent_m = std::min(mc.min_half_extent_m, mc.half_extent_m);
  mc.max_range_m = range_m_;
  mc.free_range_m = range_m_;
  mc.budget_bytes = static_cast<std::size_t>(cfg->get_double("map_budget_mib") * 1024.0 * 1024.0);
  map_ = std::make_unique<vl::LocalMap>(mc);
  checker_ = std::make_unique<vl::CollisionChecker>(*map_, cfg->get_double("collision_max_distance_m"));
  points_.reserve(msg::POINT_CLOUD_MAX_POINTS);

  limits_.frame(msg::FRAME_BODY_FRD);
  limits_.increment_deg(kSectorDeg);
  limits_.angle_offset_deg(0.0f);
  limits_.detection_confidence(static_cast<float>(detection_->confidence()));
  limits_.obstacle_length_m(static_cast<float>(obstacle_length_m_));
  distances_.frame(msg::FRAME_BODY_FRD);
  distances_.increment_deg(kSectorDeg);
  distances_.angle_offset_deg(0.0f);
  distances_.min_distance_cm(kMinDistanceCm);
  distances_.max_distance_cm(static_cast<std::uint16_t>(std::lround(range_m_ * kCmPerM)));
  fail_safe_limits();

  Result<runtime::Publisher<msg::VelocityLimits>> lp = ctx.advertise(msgs::topics::velocity_limits);
  if (!lp) return lp.status();
  limits_pub_ = *lp;
  Result<runtime::Publisher<msg::ObstacleDistance>> dp_pub = ctx.advertise(msgs::topics::obstacle_distance);
  if (!dp_pub) return dp_pub.status();
  distance_pub_ = *dp_pub;
  Result<runtime::Publisher<msg::CollisionAnswer>> ap = ctx.advertise(msgs::topics::collision_answer);
  if (!ap) return ap.status();
  answer_pub_ = *ap;

  Status st = ctx.subscribe(msgs::topics::registered_cloud, kCloudDepth, [this](const msg::PointCloud& m) { on_cloud(m); });
  if (!st) return st;
  const bool truth = cfg->get_string("pose_source") == "ground_truth";
  st = ctx.subscribe(truth ? msgs::topics::gt_pose : msgs::topics::pose_highrate, kPoseDepth,
                     [this](const msg::PoseEstimate& m) { on_pose(m); });
  if (!st) return st;
  st = ctx.subscribe(msgs::topics::laser_scan, kScanDepth, [this](const msg::LaserScan& m) { on_scan(m); });
  if (!st) return st;
  st = ctx.subscribe(msgs::topics::sweep_encoder, kEncoderDepth, [this](const msg::EncoderAngle& m) { on_encoder(m); });
  if (!st) return st;
  st = ctx.subscribe(msgs::topics::collision_query, kQueryDepth, [this](const msg::CollisionQuery& m) { on_query(m); });
  if (!st) return st;
  return ctx.add_timer(period_ns_, [this](TimeNs now) { on_timer(now); });
}

void VelocityLimitsModule::on_pose(const msg::PoseEstimate& m) {
  const auto& p = m.position_m();
  const auto& q = m.orientation_q();
  const Eigen::Quaterniond quat(q[0], q[1], q[2], q[3]);
  if (!finite3(p) || !std::isfinite(quat.norm()) || quat.norm() < 0.5 || m.frame() != msg::FRAME_WORLD_ENU) return;
  have_pose_ = true;
  position_m_ = Eigen::Vector3d(p[0], p[1], p[2]);
  q_world_body_ = quat.normalized();
  yaw_rad_ = vl::yaw_of_rad(q_world_body_.w(), q_world_body_.x(), q_world_body_.y(), q_world_body_.z());
  last_arrival_ns_[kPose] = ctx_->clock().now_ns();
}

namespace {
// A sweep that moves less than this between two readings is not turning: a
// stalled motor may still dither by a count or two (4096 counts/rev: 1.5 mrad
// each), while a turning one moves ~0.12 rad per scan at 1 Hz.
constexpr double kStallMotion_rad = 0.005;

double angle_step_rad(double from_rad, double to_rad) {
  return std::fabs(std::remainder(to_rad - from_rad, 2.0 * std::numbers::pi));
}
}  // namespace

void VelocityLimitsModule::on_scan(const msg::LaserScan& scan) {
  last_arrival_ns_[kLaser] = ctx_->clock().now_ns();
  const bool still = angle_step_rad(scan.sweep_angle_start_rad(), scan.sweep_angle_end_rad()) < kStallMotion_rad;
  scan_same_run_ = still ? scan_same_run_ + 1 : 0;
}

void VelocityLimitsModule::on_encoder(const msg::EncoderAngle& enc) {
  if (!std::isfinite(enc.angle_rad())) return;  // not a valid reading
  last_arrival_ns_[kEncoder] = ctx_->clock().now_ns();
  const bool still = have_encoder_angle_ && angle_step_rad(last_encoder_angle_, enc.angle_rad()) < kStallMotion_rad;
  encoder_same_run_ = still ? encoder_same_run_ + 1 : 0;
  last_encoder_angle_ = enc.angle_rad();
  have_encoder_angle_ = true;
}

void VelocityLimitsModule::on_cloud(const msg::PointCloud& cloud) {
  const TimeNs now = ctx_->clock().now_ns();
  if (start_ns_ == 0) start_ns_ = now;
  if (cloud.frame() != msg::FRAME_WORLD_ENU || !finite3(cloud.sensor_origin_m())) {
    ++counters_.bad_clouds;
    ctx_->report_fault(runtime::Severity::kWarning, kFaultBadCloud, "cloud not in FRAME_WORLD_ENU: ignored");
    return;
  }
  last_arrival_ns_[kCloud] = now;
  ++counters_.clouds;
  // Map nodes come from the map's pool: LocalMap takes its PoolScope inside
  // each call, so nothing else (publishing, health) ever draws from it.
  // points_ is reserved to the cloud bound.
  points_.clear();
  std::int64_t max_dt_ns = 0;
  for (const msg::CloudPoint& p : cloud.points()) {
    if (!std::isfinite(p.x_m()) || !std::isfinite(p.y_m()) || !std::isfinite(p.z_m())) continue;
    vl::PointKind kind{};
    if (!kind_of(p.kind(), kind)) continue;
    points_.push_back({p.x_m(), p.y_m(), p.z_m(), kind});
    max_dt_ns = std::max<std::int64_t>(max_dt_ns, p.dt_ns());
  }
  const auto& so = cloud.sensor_origin_m();
  const Eigen::Vector3d origin(so[0], so[1], so[2]);
  newest_laser_sample_ns_ = std::max(newest_laser_sample_ns_, static_cast<TimeNs>(cloud.timestamp_sample()) + max_dt_ns);
  // Limits first, from the map so far plus this scan's returns (the occupied
  // distances are those of the map after the insert: LocalMap::
  // add_pending_returns); the insert, the slow part, is then off the
  // scan-to-limits path.
  compute_distances(origin);
  publish(now);
  map_->recentre(have_pose_ ? position_m_ : origin);
  const vl::InsertStats stats = map_->insert_scan(origin, points_);
  if (stats.status != last_insert_status_) {
    switch (stats.status) {
      case vl::InsertStatus::kOk:
      case vl::InsertStatus::kFreeSetFull: break;
      case vl::InsertStatus::kWindowShrunk:
        ++counters_.window_shrunk;
        ctx_->report_fault(runtime::Severity::kWarning, kFaultMapWindowShrunk, "map budget: window shrunk");
        break;
      case vl::InsertStatus::kBudgetFull:
        ++counters_.budget_full;
        ctx_->report_fault(runtime::Severity::kWarning, kFaultMapBudgetFull, "map budget full: updates skipped");
        break;
      case vl::InsertStatus::kPoolOverflow:
        ++counters_.pool_overflows;
        ctx_->report_fault(runtime::Severity::kError, kFaultMapPoolOverflow, "map pool overflow: nodes on the heap");
        break;
    }
    last_insert_status_ = stats.status;
  }
}

void VelocityLimitsModule::compute_distances(const Eigen::Vector3d& scan_origin_m) {
  if (!have_pose_) return;
  map_->sector_distances(position_m_, range_m_, sectors_);
  map_->vertical_distances(position_m_, range_m_, vl::kVerticalConeHalfAngleRad, water_z_, vertical_);
  map_->add_pending_returns(scan_origin_m, points_, position_m_, range_m_, vl::kVerticalConeHalfAngleRad, sectors_, vertical_);
  have_distances_ = true;
}

bool VelocityLimitsModule::update_causes(TimeNs now_ns) {
  std::array<bool, kCauses> now_active{};
  for (std::size_t c = kLaser; c <= kCloud; ++c) {
    now_active[c] = now_ns - std::max(last_arrival_ns_[c], start_ns_) > stale_after_ns_;
  }
  now_active[kSweepStall] = encoder_same_run_ >= stall_count_ || scan_same_run_ >= stall_count_;
  bool any = false;
  for (std::size_t c = 0; c < kCauses; ++c) {
    if (now_active[c] && !active_[c]) {
      ctx_->report_fault(runtime::Severity::kError, fault_code(static_cast<Cause>(c)), kCauseText[c]);
    }
    active_[c] = now_active[c];
    any = any || now_active[c];
  }
  if (any_active_ && !any) ctx_->clear_fault();
  any_active_ = any;
  return any;
}

void VelocityLimitsModule::fail_safe_limits() {
  limits_.max_speed_m_s().fill(0.0f);
  limits_.max_speed_up_m_s(0.0f);
  limits_.max_speed_down_m_s(0.0f);
  limits_.reason(msg::LIMIT_REASON_STALE_INPUT);
  limits_.fail_safe(true);
  distances_.distances_cm().fill(msg::OBSTACLE_DISTANCE_UNKNOWN);
  distances_.distance_up_cm(msg::OBSTACLE_DISTANCE_UNKNOWN);
  distances_.distance_down_cm(msg::OBSTACLE_DISTANCE_UNKNOWN);
}

void VelocityLimitsModule::publish(TimeNs now_ns) {
  const bool stale = update_causes(now_ns);
  if (stale || !have_distances_) {
    fail_safe_limits();
    ++counters_.fail_safe_published;
  } else {
    const double age_s = static_cast<double>(std::max<TimeNs>(0, now_ns - newest_laser_sample_ns_)) / 1e9;
    const double delay_s = reaction_s_ + age_s;
    const auto range_f = static_cast<float>(range_m_);
    // One direction: the three terms, which binds.
    const auto limit = [&](double d_occ, double d_unk, double d_extra, msg::LimitReason& why) {
      const double v_occ = std::min(d_occ < range_f ? vl::braking_limit_m_s(d_occ, cspace_m_, delay_s, accel_) : kInf,
                                    vl::braking_limit_m_s(d_extra, cspace_m_, delay_s, accel_));
      const double v_unk = vl::braking_limit_m_s(d_unk, cspace_m_, delay_s, accel_);
      const double v_det = detection_->lookup_m_s(std::min({range_m_, d_occ, d_extra}));
      double v = max_speed_;
      why = msg::LIMIT_REASON_NONE;
      if (v_occ < v) v = v_occ, why = msg::LIMIT_REASON_OBSTACLE;
      if (v_unk < v) v = v_unk, why = msg::LIMIT_REASON_DETECTION;
      if (v_det < v) v = v_det, why = msg::LIMIT_REASON_DETECTION;
      return v;
    };
    std::array<double, vl::kSectorCount> world_v{};
    std::array<msg::LimitReason, vl::kSectorCount> world_why{};
    for (std::size_t i = 0; i < vl::kSectorCount; ++i) {
      world_v[i] = limit(sectors_.occupied_m[i], sectors_.unknown_m[i], kInf, world_why[i]);
    }
    const std::uint16_t max_cm = distances_.max_distance_cm();
    const auto to_cm = [&](double occ_m, double unk_m) -> std::uint16_t {
      if (occ_m < range_m_) return static_cast<std::uint16_t>(std::clamp(std::lround(occ_m * kCmPerM), 0L, static_cast<long>(max_cm)));
      return unk_m < range_m_ ? msg::OBSTACLE_DISTANCE_UNKNOWN : static_cast<std::uint16_t>(max_cm + 1);
    };
    bool finite = true;
    std::array<std::size_t, 2> ws{};
    for (std::size_t j = 0; j < vl::kSectorCount; ++j) {
      const std::size_t n = vl::world_sectors_of_body_sector(yaw_rad_, j, ws);
      std::size_t bind = ws[0];
      double occ = sectors_.occupied_m[ws[0]], unk = sectors_.unknown_m[ws[0]];
      for (std::size_t k = 1; k < n; ++k) {
        if (world_v[ws[k]] < world_v[bind]) bind = ws[k];
        occ = std::min<double>(occ, sectors_.occupied_m[ws[k]]);
        unk = std::min<double>(unk, sectors_.unknown_m[ws[k]]);
      }
      limits_.max_speed_m_s()[j] = static_cast<float>(world_v[bind]);
      finite = finite && std::isfinite(world_v[bind]);
      if (j == 0) limits_.reason(world_why[bind]);
      distances_.distances_cm()[j] = to_cm(occ, unk);
    }
    msg::LimitReason why_v{};
    const double up = limit(vertical_.up_occupied_m, vertical_.up_unknown_m, kInf, why_v);
    const double height_m = position_m_.z() - water_z_;  // the water below is no obstacle, but it is there
    const double down = limit(vertical_.down_occupied_m, vertical_.down_unknown_m, height_m, why_v);
    limits_.max_speed_up_m_s(static_cast<float>(up));
    limits_.max_speed_down_m_s(static_cast<float>(down));
    distances_.distance_up_cm(to_cm(vertical_.up_occupied_m, vertical_.up_unknown_m));
    distances_.distance_down_cm(to_cm(vertical_.down_occupied_m, vertical_.down_unknown_m));
    limits_.fail_safe(false);
    if (!finite || !std::isfinite(up) || !std::isfinite(down)) {  // never publish a NaN: the module is at fault
      fail_safe_limits();
      limits_.reason(msg::LIMIT_REASON_MODULE_FAULT);
    }
  }
  limits_.timestamp_sample(static_cast<std::uint64_t>(newest_laser_sample_ns_));
  distances_.timestamp_sample(static_cast<std::uint64_t>(newest_laser_sample_ns_));
  if (const Status st = limits_pub_.publish(limits_); !st) {
    ctx_->report_fault(runtime::Severity::kError, kFaultPublish, "velocity_limits publish failed");
  }
  if (const Status st = distance_pub_.publish(distances_); !st) {
    ctx_->report_fault(runtime::Severity::kError, kFaultPublish, "obstacle_distance publish failed");
  }
  ++counters_.published;
  last_publish_ns_ = now_ns;
}

void VelocityLimitsModule::on_timer(TimeNs now_ns) {
  if (start_ns_ == 0) start_ns_ = now_ns - period_ns_;  // timers start one period after the first input
  if (now_ns - last_publish_ns_ >= period_ns_) {
    ++counters_.timer_published;
    publish(now_ns);
  } else {
    update_causes(now_ns);
  }
}

void VelocityLimitsModule::on_query(const msg::CollisionQuery& q) {
  ++counters_.queries;
  answer_.query_id(q.query_id());
  answer_.timestamp_sample(static_cast<std::uint64_t>(newest_laser_sample_ns_));
  answer_.min_distance_m(std::numeric_limits<double>::quiet_NaN());
  answer_.nearest_point_m().fill(std::numeric_limits<double>::quiet_NaN());
  answer_.unknown_fraction(std::numeric_limits<float>::quiet_NaN());
  const bool shape_ok = q.shape() == msg::COLLISION_SHAPE_SPHERE || q.shape() == msg::COLLISION_SHAPE_CAPSULE;
  const bool frame_ok = q.frame() == msg::FRAME_WORLD_ENU || (q.frame() == msg::FRAME_BODY_FRD && have_pose_);
  const bool capsule = q.shape() == msg::COLLISION_SHAPE_CAPSULE;
  if (!shape_ok || !frame_ok || !finite3(q.start_m()) || (capsule && !finite3(q.end_m())) ||
      !std::isfinite(q.radius_m()) || !(q.radius_m() > 0.0)) {
    answer_.result(msg::COLLISION_RESULT_INVALID);
  } else {
    Eigen::Vector3d a(q.start_m()[0], q.start_m()[1], q.start_m()[2]);
    Eigen::Vector3d b = capsule ? Eigen::Vector3d(q.end_m()[0], q.end_m()[1], q.end_m()[2]) : a;
    if (q.frame() == msg::FRAME_BODY_FRD) {
      a = position_m_ + q_world_body_ * a;
      b = position_m_ + q_world_body_ * b;
    }
    const vl::CollisionResult r = capsule ? checker_->segment(a, b, q.radius_m()) : checker_->sphere(a, q.radius_m());
    if (!r.collides) {
      answer_.result(msg::COLLISION_RESULT_FREE);
    } else if (q.unknown_is_occupied() || checker_->occupied_collides_fcl(a, b, q.radius_m())) {
      answer_.result(msg::COLLISION_RESULT_COLLISION);
    } else {
      answer_.result(msg::COLLISION_RESULT_UNKNOWN);  // only unobserved space is in the way
    }
    if (r.distance_m < checker_->max_distance_m()) answer_.min_distance_m(r.collides ? 0.0 : r.distance_m);
  }
  if (const Status st = answer_pub_.publish(answer_); !st) {
    ctx_->report_fault(runtime::Severity::kError, kFaultPublish, "collision_answer publish failed");
  }
}

}  // namespace rivermap::modules
