// The bundled default mission until the river simulator (tools/sim) lands:
// 20 s of every raw sensor topic at its real rate, with a GPS outage from
// 8 s to 15 s, generated deterministically from a seed.
//
// Motion and sensor values are simple and synthetic (level flight along
// east at 2 m/s, 3 m above the water, ranges to a 6 m tube): they exercise
// the bus, the scheduler, recording and the watchdog, not perception. The
// simulator replaces this file's role as the source of real missions.
#include <sys/stat.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <numbers>
#include <string>

#include "platform/record/recording.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap::cli {

namespace {

constexpr std::uint64_t kDefaultSeed = 20121;
constexpr TimeNs kStart_ns = kNsPerSecond;          // mission clock at the first sample
constexpr TimeNs kDuration_ns = 20 * kNsPerSecond;
constexpr TimeNs kGpsOutageBegin_ns = 8 * kNsPerSecond;
constexpr TimeNs kGpsOutageEnd_ns = 15 * kNsPerSecond;
constexpr TimeNs kTick_ns = 5 * kNsPerMs;           // 200 Hz ground truth
constexpr int kImuDivider = 2;                      // 100 Hz
constexpr int kLaserDivider = 5;                    // 40 Hz
constexpr int kAltimeterDivider = 10;               // 20 Hz
constexpr int kGpsDivider = 100;                    // 2 Hz
constexpr double kSpeed_m_s = 2.0;
constexpr double kHeight_m = 3.0;
constexpr double kTubeRadius_m = 6.0;
constexpr double kGravity_m_s2 = 9.80665;
constexpr double kSweepRate_hz = 1.0;
constexpr TimeNs kLaserLatency_ns = 2 * kNsPerMs;
constexpr TimeNs kImuLatency_ns = kNsPerMs;
constexpr double kLaserStepRad = 0.25 * std::numbers::pi / 180.0;
constexpr double kLaserFirstStepRad = -135.0 * std::numbers::pi / 180.0;
constexpr TimeNs kLaserStep_ns = 25 * kNsPerMs / 1440;  // mirror turns once per 25 ms in 1440 steps
constexpr double kLaserSigma_m = 0.01;
constexpr double kImuGyroSigma_rad_s = 0.002;
constexpr double kImuAccSigma_m_s2 = 0.02;
constexpr double kGpsSigma_m = 2.5;
constexpr double kAnchorLat_deg = 40.4433;
constexpr double kAnchorLon_deg = -79.9436;
constexpr double kMetersPerDegLat = 111'320.0;

// Deterministic, platform-independent noise (splitmix64 + Box-Muller).
class Noise {
 public:
  explicit Noise(std::uint64_t seed) : s_(seed) {}
  double uniform() {
    s_ += 0x9e3779b97f4a7c15ULL;
    std::uint64_t z = s_;
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    z ^= z >> 31;
    return (static_cast<double>(z >> 11) + 0.5) / 9007199254740992.0;
  }
  double gauss(double sigma) {
    const double u1 = uniform();
    const double u2 = uniform();
    return sigma * std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
  }

 private:
  std::uint64_t s_;
};

double sweep_angle(TimeNs t) {
  const double turns = kSweepRate_hz * static_cast<double>(t - kStart_ns) / static_cast<double>(kNsPerSecond);
  return 2.0 * std::numbers::pi * (turns - std::floor(turns));
}

}  // namespace

Status write_demo_mission(const std::string& path, std::uint64_t seed) {
  record::TopicWriter writer;
  Status st = writer.open(path, mcap::WriterOptions{.profile = "", .compression = mcap::Compression::kZstd});
  if (!st) return st;
  Noise noise(seed);
  msg::PoseEstimate gt;
  msg::Imu imu;
  msg::LaserScan scan;
  msg::EncoderAngle enc;
  msg::SyncPulse sync;
  msg::GpsFix gps;
  msg::Altimeter alt;
  scan.ranges_m().resize(msg::LASER_SCAN_MAX_STEPS);
  scan.intensities().resize(msg::LASER_SCAN_MAX_STEPS);
  std::uint32_t scan_seq = 0;
  std::uint32_t imu_seq = 0;

  const std::uint64_t ticks = kDuration_ns / kTick_ns;
  for (std::uint64_t k = 0; k < ticks && st; ++k) {
    const TimeNs t = kStart_ns + k * kTick_ns;
    const double tsec = static_cast<double>(t - kStart_ns) / static_cast<double>(kNsPerSecond);
    const double east_m = kSpeed_m_s * tsec;

    gt.timestamp_sample(t);
    gt.timestamp(t);
    gt.source(msg::POSE_SOURCE_GROUND_TRUTH);
    gt.frame(msg::FRAME_WORLD_ENU);
    gt.position_m({east_m, 0.0, kHeight_m});
    // Body FRD forward along east, level: world(ENU)<-body(FRD) is a 180 deg turn about the x axis.
    gt.orientation_q({0.0, 1.0, 0.0, 0.0});
    gt.velocity_m_s({kSpeed_m_s, 0.0, 0.0});
    gt.angular_velocity_rad_s({0.0, 0.0, 0.0});
    st = writer.write(msgs::topics::gt_pose, gt);

    if (st && k % kImuDivider == 0) {
      imu.timestamp_sample(t);
      imu.timestamp(t + kImuLatency_ns);
      imu.sample_seq(imu_seq++);
      imu.angular_velocity_rad_s({noise.gauss(kImuGyroSigma_rad_s), noise.gauss(kImuGyroSigma_rad_s),
                                  noise.gauss(kImuGyroSigma_rad_s)});
      imu.linear_acceleration_m_s2({noise.gauss(kImuAccSigma_m_s2), noise.gauss(kImuAccSigma_m_s2),
                                    -kGravity_m_s2 + noise.gauss(kImuAccSigma_m_s2)});
      imu.temperature_c(25.0f);
      st = writer.write(msgs::topics::imu, imu);
    }
    if (st && k % kLaserDivider == 0) {
      const TimeNs scan_end = t + (msg::LASER_SCAN_MAX_STEPS - 1) * kLaserStep_ns;
      sync.timestamp_sample(t);
      sync.timestamp(t + kImuLatency_ns);
      sync.source(msg::SYNC_SOURCE_LASER);
      sync.pulse_seq(scan_seq);
      st = writer.write(msgs::topics::sync_pulse, sync);
      for (int edge = 0; edge < 2 && st; ++edge) {
        const TimeNs te = edge == 0 ? t : scan_end;
        enc.timestamp_sample(te);
        enc.timestamp(te + kImuLatency_ns);
        enc.angle_rad(static_cast<float>(sweep_angle(te)));
        enc.angular_velocity_rad_s(static_cast<float>(2.0 * std::numbers::pi * kSweepRate_hz));
        enc.counts_per_rev(4096);
        enc.count(static_cast<std::int32_t>(sweep_angle(te) / (2.0 * std::numbers::pi) * 4096.0));
        enc.revolutions(static_cast<std::uint32_t>(kSweepRate_hz * static_cast<double>(te - kStart_ns) /
                                                   static_cast<double>(kNsPerSecond)));
        enc.indexed(true);
        st = writer.write(msgs::topics::sweep_encoder, enc);
      }
      scan.timestamp_sample(t);
      scan.timestamp(scan_end + kLaserLatency_ns);
      scan.scan_seq(scan_seq++);
      scan.sensor_time_ms(static_cast<std::uint32_t>((t / kNsPerMs) & 0xFFFFFF));
      scan.angle_min_rad(static_cast<float>(kLaserFirstStepRad));
      scan.angle_increment_rad(static_cast<float>(kLaserStepRad));
      scan.time_increment_ns(static_cast<std::uint32_t>(kLaserStep_ns));
      scan.scan_period_ns(static_cast<std::uint32_t>(kLaserDivider * kTick_ns));
      scan.range_min_m(0.1f);
      scan.range_max_m(30.0f);
      for (std::size_t i = 0; i < msg::LASER_SCAN_MAX_STEPS; ++i) {
        const double a = kLaserFirstStepRad + static_cast<double>(i) * kLaserStepRad;
        // Beams pointing up into the open sky give no return.
        const bool sky = std::fabs(a) < std::numbers::pi / 8.0 && sweep_angle(t) < std::numbers::pi;
        scan.ranges_m()[i] = sky ? NAN : static_cast<float>(kTubeRadius_m + noise.gauss(kLaserSigma_m));
        scan.intensities()[i] = sky ? NAN : 1000.0f;
      }
      scan.sweep_angle_start_rad(static_cast<float>(sweep_angle(t)));
      scan.sweep_angle_end_rad(static_cast<float>(sweep_angle(scan_end)));
      scan.status(0);
      if (st) st = writer.write(msgs::topics::laser_scan, scan);
    }
    if (st && k % kAltimeterDivider == 0) {
      alt.timestamp_sample(t);
      alt.timestamp(t + kImuLatency_ns);
      alt.height_above_water_m(static_cast<float>(kHeight_m + noise.gauss(0.02)));
      alt.variance_m2(0.0004f);
      st = writer.write(msgs::topics::altimeter, alt);
    }
    const TimeNs rel = t - kStart_ns;
    if (st && k % kGpsDivider == 0 && (rel < kGpsOutageBegin_ns || rel >= kGpsOutageEnd_ns)) {
      gps.timestamp_sample(t);
      gps.timestamp(t + 50 * kNsPerMs);
      gps.fix_type(msg::GPS_FIX_3D);
      gps.satellites_used(7);
      const double n_m = noise.gauss(kGpsSigma_m);
      const double e_m = east_m + noise.gauss(kGpsSigma_m);
      gps.latitude_deg(kAnchorLat_deg + n_m / kMetersPerDegLat);
      gps.longitude_deg(kAnchorLon_deg +
                        e_m / (kMetersPerDegLat * std::cos(kAnchorLat_deg * std::numbers::pi / 180.0)));
      gps.altitude_m(250.0 + noise.gauss(kGpsSigma_m));
      const double var = kGpsSigma_m * kGpsSigma_m;
      gps.position_covariance_m2({var, 0, 0, 0, var, 0, 0, 0, 4 * var});
      gps.hdop(1.2f);
      gps.velocity_enu_m_s({static_cast<float>(kSpeed_m_s), 0.0f, 0.0f});
      st = writer.write(msgs::topics::gps, gps);
    }
  }
  Status closed = writer.close();
  if (!st) return st;
  return closed;
}

Result<std::string> default_mission_path(bool show_progress) {
  std::string dir;
  if (const char* env = std::getenv("RIVERMAP_CACHE_DIR"); env != nullptr && *env != '\0') {
    dir = env;
  } else if (const char* xdg = std::getenv("XDG_CACHE_HOME"); xdg != nullptr && *xdg != '\0') {
    dir = std::string(xdg) + "/rivermap";
  } else if (const char* home = std::getenv("HOME"); home != nullptr && *home != '\0') {
    dir = std::string(home) + "/.cache/rivermap";
  } else {
    dir = ".rivermap-cache";
  }
  if (Status st = make_dirs(dir); !st) return st;
  // The version in the name changes whenever the generator's output does.
  const std::string path = dir + "/default-mission-demo-v2-seed" + std::to_string(kDefaultSeed) + ".mcap";
  struct stat sb{};
  if (stat(path.c_str(), &sb) == 0) return path;
  if (show_progress) std::fprintf(stderr, "generating the default mission into %s\n", path.c_str());
  const std::string tmp = path + ".tmp";
  Status st = write_demo_mission(tmp, kDefaultSeed);
  if (!st) return st;
  if (std::rename(tmp.c_str(), path.c_str()) != 0) return Status(ErrorCode::kIo, "cannot move " + tmp + " to " + path);
  return path;
}

}  // namespace rivermap::cli
