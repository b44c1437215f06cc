// Pure geometry of laser registration (paper eq. 1 plus deskew), shared by
// the laser_registration module and the calibration tool. No allocation
// outside PoseRing::reserve().
//
//   P_body  = T_bb T_w(s(t)) T_m T_s(m_i) P_r        (eq. 1, then base -> body)
//   P_world = p(t) + q(t) P_body                      (deskew: pose at the step's own time)
//
// T_s: step i's mirror angle m_i = angle_min + i * angle_increment, beam along
//      FRAME_LASER (cos m_i, sin m_i, 0), P_r = r * beam.
// T_m: the 6-DOF mount, laser in FRAME_SWEEP_BASE (at sweep angle 0).
// T_w: rotation about base +x by the sweep angle s(t), linear between the
//      encoder angles at the first and last step (constant sweep speed within
//      a scan, paper Sec. III-A), the end unwrapped forward across 2 pi.
// T_bb: the fixed sweep base in FRAME_BODY_FRD.
// Step i is captured at timestamp_sample + i * time_increment_ns.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "idl/topics.hpp"
#include "platform/clock/clock.hpp"
#include "platform/core/status.hpp"

namespace rivermap::modules {

// T_bb and T_m of eq. 1. Quaternions are unit.
struct LaserGeometry {
  Eigen::Vector3d t_body_base_m{0.15, 0.0, -0.10};   // [m] sweep base origin in FRAME_BODY_FRD
  Eigen::Quaterniond q_body_base = Eigen::Quaterniond::Identity();  // body <- base; sweep axis = base +x
  Eigen::Vector3d t_base_laser_m{0.02, 0.0, 0.04};    // [m] laser origin in the base at sweep 0
  Eigen::Quaterniond q_base_laser{0.9238795325112867, 0.0, 0.3826834323650898, 0.0};  // base <- laser (45 deg about y)
};

// Beam of one step in FRAME_BODY_FRD: origin [m] and unit direction.
void laser_beam_body(const LaserGeometry& g, double sweep_rad, double mirror_rad, Eigen::Vector3d& origin_m,
                     Eigen::Vector3d& dir);

struct BodyPose {
  TimeNs t_ns = 0;
  Eigen::Vector3d p_m = Eigen::Vector3d::Zero();          // body origin in FRAME_WORLD_ENU
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();  // world <- body
};

// Fixed ring of body poses in increasing time; interpolates (linear position,
// slerp attitude). Full: the oldest pose is overwritten.
class PoseRing {
 public:
  void reserve(std::size_t capacity);  // allocates; call once (configure)
  // false (and nothing stored) unless p.t_ns is newer than the newest pose.
  bool push(const BodyPose& p);
  void clear() { size_ = 0; head_ = 0; }
  std::size_t size() const { return size_; }
  std::size_t capacity() const { return buf_.size(); }
  bool empty() const { return size_ == 0; }
  TimeNs oldest_ns() const { return get(0).t_ns; }   // size() > 0
  TimeNs newest_ns() const { return get(size_ - 1).t_ns; }
  // false outside [oldest, newest].
  bool at(TimeNs t_ns, Eigen::Vector3d& p_m, Eigen::Quaterniond& q) const;

 private:
  const BodyPose& get(std::size_t i) const { return buf_[(head_ + i) % buf_.size()]; }
  std::vector<BodyPose> buf_;
  std::size_t head_ = 0;  // index of the oldest
  std::size_t size_ = 0;
};

// A non-owning reference to any callable bool(TimeNs, Vector3d& p, Quaterniond& q)
// giving the body pose at a time (false = unknown); no allocation.
class PoseAt {
 public:
  template <typename F>
  PoseAt(const F& f)  // NOLINT(google-explicit-constructor): used like a function_ref
      : obj_(&f), call_([](const void* o, TimeNs t, Eigen::Vector3d& p, Eigen::Quaterniond& q) {
          return (*static_cast<const F*>(o))(t, p, q);
        }) {}
  PoseAt(const PoseRing& ring)  // NOLINT(google-explicit-constructor)
      : obj_(&ring), call_([](const void* o, TimeNs t, Eigen::Vector3d& p, Eigen::Quaterniond& q) {
          return static_cast<const PoseRing*>(o)->at(t, p, q);
        }) {}
  bool operator()(TimeNs t, Eigen::Vector3d& p, Eigen::Quaterniond& q) const { return call_(obj_, t, p, q); }

 private:
  const void* obj_;
  bool (*call_)(const void*, TimeNs, Eigen::Vector3d&, Eigen::Quaterniond&);
};

enum class ScanCheck : std::uint8_t {
  kOk,
  kEmpty,                 // no steps
  kZeroAngleIncrement,    // angle_increment_rad not finite or <= 0
  kZeroTimeIncrement,     // time_increment_ns == 0
  kSizeMismatch,          // intensities neither empty nor the size of ranges_m
  kBadSweepAngle,         // sweep start/end NaN or outside [0, 2 pi)
  kBadAngles,             // angle_min_rad or range limits not finite
  kNoTimestamp,           // timestamp_sample == 0
};
const char* scan_check_name(ScanCheck c);
ScanCheck check_scan(const msg::LaserScan& scan);

// End angle unwrapped forward: end + 2 pi when end < start.
double unwrap_sweep_end(double start_rad, double end_rad);

struct RegistrationFilter {
  double min_range_m = 0.1;    // [m] also at least the scan's range_min_m
  double max_range_m = 30.0;   // [m] also at most the scan's range_max_m
  bool drop_water = true;      // drop points with world z < water_plane_z_m + water_band_m
  double water_plane_z_m = 0.0;
  double water_band_m = 0.15;
  // Free-space rays for the map: water returns (instead of being dropped) and
  // no-return beams (at no_return_free_m along the beam) go out as
  // POINT_WATER / POINT_NO_RETURN points, which clear space but are never
  // occupied. Off: both are dropped.
  bool free_rays = true;
  double no_return_free_m = 10.0;  // [m] a dark surface may not echo beyond this; free space stops here
};

// Per-scan counts; every step is in exactly one of them.
struct RegistrationCounts {
  std::uint32_t registered = 0;  // obstacle returns (POINT_RETURN)
  std::uint32_t free_points = 0;  // POINT_WATER and POINT_NO_RETURN points emitted (counted in water / no_return too)
  std::uint32_t no_return = 0;   // +inf range: no echo (free space when free_rays)
  std::uint32_t errors = 0;      // NaN range: no measurement (error code), dropped
  std::uint32_t too_near = 0;
  std::uint32_t too_far = 0;
  std::uint32_t water = 0;
  std::uint32_t no_pose = 0;     // the step's time outside the pose source
};

enum class RegisterResult : std::uint8_t { kOk, kBadScan, kNoPose };

// Registers one scan into `out` (FRAME_WORLD_ENU): out.points() is cleared
// and refilled (allocates only if its capacity is below the scan's steps),
// timestamp_sample = the scan's (first step), dt_ns = i * time_increment_ns,
// sensor_origin_m = laser origin in the world at the first step, scan_seq.
// kNoPose when the pose at the first step is unknown (out then has no points).
RegisterResult register_scan(const msg::LaserScan& scan, const LaserGeometry& geometry, double sweep_start_rad,
                             double sweep_end_rad, PoseAt pose_at, const RegistrationFilter& filter,
                             msg::PointCloud& out, RegistrationCounts& counts);

}  // namespace rivermap::modules
