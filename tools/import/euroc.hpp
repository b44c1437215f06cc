// Import of a EuRoC ASL folder (mav0/cam0, cam1, imu0, sensor.yaml files,
// ground truth when present) into rivermap topics (`rivermap import euroc`).
//
// Conventions, chosen here and written into the `rivermap.import` metadata:
// - Mission clock: t_mission = t_euroc - t_first + 1 s, t_first = the first
//   paired stereo frame, like the simulator's start at 1 s. IMU and ground
//   truth outside [first, last] paired frame are dropped (an excerpt may carry
//   the whole sequence's IMU), and counted.
// - EuRoC stamps are hardware stamps at mid-exposure (cameras) and sample time
//   (IMU): they become timestamp_sample. The folder has no arrival times, so
//   timestamp (publish) = timestamp_sample.
// - Body: FRAME_BODY_FRD is taken as the EuRoC body frame as-is, which is the
//   IMU frame (imu0 T_BS = identity). It is NOT forward-right-down: on V1_01
//   the accelerometer reads +g along +x (x is up) and the cameras look along
//   +z. Keeping it as-is keeps IMU axes == body axes, which our topics need
//   (no message carries a body<-IMU extrinsic); consumers must initialise
//   gravity from the accelerometer, not assume z down. The fixed rotation
//   FRD<-EuRoC-body would be rows (0,0,1), (0,1,0), (-1,0,0).
// - World: FRAME_WORLD_ENU is the Vicon/Leica world of the ground truth: z up
//   (gravity along -z), x and y the room's axes, not east and north.
// - CameraInfo: k, d raw (radtan k1 k2 p1 p2, k3 = 0); r, p from
//   cv::stereoRectify with CALIB_ZERO_DISPARITY and alpha = 0 (only valid
//   pixels, no black borders, at the raw size), so p[3] = -fx * baseline for
//   the right camera. t/q body<-camera are the raw camera's T_BS; the
//   rectified camera is body<-raw * r^T.
// - groundtruth_left_cam.csv: positions are the left camera in the world; its
//   quaternions are camera-from-world (R_CW), as measured on V1_01: read as
//   R_CW, the IMU's gravity agrees with the world z to 2.7 deg and the image's
//   down axis is 22 deg from world down (camera pitched 22 deg down, floor at
//   the bottom of the images, as they show); read as R_WC, gravity is off by
//   87.6 deg and the image's down axis would be horizontal (a 90 deg rolled
//   view, which the images contradict). The optical axis's elevation (-22 deg)
//   is the same under both readings and cannot decide. See GravityCheck. The body pose is
//   T_WB = T_WC * T_CB with T_WC = (R_CW^T, p). state_groundtruth_estimate0
//   is the usual world<-body pose and wins when both are present.
#pragma once

#include <array>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "idl/topics.hpp"
#include "platform/core/status.hpp"

namespace rivermap::import {

// One camera's sensor.yaml.
struct CameraCalib {
  std::string yaml_path;
  int width_px = 0;
  int height_px = 0;
  double fx_px = 0, fy_px = 0, cx_px = 0, cy_px = 0;
  std::array<double, 5> radtan{};  // k1 k2 p1 p2 k3
  Eigen::Isometry3d T_body_camera = Eigen::Isometry3d::Identity();
};

struct StereoFrame {
  std::uint64_t t_euroc_ns = 0;
  std::string left_png;
  std::string right_png;
};

struct ImuSample {
  std::uint64_t t_euroc_ns = 0;
  Eigen::Vector3d gyro_rad_s = Eigen::Vector3d::Zero();
  Eigen::Vector3d accel_m_s2 = Eigen::Vector3d::Zero();  // specific force
};

struct GtSample {
  std::uint64_t t_euroc_ns = 0;
  Eigen::Vector3d p_world_body_m = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q_world_body = Eigen::Quaterniond::Identity();
  Eigen::Vector3d v_world_m_s = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
};

enum class LeftCamQuat {
  kCameraFromWorld,  // R_CW, as V1_01's groundtruth_left_cam.csv holds
  kWorldFromCamera,  // R_WC
};

struct EurocOptions {
  LeftCamQuat left_cam_quat = LeftCamQuat::kCameraFromWorld;
};

enum class GtSource { kNone, kStateEstimate, kLeftCam };
const char* gt_source_name(GtSource s);

struct EurocDataset {
  std::string mav0_dir;
  std::string name;  // the folder's name ("euroc_v101_micro")
  CameraCalib cam0, cam1;
  std::vector<StereoFrame> frames;                   // paired by equal stamps, ascending
  std::vector<std::uint64_t> unpaired_cam0_ns, unpaired_cam1_ns;  // EuRoC stamps
  std::vector<ImuSample> imu;                        // the whole file
  GtSource gt_source = GtSource::kNone;
  std::vector<GtSample> gt;                          // body in world
  // groundtruth_left_cam.csv as read (camera position, quaternion as in the file), for the R_CW check.
  std::vector<GtSample> left_cam_raw;
};

// DIR is the folder holding mav0/, or mav0/ itself. Errors name the file and,
// for content, the line: kNotFound (missing folder or file), kCorrupt
// (malformed), kUnsupported (well-formed but not a radtan pinhole stereo pair).
Result<EurocDataset> load_euroc(const std::string& dir, const EurocOptions& options = {});

// CameraInfo for cam0 (left) and cam1 (right) from the two calibrations.
struct StereoCameraInfo {
  msg::CameraInfo left, right;
  double baseline_m = 0;
};
Result<StereoCameraInfo> stereo_camera_info(const CameraCalib& left, const CameraCalib& right,
                                            std::uint64_t t_mission_ns);

// Gravity from the mean accelerometer over the imported IMU samples, against
// the ground truth's first attitude: angle between the measured up (mean
// specific force, rotated to the world) and the world +z.
struct GravityCheck {
  bool valid = false;
  Eigen::Vector3d up_body_imu = Eigen::Vector3d::Zero();  // unit, from the accelerometer
  Eigen::Vector3d up_body_gt = Eigen::Vector3d::Zero();   // unit, world +z in the body per ground truth
  double mean_accel_norm_m_s2 = 0;
  double angle_deg = 0;  // between the two
  // groundtruth_left_cam.csv only: the angle under each reading of its quaternion,
  // and the left optical axis's elevation above the horizon and the angle of
  // the image's down axis (+y) to world down.
  bool left_cam_tested = false;
  double angle_if_r_cw_deg = 0, angle_if_r_wc_deg = 0;
  double optical_elevation_if_r_cw_deg = 0, optical_elevation_if_r_wc_deg = 0;
  double image_down_to_world_down_if_r_cw_deg = 0, image_down_to_world_down_if_r_wc_deg = 0;
};

struct ImportReport {
  std::string dataset;
  std::uint64_t t_first_euroc_ns = 0;
  std::size_t stereo_pairs = 0;
  std::size_t unpaired_cam0 = 0, unpaired_cam1 = 0;
  std::size_t imu_samples = 0, imu_dropped = 0;
  double imu_rate_hz = 0;
  std::size_t gt_samples = 0, gt_dropped = 0;
  GtSource gt_source = GtSource::kNone;
  double baseline_m = 0;
  double gt_max_displacement_m = 0;  // body origin, from the first ground-truth sample
  double gt_path_length_m = 0;       // body origin, summed steps
  double gt_rotation_deg = 0;        // largest attitude change from the first sample
  GravityCheck gravity;
};

// Loads DIR and writes the topics (camera infos latched at the start, then
// stereo images, IMU and ground truth in time order) and the
// `rivermap.import` metadata to out_mcap.
Status import_euroc(const std::string& dir, const std::string& out_mcap, const EurocOptions& options,
                    ImportReport* report);

}  // namespace rivermap::import
