#include "modules/state_estimator/state_estimator.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "modules/state_estimator/pose_graph.hpp"
#include "modules/state_estimator/se3.hpp"

namespace rivermap::modules {

namespace se = state_estimator;

namespace {
constexpr std::size_t kVoDepth = 8;
constexpr std::size_t kImuDepth = 64;
constexpr std::size_t kGpsDepth = 4;
constexpr std::size_t kAltimeterDepth = 8;
constexpr double kNsPerS = 1e9;
constexpr double kGravity_m_s2 = 9.80665;
constexpr double kEarthRadius_m = 6378137.0;  // equirectangular about the origin
constexpr double kPi = 3.14159265358979323846;
constexpr double kDegToRad = kPi / 180.0;
constexpr double kMinQuatNorm = 0.5;
constexpr double kStartAccelWindowS = 0.2;  // [s] accelerometer mean for the first node's attitude
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

bool finite(const double* v, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i)
    if (!std::isfinite(v[i])) return false;
  return true;
}

double seconds(std::int64_t ns) { return static_cast<double>(ns) / kNsPerS; }
}  // namespace

Status StateEstimator::configure(runtime::ModuleContext& ctx) {
  ctx_ = &ctx;
  Result<config::Section> cfg = ctx.config().section("state_estimator", kParams);
  if (!cfg) return cfg.status();
  use_imu_ = cfg->get_bool("use_imu");
  use_gps_ = cfg->get_bool("use_gps");
  use_altimeter_ = cfg->get_bool("use_altimeter");
  gps_period_s_ = cfg->get_double("gps_period_s");
  gps_max_age_s_ = cfg->get_double("gps_max_age_s");
  gps_max_age_unmoved_s_ = std::min(gps_max_age_s_, cfg->get_double("gps_max_age_unmoved_s"));
  gps_velocity_sigma_m_s_ = cfg->get_double("gps_velocity_sigma_m_s");
  origin_lat_rad_ = cfg->get_double("origin_latitude_deg") * kDegToRad;
  origin_lon_rad_ = cfg->get_double("origin_longitude_deg") * kDegToRad;
  origin_alt_m_ = cfg->get_double("origin_altitude_m");
  const auto lever = cfg->get_doubles("gps_lever_arm_m");
  gps_lever_m_ = Eigen::Vector3d(lever[0], lever[1], lever[2]);
  gps_sigma_m_ = cfg->get_double("gps_sigma_m");
  water_level_z_m_ = cfg->get_double("water_level_z_m");
  altimeter_sigma_m_ = cfg->get_double("altimeter_sigma_m");
  altimeter_max_age_s_ = cfg->get_double("altimeter_max_age_s");
  inclinometer_sigma_rad_ = cfg->get_double("inclinometer_sigma_rad");
  accel_tolerance_m_s2_ = cfg->get_double("accel_tolerance_m_s2");
  max_imu_gap_s_ = cfg->get_double("max_imu_gap_s");

  se::GyroPreintegrationConfig pc;
  pc.gyro_noise_density_rad_s_sqrt_hz = cfg->get_double("gyro_noise_density_rad_s_sqrt_hz");
  pc.max_dt_s = max_imu_gap_s_;
  if (Status st = se::GyroPreintegrator::validate(pc); !st) return st;
  preint_ = se::GyroPreintegrator(pc);

  se::SlidingWindowConfig wc;
  wc.window_nodes = static_cast<int>(cfg->get_int("window_nodes"));
  wc.lm.max_iterations = static_cast<int>(cfg->get_int("max_iterations"));
  wc.bias_random_walk_rad_s2_sqrt_hz = cfg->get_double("gyro_bias_walk_rad_s2_sqrt_hz");
  wc.start_bias_sigma_rad_s = cfg->get_double("gyro_bias_sigma_rad_s");
  wc.start_yaw_sigma_rad = cfg->get_double("start_yaw_sigma_rad");
  wc.start_position_sigma_m = cfg->get_double("start_position_sigma_m");
  wc.gps_relock_fixes = static_cast<int>(cfg->get_int("gps_relock_fixes"));
  wc.gps_relock_span_s = cfg->get_double("gps_relock_span_s");
  constexpr se::LossKind kLosses[] = {se::LossKind::kNone, se::LossKind::kHuber, se::LossKind::kCauchy};
  wc.vo_loss = se::RobustLoss{kLosses[cfg->get_enum_index("vo_loss")], cfg->get_double("vo_loss_scale")};
  wc.gps_loss = se::RobustLoss{se::LossKind::kCauchy, cfg->get_double("gps_loss_scale")};
  wc_rejected_weight_ = wc.rejected_weight;
  if (Status st = window_.configure(wc); !st) {
    return Status(ErrorCode::kConfig, "state_estimator: " + st.message());
  }
  imu_ring_.assign(static_cast<std::size_t>(cfg->get_int("imu_ring")), ImuSample{});

  Result<runtime::Publisher<msg::PoseEstimate>> pp = ctx.advertise(msgs::topics::pose);
  if (!pp) return pp.status();
  pose_pub_ = *pp;
  Result<runtime::Publisher<msg::PoseEstimate>> hp = ctx.advertise(msgs::topics::pose_highrate);
  if (!hp) return hp.status();
  highrate_pub_ = *hp;
  if (Status st = ctx.subscribe(msgs::topics::visual_odometry, kVoDepth, [this](const msg::VisualOdometry& m) { on_vo(m); });
      !st) {
    return st;
  }
  if (Status st = ctx.subscribe(msgs::topics::imu, kImuDepth, [this](const msg::Imu& m) { on_imu(m); }); !st) return st;
  if (Status st = ctx.subscribe(msgs::topics::gps, kGpsDepth, [this](const msg::GpsFix& m) { on_gps(m); }); !st) {
    return st;
  }
  return ctx.subscribe(msgs::topics::altimeter, kAltimeterDepth, [this](const msg::Altimeter& m) { on_altimeter(m); });
}

void StateEstimator::fault(runtime::Severity s, std::uint16_t code, const char* text) { ctx_->report_fault(s, code, text); }

const StateEstimator::ImuSample& StateEstimator::imu_at(std::size_t i) const {
  return imu_ring_[(imu_head_ + i) % imu_ring_.size()];
}

void StateEstimator::on_imu(const msg::Imu& m) {
  ++counters_.imu;
  if (!finite(m.angular_velocity_rad_s().data(), 3) || !finite(m.linear_acceleration_m_s2().data(), 3)) {
    ++counters_.imu_bad;
    fault(runtime::Severity::kWarning, kFaultBadInput, "imu sample not finite: dropped");
    return;
  }
  const auto t = static_cast<std::int64_t>(m.timestamp_sample());
  if (imu_count_ > 0 && t <= imu_at(imu_count_ - 1).t_ns) {
    ++counters_.imu_out_of_order;
    fault(runtime::Severity::kWarning, kFaultTime, "imu sample out of order: dropped");
    return;
  }
  ImuSample s;
  s.t_ns = t;
  s.gyro = Eigen::Vector3d(m.angular_velocity_rad_s()[0], m.angular_velocity_rad_s()[1], m.angular_velocity_rad_s()[2]);
  s.accel = Eigen::Vector3d(m.linear_acceleration_m_s2()[0], m.linear_acceleration_m_s2()[1],
                            m.linear_acceleration_m_s2()[2]);
  if (imu_count_ == imu_ring_.size()) {
    imu_head_ = (imu_head_ + 1) % imu_ring_.size();
    --imu_count_;
  }
  imu_ring_[(imu_head_ + imu_count_) % imu_ring_.size()] = s;
  ++imu_count_;
  publish_highrate(s);
}

void StateEstimator::on_gps(const msg::GpsFix& m) {
  ++counters_.gps;
  if (m.fix_type() == msg::GPS_FIX_NONE) return;  // an outage, not a fault
  if (!std::isfinite(m.latitude_deg()) || !std::isfinite(m.longitude_deg()) || !std::isfinite(m.altitude_m())) {
    ++counters_.gps_bad;
    fault(runtime::Severity::kWarning, kFaultBadInput, "gps fix not finite: dropped");
    return;
  }
  const auto t = static_cast<std::int64_t>(m.timestamp_sample());
  if (t <= last_fix_ns_) {
    ++counters_.gps_bad;
    fault(runtime::Severity::kWarning, kFaultTime, "gps fix out of order: dropped");
    return;
  }
  last_fix_ns_ = t;
  Fix f;
  f.t_ns = t;
  const double lat = m.latitude_deg() * kDegToRad;
  const double lon = m.longitude_deg() * kDegToRad;
  f.p_world = Eigen::Vector3d((lon - origin_lon_rad_) * kEarthRadius_m * std::cos(origin_lat_rad_),
                              (lat - origin_lat_rad_) * kEarthRadius_m, m.altitude_m() - origin_alt_m_);
  const auto& c = m.position_covariance_m2();
  if (finite(c.data(), c.size())) {
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < 3; ++k) f.cov(r, k) = c[static_cast<std::size_t>(r * 3 + k)];
  } else {
    f.cov = Eigen::Matrix3d::Identity() * gps_sigma_m_ * gps_sigma_m_;
  }
  const auto& v = m.velocity_enu_m_s();
  f.has_velocity = std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]);
  f.v_world = f.has_velocity ? Eigen::Vector3d(v[0], v[1], v[2]) : Eigen::Vector3d::Zero();
  fixes_[(fix_head_ + fix_count_) % kFixRing] = f;
  if (fix_count_ < kFixRing) {
    ++fix_count_;
  } else {
    fix_head_ = (fix_head_ + 1) % kFixRing;
  }
}

void StateEstimator::on_altimeter(const msg::Altimeter& m) {
  ++counters_.altimeter;
  if (std::isnan(m.height_above_water_m())) return;  // NaN = no echo (altimeter.idl)
  if (!std::isfinite(m.height_above_water_m()) || !(m.height_above_water_m() >= 0.0f)) {
    ++counters_.altimeter_bad;
    fault(runtime::Severity::kWarning, kFaultBadInput, "altimeter height infinite or negative: dropped");
    return;
  }
  const auto t = static_cast<std::int64_t>(m.timestamp_sample());
  if (t <= alt_t_ns_) {
    ++counters_.altimeter_bad;
    fault(runtime::Severity::kWarning, kFaultTime, "altimeter echo out of order: dropped");
    return;
  }
  alt_t_ns_ = t;
  alt_height_m_ = m.height_above_water_m();
  alt_var_m2_ = std::isfinite(m.variance_m2()) && m.variance_m2() > 0.0f ? m.variance_m2()
                                                                          : altimeter_sigma_m_ * altimeter_sigma_m_;
}

bool StateEstimator::integrate_imu(std::int64_t t0, std::int64_t t1, Eigen::Vector3d& mean_accel) {
  preint_.reset(window_.size() > 0 ? window_.newest_bias_rad_s() : Eigen::Vector3d::Zero());
  mean_accel.setZero();
  if (imu_count_ < 2 || imu_at(0).t_ns > t0 || imu_at(imu_count_ - 1).t_ns < t1) return false;
  // Sample i holds the rate over [t_i, t_{i+1}); split at t0 and t1.
  double weight_s = 0.0;
  for (std::size_t i = 0; i + 1 < imu_count_; ++i) {
    const ImuSample& a = imu_at(i);
    const ImuSample& b = imu_at(i + 1);
    if (b.t_ns <= t0) continue;
    if (a.t_ns >= t1) break;
    if (seconds(b.t_ns - a.t_ns) > max_imu_gap_s_) {
      ++counters_.imu_gaps;
      fault(runtime::Severity::kWarning, kFaultTime, "imu gap: no gyro edge for this node");
      return false;
    }
    const std::int64_t lo = std::max(a.t_ns, t0);
    const std::int64_t hi = std::min(b.t_ns, t1);
    if (hi <= lo) continue;
    const double dt_s = seconds(hi - lo);
    if (!preint_.add(a.gyro, dt_s)) return false;
    mean_accel += a.accel * dt_s;
    weight_s += dt_s;
  }
  if (weight_s <= 0.0) return false;
  mean_accel /= weight_s;
  return true;
}

void StateEstimator::fill_vo(const msg::VisualOdometry& m, se::NodeInput& in) {
  in.vo.active = false;
  const auto prev = static_cast<std::int64_t>(m.timestamp_sample_prev_ns());
  if (m.status() != msg::VO_STATUS_OK || window_.size() == 0) return;
  se::Se3 z;
  z.t_m = Eigen::Vector3d(m.translation_m()[0], m.translation_m()[1], m.translation_m()[2]);
  z.q = Eigen::Quaterniond(m.rotation_q()[0], m.rotation_q()[1], m.rotation_q()[2], m.rotation_q()[3]);
  z.q.normalize();
  // The reference node: the newest, or an older one when failed frames
  // kept the VO's reference (the edge to the newest is then derived).
  int ref = -1;
  for (int i = window_.size() - 1; i >= 0; --i) {
    if (window_.node_time_ns(i) == prev) {
      ref = i;
      break;
    }
  }
  if (ref < 0) return;  // the reference left the window (or never was a node)
  se::Se3 rel = z;
  if (ref != window_.size() - 1) {
    const se::Se3 t_ref{window_.node_orientation(ref), window_.node_position_m(ref)};
    const se::Se3 t_new{window_.newest_orientation(), window_.newest_position_m()};
    rel = (t_ref.inverse() * t_new).inverse() * z;
    ++counters_.vo_bridged;
  }
  // The VO covariance is a left perturbation in body_prev; the residual
  // E = Z^-1 (T_i^-1 T_j) is on the right: rotate both blocks by R^T.
  Eigen::Matrix<double, 6, 6> c;
  for (int r = 0; r < 6; ++r)
    for (int k = 0; k < 6; ++k) c(r, k) = m.covariance()[static_cast<std::size_t>(r * 6 + k)];
  const Eigen::Matrix3d rt = z.q.toRotationMatrix().transpose();
  Eigen::Matrix<double, 6, 6> a = Eigen::Matrix<double, 6, 6>::Zero();
  a.topLeftCorner<3, 3>() = rt;
  a.bottomRightCorner<3, 3>() = rt;
  const Eigen::Matrix<double, 6, 6> cr = a * c * a.transpose();
  if (!se::sqrt_information_from_covariance<6>(cr, in.vo.sqrt_information)) {
    fault(runtime::Severity::kWarning, kFaultBadInput, "visual odometry covariance not positive definite: no VO edge");
    return;
  }
  in.vo.translation_m = rel.t_m;
  in.vo.rotation = rel.q;
  in.vo.active = true;
}

void StateEstimator::attach_gps(std::int64_t t_ns, se::NodeInput& in) {
  in.gps.active = false;
  if (!use_gps_) return;
  // The newest unused fix at or before the node, not too old (a fix that
  // can be moved to the node's time may be older).
  Fix* best = nullptr;
  for (std::size_t i = 0; i < fix_count_; ++i) {
    Fix& f = fixes_[(fix_head_ + i) % kFixRing];
    if (f.t_ns > t_ns || f.t_ns <= last_fix_used_ns_ || f.consumed) continue;
    if (seconds(t_ns - f.t_ns) > (f.has_velocity ? gps_max_age_s_ : gps_max_age_unmoved_s_)) {
      f.consumed = true;
      ++counters_.gps_too_old;
      continue;
    }
    if (best == nullptr || f.t_ns > best->t_ns) best = &f;
  }
  if (best == nullptr) return;
  if (gps_period_s_ > 0.0 && last_fix_used_ns_ >= 0 && seconds(best->t_ns - last_fix_used_ns_) < gps_period_s_) return;
  best->consumed = true;
  last_fix_used_ns_ = best->t_ns;
  // At the node's time: a fix that waited age_s for the node is moved along
  // its velocity, whose error grows the covariance (one sigma per axis).
  const double age_s = seconds(t_ns - best->t_ns);
  Eigen::Vector3d p_world = best->p_world;
  Eigen::Matrix3d cov = best->cov;
  if (best->has_velocity && age_s > 0.0) {
    p_world += best->v_world * age_s;
    const double sigma_m = gps_velocity_sigma_m_s_ * age_s;
    cov += Eigen::Matrix3d::Identity() * (sigma_m * sigma_m);
    ++counters_.gps_moved;
  }
  if (!se::sqrt_information_from_covariance<3>(cov, in.gps.sqrt_information)) {
    ++counters_.gps_bad;
    fault(runtime::Severity::kWarning, kFaultBadInput, "gps covariance not positive definite: dropped");
    return;
  }
  in.gps.antenna_position_world_m = p_world;
  in.gps.lever_arm_body_m = gps_lever_m_;
  in.gps.active = true;
}

void StateEstimator::attach_altimeter(std::int64_t t_ns, se::NodeInput& in) {
  in.altimeter.active = false;
  if (!use_altimeter_ || alt_t_ns_ < 0 || std::abs(seconds(t_ns - alt_t_ns_)) > altimeter_max_age_s_) return;
  in.altimeter.height_above_water_m = alt_height_m_;
  in.altimeter.water_level_z_m = water_level_z_m_;
  in.altimeter.lever_arm_body_m.setZero();
  in.altimeter.sqrt_information = 1.0 / std::sqrt(alt_var_m2_);
  in.altimeter.active = true;
  ++counters_.altimeter_used;
}

void StateEstimator::on_vo(const msg::VisualOdometry& m) {
  const auto t = static_cast<std::int64_t>(m.timestamp_sample());
  if (!finite(m.translation_m().data(), 3) || !finite(m.rotation_q().data(), 4) ||
      !finite(m.covariance().data(), m.covariance().size())) {
    ++counters_.vo_dropped;
    fault(runtime::Severity::kWarning, kFaultBadInput, "visual odometry not finite: dropped");
    return;
  }
  const double qn = std::sqrt(m.rotation_q()[0] * m.rotation_q()[0] + m.rotation_q()[1] * m.rotation_q()[1] +
                              m.rotation_q()[2] * m.rotation_q()[2] + m.rotation_q()[3] * m.rotation_q()[3]);
  if (qn < kMinQuatNorm) {
    ++counters_.vo_dropped;
    fault(runtime::Severity::kWarning, kFaultBadInput, "visual odometry rotation not a unit quaternion: dropped");
    return;
  }
  if (window_.size() > 0 && t <= window_.newest_time_ns()) {
    ++counters_.vo_dropped;
    fault(runtime::Severity::kWarning, kFaultTime, "visual odometry out of order: dropped");
    return;
  }
  se::NodeInput in;
  in.t_ns = t;
  fill_vo(m, in);
  const bool vo_ok = m.status() == msg::VO_STATUS_OK;
  if (vo_ok) {
    ++counters_.vo_ok;
    if (vo_fault_active_) {
      ctx_->clear_fault();
      vo_fault_active_ = false;
    }
  } else {
    ++counters_.vo_failed;
    fault(runtime::Severity::kWarning, kFaultVoFailed, "visual odometry failed: IMU and GPS carry on");
    vo_fault_active_ = true;
  }
  if (use_imu_) {
    // The gyro edge from the newest node, and the inclinometer from the mean
    // specific force of the interval (at the first node: of the last 0.2 s),
    // when it is about g (unaccelerated).
    Eigen::Vector3d mean_accel = Eigen::Vector3d::Zero();
    bool have_accel = false;
    if (window_.size() > 0) {
      have_accel = integrate_imu(window_.newest_time_ns(), t, mean_accel);
      if (have_accel && preint_.fill_measurement(in.gyro)) ++counters_.gyro_edges;
    } else {
      // First node: the mean over the samples of the last start window
      // (one sample alone carries the accelerometer's noise).
      int n = 0;
      for (std::size_t i = imu_count_; i-- > 0;) {
        const ImuSample& smp = imu_at(i);
        if (smp.t_ns > t) continue;
        if (seconds(t - smp.t_ns) > kStartAccelWindowS) break;
        mean_accel += smp.accel;
        ++n;
      }
      if (n > 0) {
        mean_accel /= n;
        have_accel = true;
      }
    }
    if (have_accel && std::abs(mean_accel.norm() - kGravity_m_s2) <= accel_tolerance_m_s2_ &&
        in.gravity.set_from_specific_force(mean_accel)) {
      in.gravity.sqrt_information = Eigen::Matrix2d::Identity() / inclinometer_sigma_rad_;
      in.gravity.active = true;
      ++counters_.inclinometer;
    }
  }
  attach_gps(t, in);
  attach_altimeter(t, in);
  if (window_.size() == 0) {
    // Start level in FRD (body z down, heading east: yaw is left to GPS),
    // tilted onto the measured gravity direction when there is one.
    const Eigen::Quaterniond level(Eigen::AngleAxisd(kPi, Eigen::Vector3d::UnitX()));
    Eigen::Quaterniond start = level;
    if (in.gravity.active) {
      start = level * Eigen::Quaterniond::FromTwoVectors(in.gravity.gravity_direction_body(), Eigen::Vector3d::UnitZ());
    }
    window_.set_start_orientation(start);
  }

  Result<se::WindowUpdateReport> r = window_.add_node(in);
  if (!r) {
    ++counters_.solver_failures;
    fault(runtime::Severity::kError, kFaultSolver, "state window not solvable: restarted empty");
    window_.reset();
    have_state_ = false;
    return;
  }
  ++counters_.nodes;
  if (in.gps.active) {
    if (r->gps_gated) {
      ++counters_.gps_gated;
      fault(runtime::Severity::kInfo, kFaultGpsRejected, "gps fix rejected by the innovation gate");
    } else {
      ++counters_.gps_used;
    }
    if (r->gps_relocked) {
      ++counters_.gps_relocked;
      fault(runtime::Severity::kWarning, kFaultGpsRelocked, "gps gate lock-out: window re-anchored on the fix");
    }
  }
  if (r->gps_downweighted > 0) ++counters_.gps_downweighted;
  if (r->newest_vo_weight < wc_rejected_weight_) {
    ++counters_.vo_downweighted;
    fault(runtime::Severity::kInfo, kFaultVoRejected, "visual odometry edge down-weighted by its robust loss");
  }
  // Velocity from the last edge (world).
  if (window_.size() >= 2) {
    const int n = window_.size();
    const double dt_s = seconds(window_.node_time_ns(n - 1) - window_.node_time_ns(n - 2));
    if (dt_s > 0.0) velocity_m_s_ = (window_.node_position_m(n - 1) - window_.node_position_m(n - 2)) / dt_s;
  } else {
    velocity_m_s_.setZero();
  }
  publish_pose(t);
  restart_highrate();
}

void StateEstimator::publish_pose(std::int64_t t_ns) {
  msg::PoseEstimate& p = pose_;
  p.timestamp_sample(static_cast<std::uint64_t>(t_ns));
  p.source(msg::POSE_SOURCE_ESTIMATOR);
  p.frame(msg::FRAME_WORLD_ENU);
  const Eigen::Vector3d pos = window_.newest_position_m();
  const Eigen::Quaterniond q = window_.newest_orientation();
  p.position_m({pos.x(), pos.y(), pos.z()});
  p.orientation_q({q.w(), q.x(), q.y(), q.z()});
  p.velocity_m_s({velocity_m_s_.x(), velocity_m_s_.y(), velocity_m_s_.z()});
  const Eigen::Vector3d rate =
      imu_count_ > 0 ? Eigen::Vector3d(imu_at(imu_count_ - 1).gyro - window_.newest_bias_rad_s()) : Eigen::Vector3d(kNaN, kNaN, kNaN);
  p.angular_velocity_rad_s({rate.x(), rate.y(), rate.z()});
  // Local (body) tangent -> world: position R dt, rotation R dtheta.
  const Eigen::Matrix3d r = q.toRotationMatrix();
  Eigen::Matrix<double, 6, 6> a = Eigen::Matrix<double, 6, 6>::Zero();
  a.topLeftCorner<3, 3>() = r;
  a.bottomRightCorner<3, 3>() = r;
  const Eigen::Matrix<double, 6, 6> cw = a * window_.newest_covariance() * a.transpose();
  for (int i = 0; i < 6; ++i)
    for (int k = 0; k < 6; ++k) p.pose_covariance()[static_cast<std::size_t>(i * 6 + k)] = cw(i, k);
  p.velocity_covariance_m2_s2().fill(kNaN);
  if (Status st = pose_pub_.publish(p); !st) {
    fault(runtime::Severity::kError, kFaultPublish, "pose publish failed");
    return;
  }
  ++counters_.poses;
}

void StateEstimator::restart_highrate() {
  have_state_ = true;
  hr_t_ns_ = window_.newest_time_ns();
  hr_q_ = window_.newest_orientation();
  hr_p_m_ = window_.newest_position_m();
  // Catch up over the samples newer than the node (the VO's latency).
  const Eigen::Vector3d bias = window_.newest_bias_rad_s();
  for (std::size_t i = 0; i + 1 < imu_count_; ++i) {
    const ImuSample& a = imu_at(i);
    const ImuSample& b = imu_at(i + 1);
    if (b.t_ns <= hr_t_ns_) continue;
    const std::int64_t lo = std::max(a.t_ns, hr_t_ns_);
    const double dt_s = seconds(b.t_ns - lo);
    if (dt_s <= 0.0 || dt_s > max_imu_gap_s_) continue;
    hr_q_ = (hr_q_ * se::so3_exp((a.gyro - bias) * dt_s)).normalized();
    hr_p_m_ += velocity_m_s_ * dt_s;
    hr_t_ns_ = b.t_ns;
  }
}

void StateEstimator::publish_highrate(const ImuSample& s) {
  if (!have_state_ || s.t_ns <= hr_t_ns_ || imu_count_ < 2) return;
  const ImuSample& prev = imu_at(imu_count_ - 2);
  const double dt_s = seconds(s.t_ns - std::max(prev.t_ns, hr_t_ns_));
  if (dt_s <= 0.0 || dt_s > max_imu_gap_s_) {
    hr_t_ns_ = s.t_ns;  // a gap: hold the attitude, do not integrate over it
    return;
  }
  const Eigen::Vector3d bias = window_.newest_bias_rad_s();
  hr_q_ = (hr_q_ * se::so3_exp((prev.gyro - bias) * dt_s)).normalized();
  hr_p_m_ += velocity_m_s_ * dt_s;
  hr_t_ns_ = s.t_ns;
  msg::PoseEstimate& p = highrate_;
  p = pose_;
  p.timestamp_sample(static_cast<std::uint64_t>(s.t_ns));
  p.source(msg::POSE_SOURCE_IMU_PROPAGATED);
  p.position_m({hr_p_m_.x(), hr_p_m_.y(), hr_p_m_.z()});
  p.orientation_q({hr_q_.w(), hr_q_.x(), hr_q_.y(), hr_q_.z()});
  const Eigen::Vector3d rate = s.gyro - bias;
  p.angular_velocity_rad_s({rate.x(), rate.y(), rate.z()});
  if (Status st = highrate_pub_.publish(p); !st) {
    fault(runtime::Severity::kError, kFaultPublish, "pose_highrate publish failed");
    return;
  }
  ++counters_.highrate;
}

}  // namespace rivermap::modules
