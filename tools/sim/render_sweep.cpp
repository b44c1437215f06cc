// render_sweep: draws one laser sweep of a simulated mission as PNG, for the
// docs and for looking at the simulator's world. Each point is registered
// with the paper's eq. 1 from the recording alone: T_s from the step's mirror
// angle, T_w from the sweep angle interpolated between the encoder readings
// at scan start and end, T_m from rt/gt/laser_mount (true value), and the
// ground-truth pose interpolated at the step's own time.
//
//   render_sweep MISSION.mcap --at SECONDS --out PREFIX
// writes PREFIX_top.png (plan view) and PREFIX_side.png (elevation), coloured
// by height above the water.
#include <Eigen/Geometry>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "platform/record/recording.hpp"
#include "tools/sim/laser_model.hpp"

namespace {

using rivermap::TimeNs;
namespace msg = rivermap::msg;
namespace msgs = rivermap::msgs;

constexpr int kScansPerSweep = 40;
constexpr double kPixelsPerMetre = 20.0;
constexpr int kWidth = 1200, kHeight = 1200, kSideHeight = 600;
constexpr double kColourTop_m = 20.0;

struct PoseSample {
  TimeNs t;
  Eigen::Vector3d p;
  Eigen::Quaterniond q;
};

Eigen::Quaterniond quat(const std::array<double, 4>& q) { return Eigen::Quaterniond(q[0], q[1], q[2], q[3]); }

bool interpolate(const std::vector<PoseSample>& poses, TimeNs t, Eigen::Vector3d& p, Eigen::Quaterniond& q) {
  auto it = std::lower_bound(poses.begin(), poses.end(), t, [](const PoseSample& s, TimeNs v) { return s.t < v; });
  if (it == poses.begin() || it == poses.end()) return false;
  const PoseSample& b = *it;
  const PoseSample& a = *(it - 1);
  const double u = static_cast<double>(t - a.t) / static_cast<double>(b.t - a.t);
  p = a.p + u * (b.p - a.p);
  q = a.q.slerp(u, b.q);
  return true;
}

cv::Scalar colour(double z) {
  const double u = std::clamp(z / kColourTop_m, 0.0, 1.0);
  // blue (water) -> green -> red (canopy)
  return cv::Scalar(255 * (1 - u), 255 * (1 - std::fabs(2 * u - 1)), 255 * u);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 6 || std::string(argv[2]) != "--at" || std::string(argv[4]) != "--out") {
    std::fprintf(stderr, "usage: render_sweep MISSION.mcap --at SECONDS --out PREFIX\n");
    return 2;
  }
  const double at_s = std::atof(argv[3]);
  rivermap::record::McapInput in;
  if (rivermap::Status st = in.open(argv[1]); !st) {
    std::fprintf(stderr, "render_sweep: %s: %s\n", argv[1], st.to_string().c_str());
    return 3;
  }
  std::vector<PoseSample> poses;
  std::vector<msg::LaserScan> scans;
  msg::LaserMountTruth mount;
  bool have_mount = false;
  const TimeNs t0 = in.reader().start_time_ns() + static_cast<TimeNs>(at_s * 1e9);
  rivermap::runtime::InputSource::Item item{};
  msg::PoseEstimate pose;
  msg::LaserScan scan;
  while (in.next(item)) {
    const auto& codec = *msgs::topic_info(item.topic).codec;
    if (item.topic == msgs::TopicId::gt_pose) {
      if (!codec.deserialize(item.cdr, &pose)) continue;
      poses.push_back({pose.timestamp_sample(), Eigen::Vector3d(pose.position_m()[0], pose.position_m()[1], pose.position_m()[2]),
                       quat(pose.orientation_q())});
    } else if (item.topic == msgs::TopicId::gt_laser_mount) {
      have_mount = codec.deserialize(item.cdr, &mount).is_ok();
    } else if (item.topic == msgs::TopicId::laser_scan && scans.size() < kScansPerSweep) {
      if (!codec.deserialize(item.cdr, &scan)) continue;
      if (scan.timestamp_sample() >= t0) scans.push_back(scan);
    }
  }
  if (!have_mount || scans.empty() || poses.size() < 2) {
    std::fprintf(stderr, "render_sweep: the recording lacks rt/gt/laser_mount, rt/gt/pose or scans after %.1f s\n", at_s);
    return 3;
  }
  rivermap::sim::LaserMount m;
  m.t_body_base = Eigen::Vector3d(mount.t_body_base_m()[0], mount.t_body_base_m()[1], mount.t_body_base_m()[2]);
  m.q_body_base = quat(mount.q_body_base());
  m.t_m = Eigen::Vector3d(mount.t_true_m()[0], mount.t_true_m()[1], mount.t_true_m()[2]);
  m.q_m = quat(mount.q_true());

  Eigen::Vector3d centre, p;
  Eigen::Quaterniond q;
  if (!interpolate(poses, scans.front().timestamp_sample(), centre, q)) return 3;
  cv::Mat top(kHeight, kWidth, CV_8UC3, cv::Scalar(20, 20, 20));
  cv::Mat side(kSideHeight, kWidth, CV_8UC3, cv::Scalar(20, 20, 20));
  std::size_t points = 0;
  for (const msg::LaserScan& s : scans) {
    // T_w: constant sweep speed between the encoder readings (paper Sec. III-A).
    double a0 = s.sweep_angle_start_rad(), a1 = s.sweep_angle_end_rad();
    if (a1 < a0) a1 += 2 * std::numbers::pi;
    const std::size_t n = s.ranges_m().size();
    for (std::size_t i = 0; i < n; ++i) {
      const float r = s.ranges_m()[i];
      if (!std::isfinite(r)) continue;
      const TimeNs ti = s.timestamp_sample() + i * s.time_increment_ns();
      if (!interpolate(poses, ti, p, q)) continue;
      const double sweep = a0 + (a1 - a0) * static_cast<double>(i) / static_cast<double>(n - 1);
      Eigen::Vector3d o, d;
      rivermap::sim::laser_beam_body(m, sweep, s.angle_min_rad() + i * s.angle_increment_rad(), o, d);
      const Eigen::Vector3d w = p + q * (o + r * d);
      const Eigen::Vector3d rel = w - centre;
      const cv::Scalar c = colour(w.z());
      cv::circle(top, cv::Point(static_cast<int>(kWidth / 2 + rel.x() * kPixelsPerMetre),
                                static_cast<int>(kHeight / 2 - rel.y() * kPixelsPerMetre)), 1, c, cv::FILLED);
      cv::circle(side, cv::Point(static_cast<int>(kWidth / 2 + rel.x() * kPixelsPerMetre),
                                 static_cast<int>(kSideHeight - 40 - w.z() * kPixelsPerMetre)), 1, c, cv::FILLED);
      ++points;
    }
  }
  // The vehicle, and a 5 m scale bar.
  cv::circle(top, cv::Point(kWidth / 2, kHeight / 2), 6, cv::Scalar(255, 255, 255), 2);
  cv::line(top, cv::Point(40, kHeight - 40), cv::Point(40 + static_cast<int>(5 * kPixelsPerMetre), kHeight - 40),
           cv::Scalar(255, 255, 255), 3);
  cv::putText(top, "5 m", cv::Point(40, kHeight - 55), cv::FONT_HERSHEY_SIMPLEX, 0.7, cv::Scalar(255, 255, 255), 2);
  cv::line(side, cv::Point(0, kSideHeight - 40), cv::Point(kWidth, kSideHeight - 40), cv::Scalar(200, 120, 0), 1);
  cv::putText(top, "plan view, one sweep (1 s, 40 scans), colour = height", cv::Point(20, 30), cv::FONT_HERSHEY_SIMPLEX,
              0.7, cv::Scalar(255, 255, 255), 2);
  cv::putText(side, "elevation (x east, z up); blue line = water", cv::Point(20, 30), cv::FONT_HERSHEY_SIMPLEX, 0.7,
              cv::Scalar(255, 255, 255), 2);
  const std::string prefix = argv[5];
  if (!cv::imwrite(prefix + "_top.png", top) || !cv::imwrite(prefix + "_side.png", side)) {
    std::fprintf(stderr, "render_sweep: cannot write %s_*.png\n", prefix.c_str());
    return 1;
  }
  std::printf("%zu points from %zu scans -> %s_top.png, %s_side.png\n", points, scans.size(), prefix.c_str(),
              prefix.c_str());
  return 0;
}
