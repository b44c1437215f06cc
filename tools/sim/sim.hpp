// The river mission simulator: a seeded world (world.hpp), a flight along the
// river, and every raw sensor of the paper's vehicle written to MCAP exactly
// as the drivers publish it, with ground truth on rt/gt/*.
//
// Sensors (mission clock, ns):
//   Hokuyo UTM-30LX  40 Hz scans, 1081 steps of 0.25 deg over 270 deg, 25 ms
//                    mirror period; 0.1-30 m; sigma 10 mm below 10 m, 17 mm
//                    beyond (datasheet +-30/50 mm as 3 sigma); no return from
//                    the sky or from water hit at more than 40 deg incidence.
//                    Scan plane tilted 45 deg to the sweep axis (base x = body
//                    forward), sweep 1 Hz with a random phase offset per sweep.
//                    T_m: the config's hand-measured value; the true one
//                    differs by a seeded 0.8 deg / 8 mm misalignment.
//   sweep encoder    4096 counts/rev (x4), read at each scan's start and end.
//   IMU              100 Hz, MicroStrain 3DM-GX3-35 class: gyro white noise
//                    0.03 deg/s/sqrt(Hz), accel 80 ug/sqrt(Hz), bias random
//                    walks.
//   GPS              gps_rate_hz (default 2), sigma 2.5 m, multipath bias
//                    random walk, no fix under closed canopy and near the
//                    bridge (fix type NONE, NaN position).
//   altimeter        20 Hz height above the water, sigma 2 cm.
//   stereo camera    Bumblebee2 class (camera_model.hpp): 1024x768 Bayer
//                    RGGB8 pairs, 12 cm baseline, 97 deg HFOV, global
//                    shutter, auto exposure, sensor noise (camera_render.hpp).
//                    The hardware trigger runs at camera_rate_hz: 15 Hz is the
//                    sensor's rate; the missions default to kDefaultCameraRate_hz
//                    so that a mission renders in minutes and stays a few
//                    hundred MB (rivermap info prints the rate).
//   sync pulses      laser 40 Hz and the camera trigger, stamped by the
//                    microcontroller with fixed real offsets.
// Ground truth: rt/gt/pose at 200 Hz, rt/gt/laser_mount, rt/gt/obstacles,
// rt/gt/river_centerline (true width every metre), rt/gt/canopy_grid, and
// rt/gt/river_mask for every left image (with the true horizon).
#pragma once

#include <cstdint>
#include <string>

#include "platform/core/status.hpp"

namespace rivermap::sim {

enum class Mission { kSmoke, kRiver2km };

struct SimOptions {
  Mission mission = Mission::kSmoke;
  std::uint64_t seed = 1;
  double duration_limit_s = 0.0;  // > 0: stop the mission after this long
  double gps_rate_hz = 2.0;
  double camera_rate_hz = 0.0;    // [Hz] 0 = kDefaultCameraRate_hz; <= kCameraMaxRate_hz
  int render_threads = 2;         // rows of each view split over this many threads
  bool path_obstacles = false;    // add 5-10 cm branches by the flight path (path_obstacles.hpp)
  double calibration_sway_s = 0;  // [s] > 0: sway this long after the first hover (trajectory.hpp)
};

inline constexpr double kMinSway_s = 10.0, kMaxSway_s = 120.0;  // [s] `rivermap sim --calibration-sway S`
inline constexpr double kCameraMaxRate_hz = 15.0;      // the Bumblebee2's rate
inline constexpr double kDefaultCameraRate_hz = 5.0;   // what the missions render by default

struct SimReport {
  double mission_s = 0.0;
  double path_length_m = 0.0;
  std::uint64_t laser_scans = 0, imu = 0, gps = 0, gps_denied = 0, altimeter = 0, encoder = 0, sync = 0, gt_pose = 0;
  std::uint64_t camera_frames = 0;
  int path_obstacles = 0;         // branches added by the flight path
  double camera_rate_hz = 0.0;
  std::uint64_t laser_returns = 0, laser_no_returns = 0;
  // [s] generation time per sensor (steady clock of the tool; write included)
  double laser_s = 0, imu_s = 0, gps_s = 0, altimeter_s = 0, sync_s = 0, gt_s = 0, total_s = 0;
  // The camera renders on its own thread, concurrently: camera_s is its
  // render time, camera_wait_s the time the mission loop spent waiting for
  // pairs and writing them.
  double camera_s = 0, camera_wait_s = 0;
};

Status simulate(const SimOptions& options, const std::string& out_path, SimReport* report);

}  // namespace rivermap::sim
