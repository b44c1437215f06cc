#include "modules/laser_registration/registration.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

namespace rivermap::modules {

namespace {
constexpr double kTwoPi = 2.0 * std::numbers::pi;
// The pose is looked up every kPoseStride steps (278 us) and interpolated
// linearly in between (position and rotation matrix): the pose source is
// itself piecewise linear over 5 ms, so this departs from a per-step lookup by
// well under a micrometre, at a sixteenth of the lookups (slerp + search).
constexpr std::size_t kPoseStride = 16;

// cos/sin of a0 + i * da by rotation: exact to ~1e-13 over a scan, and four
// multiplies per step instead of a sincos (the hot loop's largest cost).
struct AngleStepper {
  AngleStepper(double a0_rad, double da_rad)
      : c(std::cos(a0_rad)), s(std::sin(a0_rad)), cd(std::cos(da_rad)), sd(std::sin(da_rad)) {}
  void next() {
    const double c1 = c * cd - s * sd;
    s = s * cd + c * sd;
    c = c1;
  }
  double c, s, cd, sd;
};
}  // namespace

void laser_beam_body(const LaserGeometry& g, double sweep_rad, double mirror_rad, Eigen::Vector3d& origin_m,
                     Eigen::Vector3d& dir) {
  const Eigen::AngleAxisd t_w(sweep_rad, Eigen::Vector3d::UnitX());
  const Eigen::Vector3d d_laser(std::cos(mirror_rad), std::sin(mirror_rad), 0.0);
  origin_m = g.t_body_base_m + g.q_body_base * (t_w * g.t_base_laser_m);
  dir = g.q_body_base * (t_w * (g.q_base_laser * d_laser));
}

void PoseRing::reserve(std::size_t capacity) {
  buf_.assign(std::max<std::size_t>(capacity, 2), BodyPose{});
  clear();
}

bool PoseRing::push(const BodyPose& p) {
  if (buf_.empty() || (size_ > 0 && p.t_ns <= newest_ns())) return false;
  if (size_ < buf_.size()) {
    buf_[(head_ + size_) % buf_.size()] = p;
    ++size_;
  } else {
    buf_[head_] = p;  // overwrite the oldest
    head_ = (head_ + 1) % buf_.size();
  }
  return true;
}

bool PoseRing::at(TimeNs t_ns, Eigen::Vector3d& p_m, Eigen::Quaterniond& q) const {
  if (size_ == 0 || t_ns < oldest_ns() || t_ns > newest_ns()) return false;
  // First index whose time is >= t (binary search over the logical order).
  std::size_t lo = 0, hi = size_ - 1;
  while (lo < hi) {
    const std::size_t mid = (lo + hi) / 2;
    if (get(mid).t_ns < t_ns) lo = mid + 1; else hi = mid;
  }
  const BodyPose& b = get(lo);
  if (b.t_ns == t_ns || lo == 0) {
    p_m = b.p_m;
    q = b.q;
    return true;
  }
  const BodyPose& a = get(lo - 1);
  const double u = static_cast<double>(t_ns - a.t_ns) / static_cast<double>(b.t_ns - a.t_ns);
  p_m = a.p_m + u * (b.p_m - a.p_m);
  q = a.q.slerp(u, b.q);
  return true;
}

const char* scan_check_name(ScanCheck c) {
  switch (c) {
    case ScanCheck::kOk: return "ok";
    case ScanCheck::kEmpty: return "scan has no steps";
    case ScanCheck::kZeroAngleIncrement: return "scan angle_increment_rad <= 0 or not finite";
    case ScanCheck::kZeroTimeIncrement: return "scan time_increment_ns is 0";
    case ScanCheck::kSizeMismatch: return "scan intensities and ranges sizes differ";
    case ScanCheck::kBadSweepAngle: return "scan sweep angle NaN or outside [0, 2pi)";
    case ScanCheck::kBadAngles: return "scan angle_min or range limits not finite";
    case ScanCheck::kNoTimestamp: return "scan timestamp_sample unknown";
  }
  return "?";
}

ScanCheck check_scan(const msg::LaserScan& scan) {
  const std::size_t n = scan.ranges_m().size();
  if (n == 0) return ScanCheck::kEmpty;
  if (!(std::isfinite(scan.angle_increment_rad()) && scan.angle_increment_rad() > 0.0f)) {
    return ScanCheck::kZeroAngleIncrement;
  }
  if (scan.time_increment_ns() == 0) return ScanCheck::kZeroTimeIncrement;
  if (!scan.intensities().empty() && scan.intensities().size() != n) return ScanCheck::kSizeMismatch;
  const auto sweep_ok = [](float a) { return std::isfinite(a) && a >= 0.0f && a < static_cast<float>(kTwoPi) + 1e-6f; };
  if (!sweep_ok(scan.sweep_angle_start_rad()) || !sweep_ok(scan.sweep_angle_end_rad())) return ScanCheck::kBadSweepAngle;
  if (!std::isfinite(scan.angle_min_rad()) || !std::isfinite(scan.range_min_m()) || !std::isfinite(scan.range_max_m())) {
    return ScanCheck::kBadAngles;
  }
  if (scan.timestamp_sample() == 0) return ScanCheck::kNoTimestamp;
  return ScanCheck::kOk;
}

double unwrap_sweep_end(double start_rad, double end_rad) { return end_rad < start_rad ? end_rad + kTwoPi : end_rad; }

RegisterResult register_scan(const msg::LaserScan& scan, const LaserGeometry& geometry, double sweep_start_rad,
                             double sweep_end_rad, PoseAt pose_at, const RegistrationFilter& filter,
                             msg::PointCloud& out, RegistrationCounts& counts) {
  counts = RegistrationCounts{};
  std::vector<msg::CloudPoint>& points = out.points();
  points.clear();
  out.frame(msg::FRAME_WORLD_ENU);
  out.scan_seq(scan.scan_seq());
  out.timestamp_sample(scan.timestamp_sample());
  if (check_scan(scan) != ScanCheck::kOk) return RegisterResult::kBadScan;

  const std::vector<float>& ranges = scan.ranges_m();
  const std::vector<float>& intensities = scan.intensities();
  const std::size_t n = ranges.size();
  const TimeNs t0 = scan.timestamp_sample();
  const TimeNs dt = scan.time_increment_ns();
  const double s0 = sweep_start_rad;
  const double s1 = unwrap_sweep_end(sweep_start_rad, sweep_end_rad);
  const double ds = n > 1 ? (s1 - s0) / static_cast<double>(n - 1) : 0.0;

  Eigen::Vector3d p;
  Eigen::Quaterniond q;
  if (!pose_at(t0, p, q)) {
    counts.no_pose = static_cast<std::uint32_t>(n);
    return RegisterResult::kNoPose;
  }
  {
    // Laser origin in the world at the first step: consumers cast rays from
    // here (it moves ~2-8 cm during a scan at 1-4 m/s).
    const Eigen::AngleAxisd t_w(s0, Eigen::Vector3d::UnitX());
    const Eigen::Vector3d o =
        p + q * (geometry.t_body_base_m + geometry.q_body_base * (t_w * geometry.t_base_laser_m));
    out.sensor_origin_m({o.x(), o.y(), o.z()});
  }

  const Eigen::Matrix3d r_m = geometry.q_base_laser.toRotationMatrix();
  const Eigen::Vector3d lx = r_m.col(0), ly = r_m.col(1);  // T_m applied to the laser's x and y axes
  const Eigen::Vector3d& t_m = geometry.t_base_laser_m;
  const Eigen::Matrix3d r_bb = geometry.q_body_base.toRotationMatrix();
  const Eigen::Vector3d& t_bb = geometry.t_body_base_m;
  const double r_near = std::max(filter.min_range_m, static_cast<double>(scan.range_min_m()));
  const double r_far = std::min(filter.max_range_m, static_cast<double>(scan.range_max_m()));
  const double z_water = filter.water_plane_z_m + filter.water_band_m;
  const bool has_intensity = !intensities.empty();
  if (points.capacity() < n) points.reserve(n);  // the module reserves in configure: never here

  std::size_t key_a = 0, key_b = 0;
  bool key_ok = false;
  Eigen::Vector3d pa, dp;
  Eigen::Matrix3d ra, dr;
  AngleStepper mirror(static_cast<double>(scan.angle_min_rad()), static_cast<double>(scan.angle_increment_rad()));
  AngleStepper sweep(s0, ds);
  for (std::size_t i = 0; i < n; ++i, mirror.next(), sweep.next()) {
    double r = static_cast<double>(ranges[i]);
    msg::PointKind kind = msg::POINT_RETURN;
    if (std::isnan(r)) {
      ++counts.errors;  // no measurement: neither an obstacle nor free space
      continue;
    } else if (std::isinf(r)) {
      ++counts.no_return;
      if (!filter.free_rays || r < 0) continue;
      r = filter.no_return_free_m;
      kind = msg::POINT_NO_RETURN;
    } else if (r < r_near) {
      ++counts.too_near;
      continue;
    } else if (r > r_far) {
      ++counts.too_far;
      continue;
    }
    if (i >= key_b) {  // next pose segment [key_a, key_b]
      key_a = (i / kPoseStride) * kPoseStride;
      key_b = std::min(key_a + kPoseStride, n - 1);
      Eigen::Quaterniond qa, qb;
      Eigen::Vector3d pb;
      key_ok = pose_at(t0 + static_cast<TimeNs>(key_a) * dt, pa, qa) && pose_at(t0 + static_cast<TimeNs>(key_b) * dt, pb, qb);
      if (key_ok) {
        ra = qa.toRotationMatrix();
        dr = qb.toRotationMatrix() - ra;
        dp = pb - pa;
      }
      if (key_b == key_a) key_b = n;  // single step scan
    }
    if (!key_ok) { ++counts.no_pose; continue; }
    const double u = key_b > key_a && key_b < n ? static_cast<double>(i - key_a) / static_cast<double>(key_b - key_a) : 0.0;
    // T_m T_s P_r, then T_w (about base +x), then the base into the body.
    const Eigen::Vector3d a = t_m + r * (mirror.c * lx + mirror.s * ly);
    const Eigen::Vector3d base(a.x(), sweep.c * a.y() - sweep.s * a.z(), sweep.s * a.y() + sweep.c * a.z());
    const Eigen::Vector3d w = pa + u * dp + (ra + u * dr) * (t_bb + r_bb * base);
    if (kind == msg::POINT_RETURN && filter.drop_water && w.z() < z_water) {
      ++counts.water;
      if (!filter.free_rays) continue;
      kind = msg::POINT_WATER;
    }
    points.emplace_back();
    msg::CloudPoint& cp = points.back();
    cp.x_m(static_cast<float>(w.x()));
    cp.y_m(static_cast<float>(w.y()));
    cp.z_m(static_cast<float>(w.z()));
    cp.intensity(has_intensity ? intensities[i] : std::numeric_limits<float>::quiet_NaN());
    cp.dt_ns(static_cast<std::int32_t>(static_cast<TimeNs>(i) * dt));
    cp.kind(kind);
    if (kind == msg::POINT_RETURN) {
      ++counts.registered;
    } else {
      ++counts.free_points;
    }
  }
  return RegisterResult::kOk;
}

}  // namespace rivermap::modules
