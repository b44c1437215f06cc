#include "tools/sim/sim.hpp"

#include <array>
#include <chrono>
#include <condition_variable>
#include <mutex>
#include <thread>
#include <cstdio>
#include <string>
#include <cmath>
#include <limits>
#include <numbers>
#include <utility>
#include <vector>

#include "platform/clock/clock.hpp"
#include "platform/record/recording.hpp"
#include "tools/sim/camera_model.hpp"
#include "tools/sim/camera_render.hpp"
#include "tools/sim/canopy_grid.hpp"
#include "tools/sim/laser_model.hpp"
#include "tools/sim/path_obstacles.hpp"
#include "tools/sim/rng.hpp"
#include "tools/sim/trajectory.hpp"
#include "tools/sim/world.hpp"

namespace rivermap::sim {

namespace {
// Accumulates the wall time of a scope into a report field.
class Timed {
 public:
  explicit Timed(double& acc) : acc_(acc), t0_(std::chrono::steady_clock::now()) {}
  ~Timed() { acc_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count(); }

 private:
  double& acc_;
  std::chrono::steady_clock::time_point t0_;
};

constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180.0;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr TimeNs kStart_ns = kNsPerSecond;      // mission clock at t = 0
constexpr TimeNs kTick_ns = 5 * kNsPerMs;       // 200 Hz ground truth
constexpr int kImuDivider = 2;                  // 100 Hz
constexpr int kLaserDivider = 5;                // 40 Hz
constexpr int kAltimeterDivider = 10;           // 20 Hz
// Stereo camera: the frame reaches the host this long after mid-exposure
// (readout plus 2 x 786 kB over IEEE 1394b at 400 Mbit/s).
constexpr TimeNs kCameraLatency_ns = 40 * kNsPerMs;
constexpr double kGravity = 9.80665;
// Hokuyo UTM-30LX
constexpr std::size_t kSteps = msg::LASER_SCAN_MAX_STEPS;
constexpr double kFirstStep_rad = -135.0 * kDeg;
constexpr double kStep_rad = 0.25 * kDeg;
constexpr TimeNs kMirrorPeriod_ns = 25 * kNsPerMs;
constexpr double kStepsPerTurn = 1440.0;
constexpr double kRangeMin_m = 0.1, kRangeMax_m = 30.0;
constexpr double kSigmaNear_m = 0.010, kSigmaFar_m = 0.017, kNearLimit_m = 10.0;
constexpr double kWaterMaxIncidence = 40.0 * kDeg;
constexpr TimeNs kLaserLatency_ns = 2 * kNsPerMs;
// Sweep motor and encoder
constexpr double kSweepRate_hz = 1.0;
constexpr std::uint32_t kEncoderCounts = 4096;
// Mount misalignment of the true T_m from the hand-measured one
constexpr double kMisalignRot_rad = 0.8 * kDeg;
constexpr double kMisalignTrans_m = 0.008;
// IMU: MicroStrain 3DM-GX3-35 class
constexpr double kImuRate_hz = 100.0;
constexpr double kGyroNoise = 0.03 * kDeg;        // [rad/s/sqrt(Hz)]
constexpr double kAccelNoise = 80e-6 * kGravity;  // [m/s^2/sqrt(Hz)]
constexpr double kGyroBiasInit = 0.2 * kDeg;      // [rad/s]
constexpr double kAccelBiasInit = 0.02;           // [m/s^2]
constexpr double kGyroBiasWalk = 0.002 * kDeg;    // [rad/s/sqrt(s)]
constexpr double kAccelBiasWalk = 0.0005;         // [m/s^2/sqrt(s)]
constexpr TimeNs kImuLatency_ns = kNsPerMs;
// GPS
constexpr double kGpsSigma_m = 2.5;
constexpr double kMultipathWalk = 0.3;            // [m/sqrt(s)]
constexpr double kMultipathMax_m = 4.0;
constexpr TimeNs kGpsLatency_ns = 80 * kNsPerMs;
constexpr double kAnchorLat_deg = 40.4433, kAnchorLon_deg = -79.9436, kAnchorAlt_m = 220.0;
constexpr double kEarthRadius_m = 6378137.0;
// Altimeter
constexpr double kAltSigma_m = 0.02;
// Microcontroller sync-pulse offsets (true edge -> stamp)
constexpr TimeNs kLaserSyncOffset_ns = 180'000;
constexpr TimeNs kCameraSyncOffset_ns = 95'000;

TimeNs to_ns(double t_s) { return kStart_ns + static_cast<TimeNs>(std::llround(t_s * 1e9)); }

void put_quat(const Eigen::Quaterniond& q, std::array<double, 4>& out) {
  out = {q.w(), q.x(), q.y(), q.z()};
}

void fill_camera_info(const StereoRig& rig, bool right, msg::CameraInfo& m) {
  const PinholeCamera& c = rig.cam;
  m.timestamp_sample(kStart_ns);
  m.timestamp(kStart_ns);
  m.camera_frame(right ? msg::FRAME_CAMERA_RIGHT : msg::FRAME_CAMERA_LEFT);
  m.width_px(static_cast<std::uint16_t>(c.width_px));
  m.height_px(static_cast<std::uint16_t>(c.height_px));
  m.distortion_model(msg::DISTORTION_NONE);  // rendered as an ideal, rectified pair
  m.k({c.fx_px, 0, c.cx_px, 0, c.fy_px, c.cy_px, 0, 0, 1});
  m.d().fill(0.0);
  m.r({1, 0, 0, 0, 1, 0, 0, 0, 1});
  m.p({c.fx_px, 0, c.cx_px, right ? -c.fx_px * rig.baseline_m : 0.0, 0, c.fy_px, c.cy_px, 0, 0, 0, 1, 0});
  const Vec3 t = right ? rig.t_body_right_m() : rig.t_body_left_m;
  m.t_body_camera_m({t.x(), t.y(), t.z()});
  put_quat(rig.q_body_cam, m.q_body_camera());
}

void init_plane(const PinholeCamera& c, msg::ImagePlane& p) {
  p.width_px(static_cast<std::uint16_t>(c.width_px));
  p.height_px(static_cast<std::uint16_t>(c.height_px));
  p.encoding(msg::PIXEL_ENCODING_BAYER_RGGB8);
  p.stride_bytes(static_cast<std::uint32_t>(c.width_px));
  p.data().resize(static_cast<std::size_t>(c.width_px) * static_cast<std::size_t>(c.height_px));
}

Vec3 random_unit(Rng& rng) {
  Vec3 v(rng.gauss(1), rng.gauss(1), rng.gauss(1));
  return v.normalized();
}
}  // namespace

// Renders the stereo pairs ahead of the mission loop on its own thread. A
// pair depends only on the trajectory and on the previous pair's exposure
// (auto exposure), so it can be computed while the loop simulates the laser;
// the loop takes the pairs in order at their publish times. Bytes are the
// same as rendering in the loop.
class CameraPipeline {
 public:
  struct Frame {
    msg::StereoImage stereo;
    msg::GtRiverMask mask;
  };

  CameraPipeline(const World& world, const Trajectory& traj, const StereoRig& rig, const CameraRenderParams& params,
                 int threads, std::uint64_t seed, double rate_hz, std::uint32_t frames)
      : traj_(traj), rig_(rig), seed_(seed), rate_hz_(rate_hz), frames_(frames),
        renderer_(world, rig.cam, params, threads) {
    for (Frame& f : slots_) {
      init_plane(rig.cam, f.stereo.left());
      init_plane(rig.cam, f.stereo.right());
      f.mask.camera_frame(msg::FRAME_CAMERA_LEFT);
      f.mask.width_px(static_cast<std::uint16_t>(rig.cam.width_px));
      f.mask.height_px(static_cast<std::uint16_t>(rig.cam.height_px));
      f.mask.mask().resize(f.stereo.left().data().size());
    }
    worker_ = std::thread([this] { produce(); });
  }
  ~CameraPipeline() { static_cast<void>(finish()); }
  // Stops the worker (an unfinished pair is abandoned) and joins it; returns
  // its render time, which is safe to read only after the join.
  double finish() {
    if (worker_.joinable()) {
      {
        std::lock_guard<std::mutex> lock(mutex_);
        stop_ = true;
      }
      cv_.notify_all();
      worker_.join();
    }
    return render_s_;
  }
  CameraPipeline(const CameraPipeline&) = delete;
  CameraPipeline& operator=(const CameraPipeline&) = delete;

  std::uint32_t frames() const { return frames_; }
  // Mission time of pair k's trigger (mid-exposure).
  double trigger_s(std::uint32_t k) const { return k / rate_hz_; }
  // Blocks until the next pair in order is rendered.
  const Frame& acquire() {
    std::unique_lock<std::mutex> lock(mutex_);
    cv_.wait(lock, [this] { return produced_ > consumed_; });
    return slots_[consumed_ % kSlots];
  }
  void release() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      ++consumed_;
    }
    cv_.notify_all();
  }

 private:
  static constexpr std::uint32_t kSlots = 3;

  void produce() {
    Exposure exposure{.exposure_us = 0.25 * rig_.exposure_max_us, .gain_db = 0.0};
    for (std::uint32_t k = 0; k < frames_; ++k) {
      {
        std::unique_lock<std::mutex> lock(mutex_);
        cv_.wait(lock, [&] { return stop_ || produced_ - consumed_ < kSlots; });
        if (stop_) return;
      }
      const auto t0 = std::chrono::steady_clock::now();
      Frame& f = slots_[k % kSlots];
      // Global shutter: both views at the trigger time.
      const double tc = trigger_s(k);
      Vec3 p;
      Eigen::Quaterniond q;
      traj_.pose(tc, p, q);
      const Eigen::Isometry3d left = camera_in_world(p, q, rig_, false);
      const Eigen::Isometry3d right = camera_in_world(p, q, rig_, true);
      // Distinct per seed (all 64 bits) and pair; the low bit picks the camera.
      const std::uint64_t key = (seed_ * 0x9E3779B97F4A7C15ULL) ^ (static_cast<std::uint64_t>(k) << 1);
      renderer_.render(left, tc, exposure, key, f.stereo.left().data(), f.mask.mask());
      renderer_.render(right, tc, exposure, key | 1u, f.stereo.right().data(), {});
      for (msg::ImagePlane* plane : {&f.stereo.left(), &f.stereo.right()}) {
        plane->exposure_us(static_cast<float>(exposure.exposure_us));
        plane->gain_db(static_cast<float>(exposure.gain_db));
      }
      exposure = renderer_.next_exposure(exposure);
      f.stereo.timestamp_sample(to_ns(tc));
      f.stereo.timestamp(to_ns(tc) + kCameraLatency_ns);
      f.stereo.frame_seq(k);
      f.mask.timestamp_sample(f.stereo.timestamp_sample());
      f.mask.timestamp(f.stereo.timestamp());
      f.mask.frame_seq(k);
      Eigen::Vector3d line;
      if (horizon_line(rig_.cam, Eigen::Quaterniond(left.linear()), line)) {
        f.mask.horizon_row_px(static_cast<float>(horizon_row_at(line, 0.5 * (rig_.cam.width_px - 1))));
        f.mask.horizon_slope(static_cast<float>(-line.x() / line.y()));
      } else {
        f.mask.horizon_row_px(NAN);
        f.mask.horizon_slope(NAN);
      }
      render_s_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      {
        std::lock_guard<std::mutex> lock(mutex_);
        ++produced_;
      }
      cv_.notify_all();
    }
  }

  const Trajectory& traj_;
  const StereoRig& rig_;
  const std::uint64_t seed_;
  const double rate_hz_;
  const std::uint32_t frames_;
  CameraRenderer renderer_;
  std::array<Frame, kSlots> slots_;
  std::mutex mutex_;
  std::condition_variable cv_;
  std::uint32_t produced_ = 0, consumed_ = 0;  // guarded by mutex_
  bool stop_ = false;
  double render_s_ = 0.0;  // worker only; read by finish() after the join
  std::thread worker_;
};

Status simulate(const SimOptions& options, const std::string& out_path, SimReport* report) {
  SimReport rep;
  const auto t_begin = std::chrono::steady_clock::now();
  const bool river2km = options.mission == Mission::kRiver2km;
  World world(WorldParams{.length_m = river2km ? 1000.0 : 300.0, .seed = options.seed});
  Trajectory traj(world, river2km, options.seed, options.calibration_sway_s);
  if (options.path_obstacles) rep.path_obstacles = add_path_obstacles(world, traj, options.seed);
  Rng rng(options.seed * 0x9E3779B97F4A7C15ULL + 3);

  const LaserMount nominal = nominal_laser_mount();
  LaserMount truth = nominal;
  truth.q_m = nominal.q_m * Eigen::Quaterniond(Eigen::AngleAxisd(kMisalignRot_rad, random_unit(rng)));
  truth.t_m = nominal.t_m + kMisalignTrans_m * random_unit(rng);

  record::TopicWriter w;
  if (Status st = w.open(out_path, mcap::WriterOptions{.compression = mcap::Compression::kZstd}); !st) return st;
  const double camera_rate_hz = options.camera_rate_hz > 0 ? options.camera_rate_hz : kDefaultCameraRate_hz;
  if (!(camera_rate_hz <= kCameraMaxRate_hz)) {
    return Status(ErrorCode::kInvalidArgument, "camera rate above the sensor's 15 Hz");
  }
  {
    char rate[64];
    std::snprintf(rate, sizeof rate, "%.3g", camera_rate_hz);
    const std::string camera_note =
        camera_rate_hz < kCameraMaxRate_hz
            ? std::string("stereo camera rendered at ") + rate +
                  " Hz, below the Bumblebee2's 15 Hz (rivermap sim --camera-rate 15 renders the full rate)"
            : std::string("stereo camera at the sensor's full 15 Hz");
    std::vector<std::pair<std::string, std::string>> meta = {{"mission", river2km ? "river2km" : "smoke"},
                                                             {"seed", std::to_string(options.seed)},
                                                             {"camera_rate_hz", rate},
                                                             {"camera_sensor_rate_hz", "15"},
                                                             {"camera", camera_note}};
    // Only when asked for: a default recording stays byte for byte what it was.
    if (options.path_obstacles) meta.emplace_back("path_obstacles", std::to_string(rep.path_obstacles));
    if (options.calibration_sway_s > 0) {
      char sway[64];
      std::snprintf(sway, sizeof sway, "%.3g", options.calibration_sway_s);
      meta.emplace_back("calibration_sway_s", sway);
    }
    if (Status st = w.add_metadata("rivermap.sim", meta); !st) {
      return st;
    }
  }

  // Ground truth known at the start.
  {
    msg::LaserMountTruth m;
    m.timestamp_sample(kStart_ns);
    m.timestamp(kStart_ns);
    m.t_true_m({truth.t_m.x(), truth.t_m.y(), truth.t_m.z()});
    put_quat(truth.q_m, m.q_true());
    m.t_nominal_m({nominal.t_m.x(), nominal.t_m.y(), nominal.t_m.z()});
    put_quat(nominal.q_m, m.q_nominal());
    m.t_body_base_m({nominal.t_body_base.x(), nominal.t_body_base.y(), nominal.t_body_base.z()});
    put_quat(nominal.q_body_base, m.q_body_base());
    if (Status st = w.write(msgs::topics::gt_laser_mount, m); !st) return st;
    msg::GtObstacleList obs;
    obs.timestamp_sample(kStart_ns);
    obs.timestamp(kStart_ns);
    for (const Primitive& p : world.primitives()) {
      if (obs.obstacles().size() >= msg::GT_MAX_OBSTACLES) break;
      msg::GtObstacle o;
      o.kind(p.kind);
      o.p0_m({p.p0.x(), p.p0.y(), p.p0.z()});
      o.p1_m({p.p1.x(), p.p1.y(), p.p1.z()});
      o.radius_m(p.radius_m);
      obs.obstacles().push_back(o);
    }
    if (Status st = w.write(msgs::topics::gt_obstacles, obs); !st) return st;
    msg::GtRiverCenterline cl;
    cl.timestamp_sample(kStart_ns);
    cl.timestamp(kStart_ns);
    double s = 0.0;
    double prev_x = 0.0;
    for (double x = 0.0; x <= world.length_m() && cl.stations().size() < msg::GT_MAX_STATIONS;) {
      s += std::hypot(x - prev_x, world.centerline_y(x) - world.centerline_y(prev_x));
      msg::GtStation st;
      st.station_m(s);
      st.east_m(x);
      st.north_m(world.centerline_y(x));
      st.width_m(world.width_m(x));
      cl.stations().push_back(st);
      prev_x = x;
      // Next station one metre further along the curve.
      x += 1.0 / std::sqrt(1.0 + world.centerline_dy(x) * world.centerline_dy(x));
    }
    if (Status st = w.write(msgs::topics::gt_river_centerline, cl); !st) return st;
    msg::GtCanopyGrid grid;
    if (Status st = make_canopy_grid(world, kCanopyGridResolution_m, grid); !st) return st;
    grid.timestamp_sample(kStart_ns);
    grid.timestamp(kStart_ns);
    if (Status st = w.write(msgs::topics::gt_canopy_grid, grid); !st) return st;
  }
  const StereoRig rig = default_stereo_rig();
  {
    msg::CameraInfo info;
    fill_camera_info(rig, false, info);
    if (Status st = w.write(msgs::topics::camera_info_left, info); !st) return st;
    fill_camera_info(rig, true, info);
    if (Status st = w.write(msgs::topics::camera_info_right, info); !st) return st;
  }
  rep.camera_rate_hz = camera_rate_hz;
  CameraRenderParams render_params = camera_render_params(options.seed);
  render_params.exposure_max_us = rig.exposure_max_us;

  double duration = traj.duration_s();
  if (options.duration_limit_s > 0) duration = std::min(duration, options.duration_limit_s);
  rep.mission_s = duration;
  // Pairs published (trigger + transfer latency) by the mission's last tick,
  // counted on the same integer clock as the loop below.
  const std::uint64_t ticks = static_cast<std::uint64_t>(duration * 1e9 / static_cast<double>(kTick_ns));
  const TimeNs last_tick_ns = kStart_ns + static_cast<TimeNs>(ticks) * kTick_ns;
  std::uint32_t camera_frames = 0;
  while (to_ns(camera_frames / camera_rate_hz) + kCameraLatency_ns <= last_tick_ns) ++camera_frames;
  CameraPipeline camera(world, traj, rig, render_params, std::max(1, options.render_threads), options.seed,
                        camera_rate_hz, camera_frames);
  rep.path_length_m = traj.path_length_m();

  msg::PoseEstimate gt;
  msg::Imu imu;
  msg::LaserScan scan;
  msg::EncoderAngle enc;
  msg::SyncPulse sync;
  msg::GpsFix gps;
  msg::Altimeter alt;
  scan.ranges_m().resize(kSteps);
  scan.intensities().resize(kSteps);
  Vec3 gyro_bias(rng.gauss(kGyroBiasInit), rng.gauss(kGyroBiasInit), rng.gauss(kGyroBiasInit));
  Vec3 accel_bias(rng.gauss(kAccelBiasInit), rng.gauss(kAccelBiasInit), rng.gauss(kAccelBiasInit));
  Vec3 multipath(0, 0, 0);
  std::uint32_t scan_seq = 0, imu_seq = 0, laser_pulse = 0, camera_pulse = 0;
  std::int64_t sweep_index = -1;
  double sweep_phase = 0.0;
  const double imu_dt = 1.0 / kImuRate_hz;
  const int gps_divider = std::max(1, static_cast<int>(std::lround(200.0 / options.gps_rate_hz)));
  double next_camera_s = 0.0;

  // A new random phase offset per sweep (paper Sec. III-B), taken at the
  // first scan of the sweep, so that within a scan the speed is constant.
  auto start_scan_sweep = [&](double t) {
    const std::int64_t k = static_cast<std::int64_t>(std::floor(t * kSweepRate_hz));
    if (k != sweep_index) {
      sweep_index = k;
      sweep_phase = rng.uniform(0, 2 * kPi);
    }
  };
  auto sweep_angle = [&](double t) {
    const double a = 2 * kPi * (t * kSweepRate_hz - static_cast<double>(sweep_index)) + sweep_phase;
    return std::fmod(a, 2 * kPi);
  };
  auto write_encoder = [&](double t, double angle) {
    enc.timestamp_sample(to_ns(t));
    enc.timestamp(to_ns(t) + kImuLatency_ns);
    const auto count = static_cast<std::int32_t>(std::floor(angle / (2 * kPi) * kEncoderCounts));
    enc.count(count);
    enc.counts_per_rev(kEncoderCounts);
    enc.angle_rad(static_cast<float>(2 * kPi * count / kEncoderCounts));
    enc.angular_velocity_rad_s(static_cast<float>(2 * kPi * kSweepRate_hz));
    enc.revolutions(static_cast<std::uint32_t>(std::max<std::int64_t>(0, sweep_index)));
    enc.indexed(true);
    ++rep.encoder;
    return w.write(msgs::topics::sweep_encoder, enc);
  };

  Status st;
  for (std::uint64_t k = 0; k <= ticks && st; ++k) {
    const double t = static_cast<double>(k * kTick_ns) / 1e9;
    const VehicleState s = traj.state(t);
    {
    Timed timed(rep.gt_s);
    gt.timestamp_sample(to_ns(t));
    gt.timestamp(to_ns(t));
    gt.source(msg::POSE_SOURCE_GROUND_TRUTH);
    gt.frame(msg::FRAME_WORLD_ENU);
    gt.position_m({s.p.x(), s.p.y(), s.p.z()});
    put_quat(s.q, gt.orientation_q());
    gt.velocity_m_s({s.v.x(), s.v.y(), s.v.z()});
    gt.angular_velocity_rad_s({s.w_body.x(), s.w_body.y(), s.w_body.z()});
    gt.pose_covariance().fill(0.0);
    gt.velocity_covariance_m2_s2().fill(0.0);
    st = w.write(msgs::topics::gt_pose, gt);
    ++rep.gt_pose;
    }

    if (st && k % kImuDivider == 0) {
      Timed timed(rep.imu_s);
      gyro_bias += kGyroBiasWalk * std::sqrt(imu_dt) * Vec3(rng.gauss(1), rng.gauss(1), rng.gauss(1));
      accel_bias += kAccelBiasWalk * std::sqrt(imu_dt) * Vec3(rng.gauss(1), rng.gauss(1), rng.gauss(1));
      const double gn = kGyroNoise * std::sqrt(kImuRate_hz), an = kAccelNoise * std::sqrt(kImuRate_hz);
      const Vec3 f_body = s.q.conjugate() * (s.a + Vec3(0, 0, kGravity));  // specific force, FRD
      const Vec3 g = s.w_body + gyro_bias + Vec3(rng.gauss(gn), rng.gauss(gn), rng.gauss(gn));
      const Vec3 f = f_body + accel_bias + Vec3(rng.gauss(an), rng.gauss(an), rng.gauss(an));
      imu.timestamp_sample(to_ns(t));
      imu.timestamp(to_ns(t) + kImuLatency_ns);
      imu.sample_seq(imu_seq++);
      imu.angular_velocity_rad_s({g.x(), g.y(), g.z()});
      imu.linear_acceleration_m_s2({f.x(), f.y(), f.z()});
      imu.temperature_c(24.0f);
      st = w.write(msgs::topics::imu, imu);
      ++rep.imu;
    }

    // A pair is written once the loop reaches its publish time, so that the
    // file stays in publish order.
    while (st && rep.camera_frames < camera.frames() &&
           to_ns(camera.trigger_s(static_cast<std::uint32_t>(rep.camera_frames))) + kCameraLatency_ns <= to_ns(t)) {
      Timed timed(rep.camera_wait_s);
      const CameraPipeline::Frame& f = camera.acquire();
      st = w.write(msgs::topics::stereo_image, f.stereo);
      if (st) st = w.write(msgs::topics::gt_river_mask, f.mask);
      camera.release();
      ++rep.camera_frames;
    }
    while (st && next_camera_s <= t) {
      Timed timed(rep.sync_s);
      sync.timestamp_sample(to_ns(next_camera_s) + kCameraSyncOffset_ns);
      sync.timestamp(to_ns(next_camera_s) + kCameraSyncOffset_ns + kImuLatency_ns);
      sync.source(msg::SYNC_SOURCE_CAMERA);
      sync.pulse_seq(camera_pulse);
      st = w.write(msgs::topics::sync_pulse, sync);
      ++rep.sync;
      ++camera_pulse;
      next_camera_s = camera_pulse / camera_rate_hz;
    }

    if (st && k % kLaserDivider == 0) {
      Timed timed(rep.laser_s);  // the scan, its encoder readings and sync pulse
      const TimeNs t0 = to_ns(t);
      const double step_s = static_cast<double>(kMirrorPeriod_ns) / kStepsPerTurn / 1e9;
      const double t_end = t + static_cast<double>(kSteps - 1) * step_s;
      sync.timestamp_sample(t0 + kLaserSyncOffset_ns);
      sync.timestamp(t0 + kLaserSyncOffset_ns + kImuLatency_ns);
      sync.source(msg::SYNC_SOURCE_LASER);
      sync.pulse_seq(laser_pulse++);
      st = w.write(msgs::topics::sync_pulse, sync);
      ++rep.sync;
      start_scan_sweep(t);
      const double sweep0 = sweep_angle(t);
      if (st) st = write_encoder(t, sweep0);
      for (std::size_t i = 0; i < kSteps; ++i) {
        const double ti = t + static_cast<double>(i) * step_s;
        const double mirror = kFirstStep_rad + static_cast<double>(i) * kStep_rad;
        Vec3 o_b, d_b, p;
        Eigen::Quaterniond q;
        laser_beam_body(truth, sweep_angle(ti), mirror, o_b, d_b);
        traj.pose(ti, p, q);
        const Vec3 o = p + q * o_b;
        const Vec3 d = q * d_b;
        const Hit hit = world.raycast(o, d, kRangeMax_m);
        bool ok = hit.surface != Surface::kNone && hit.range_m >= kRangeMin_m;
        const double cos_inc = std::fabs(d.dot(hit.normal));
        if (ok && hit.surface == Surface::kWater && cos_inc < std::cos(kWaterMaxIncidence)) ok = false;
        if (ok) {
          const double sigma = hit.range_m < kNearLimit_m ? kSigmaNear_m : kSigmaFar_m;
          scan.ranges_m()[i] = static_cast<float>(hit.range_m + rng.gauss(sigma));
          const double albedo = hit.surface == Surface::kWater ? 300.0 : 2500.0;
          scan.intensities()[i] = static_cast<float>(albedo * cos_inc / (1.0 + 0.02 * hit.range_m * hit.range_m));
          ++rep.laser_returns;
        } else {
          // No echo: +inf (the beam saw nothing within range); a surface
          // closer than the minimum range is the sensor's error code: NaN.
          const bool too_close = hit.surface != Surface::kNone && hit.range_m < kRangeMin_m;
          scan.ranges_m()[i] = too_close ? NAN : INFINITY;
          scan.intensities()[i] = NAN;
          ++rep.laser_no_returns;
        }
      }
      const double sweep1 = sweep_angle(t_end);
      scan.timestamp_sample(t0);
      scan.timestamp(to_ns(t_end) + kLaserLatency_ns);
      scan.scan_seq(scan_seq++);
      scan.sensor_time_ms(static_cast<std::uint32_t>((t0 / kNsPerMs) & 0xFFFFFF));
      scan.angle_min_rad(static_cast<float>(kFirstStep_rad));
      scan.angle_increment_rad(static_cast<float>(kStep_rad));
      scan.time_increment_ns(static_cast<std::uint32_t>(kMirrorPeriod_ns / static_cast<TimeNs>(kStepsPerTurn)));
      scan.scan_period_ns(static_cast<std::uint32_t>(kLaserDivider * kTick_ns));
      scan.range_min_m(static_cast<float>(kRangeMin_m));
      scan.range_max_m(static_cast<float>(kRangeMax_m));
      scan.sweep_angle_start_rad(static_cast<float>(2 * kPi * std::floor(sweep0 / (2 * kPi) * kEncoderCounts) / kEncoderCounts));
      scan.sweep_angle_end_rad(static_cast<float>(2 * kPi * std::floor(sweep1 / (2 * kPi) * kEncoderCounts) / kEncoderCounts));
      scan.status(0);
      if (st) st = write_encoder(t_end, sweep1);
      if (st) st = w.write(msgs::topics::laser_scan, scan);
      ++rep.laser_scans;
    }

    if (st && k % kAltimeterDivider == 0) {
      Timed timed(rep.altimeter_s);
      alt.timestamp_sample(to_ns(t));
      alt.timestamp(to_ns(t) + kImuLatency_ns);
      alt.height_above_water_m(static_cast<float>(s.p.z() + rng.gauss(kAltSigma_m)));
      alt.variance_m2(static_cast<float>(kAltSigma_m * kAltSigma_m));
      st = w.write(msgs::topics::altimeter, alt);
      ++rep.altimeter;
    }

    if (st && k % static_cast<std::uint64_t>(gps_divider) == 0) {
      Timed timed(rep.gps_s);
      const double dt = 1.0 / options.gps_rate_hz;
      multipath += kMultipathWalk * std::sqrt(dt) * Vec3(rng.gauss(1), rng.gauss(1), 0.5 * rng.gauss(1));
      multipath = multipath.cwiseMax(-kMultipathMax_m).cwiseMin(kMultipathMax_m);
      gps.timestamp_sample(to_ns(t));
      gps.timestamp(to_ns(t) + kGpsLatency_ns);
      const double var = kGpsSigma_m * kGpsSigma_m;
      if (world.gps_denied(s.p.x())) {
        gps.fix_type(msg::GPS_FIX_NONE);
        gps.satellites_used(2);
        gps.latitude_deg(kNaN);
        gps.longitude_deg(kNaN);
        gps.altitude_m(kNaN);
        gps.position_covariance_m2().fill(kNaN);
        gps.hdop(NAN);
        gps.velocity_enu_m_s({NAN, NAN, NAN});
        ++rep.gps_denied;
      } else {
        const Vec3 e = s.p + multipath + Vec3(rng.gauss(kGpsSigma_m), rng.gauss(kGpsSigma_m), rng.gauss(2 * kGpsSigma_m));
        gps.fix_type(msg::GPS_FIX_3D);
        gps.satellites_used(static_cast<std::uint16_t>(6 + rng.uniform() * 4));
        gps.latitude_deg(kAnchorLat_deg + e.y() / kEarthRadius_m / kDeg);
        gps.longitude_deg(kAnchorLon_deg + e.x() / (kEarthRadius_m * std::cos(kAnchorLat_deg * kDeg)) / kDeg);
        gps.altitude_m(kAnchorAlt_m + e.z());
        gps.position_covariance_m2({var, 0, 0, 0, var, 0, 0, 0, 4 * var});
        gps.hdop(1.4f);
        gps.velocity_enu_m_s({static_cast<float>(s.v.x()), static_cast<float>(s.v.y()), static_cast<float>(s.v.z())});
      }
      st = w.write(msgs::topics::gps, gps);
      ++rep.gps;
    }
  }
  rep.camera_s = camera.finish();
  if (st && rep.camera_frames != camera.frames()) {
    st = Status(ErrorCode::kInternal, "camera: " + std::to_string(rep.camera_frames) + " of " +
                                          std::to_string(camera.frames()) + " pairs written");
  }
  Status closed = w.close();
  rep.total_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_begin).count();
  if (report != nullptr) *report = rep;
  if (!st) return st;
  return closed;
}

}  // namespace rivermap::sim
