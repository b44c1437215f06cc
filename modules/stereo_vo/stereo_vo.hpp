// stereo_vo: StereoScan-style stereo visual odometry (Chambers et al., "Perception
// for a River Mapping Robot", Section V, after Geiger et al.'s libviso2, ref. [20]);
// the algorithm is rivermap::vo::StereoOdometry (stereo_odometry.hpp).
//
// Inputs
//   rt/sensors/stereo/image               StereoImage, both planes MONO8 or BAYER_RGGB8 (RGGB =
//                                         OpenCV's BayerBG, demosaicked to grey), the size of the
//                                         camera info, at most max_width_px x max_height_px
//   rt/sensors/stereo/{left,right}/camera_info  CameraInfo: K, D, R, P (P_right[3] = -fx b);
//                                         t_body_camera_m / q_body_camera of the RAW camera.
//                                         D = 0, R = I, K = P (the simulator): the images are used
//                                         as they are; otherwise both are rectified with maps from
//                                         cv::initUndistortRectifyMap (radtan) or cv::fisheye's
//                                         (equidistant), built once per calibration into buffers
//                                         allocated in configure, then applied per frame by our
//                                         own fixed-point bilinear remap (cv::remap allocates).
// Output
//   rt/estimation/visual_odometry         VisualOdometry (idl/msg/visual_odometry.idl), one per
//                                         processed pair except the very first: relative pose
//                                         body_prev <- body_cur (FRAME_BODY_FRD) between the
//                                         reference pair (timestamp_sample_prev_ns) and this one
//                                         (timestamp_sample), from the framing Kalman filter, with
//                                         its 6x6 covariance (translation [m], rotation vector
//                                         [rad], left perturbation in body_prev). Camera motion is
//                                         mapped to the body with the rectified left camera's
//                                         mounting T_body_cam = (q_body_camera R^T, t_body_camera_m).
//                                         Messages chain: a message whose timestamp_sample_prev_ns
//                                         is the previous message's timestamp_sample follows it;
//                                         BLANK / FROZEN / FAILED_FEW_FEATURES (too few detections)
//                                         keep the reference, so the next message spans the gap.
//                                         accumulated_* chains the messages that advanced the
//                                         reference (debugging only; the graph estimator owns
//                                         rt/estimation/pose).
// Rate: every pair (5-15 Hz); thread kPerception, not the estimator's: there
// its 40-140 ms steps held back the IMU propagation
// (rt/estimation/pose_highrate) that the laser registration waits for, and
// with it every scan's velocity limits (docs/architecture.md, timing).
//
// Faults (report_fault; status in the message; the motion is the filter's prediction with
// its grown covariance, never NaN):
//   kFaultNoCalibration  error    no / inconsistent camera info     (VO_STATUS_NO_CALIBRATION)
//   kFaultBadImage       error    encoding / size / stride mismatch (VO_STATUS_NO_CALIBRATION)
//   kFaultBlank          warning  left or right std dev < blank_std_dn (VO_STATUS_BLANK_IMAGE)
//   kFaultFrozen         warning  left image bytes identical to the previous (VO_STATUS_FROZEN_IMAGE)
//   kFaultFewFeatures    warning  too few detections or circular matches (VO_STATUS_FAILED_FEW_FEATURES)
//   kFaultRansac         warning  too few inliers / no convergence  (VO_STATUS_FAILED_RANSAC)
//   kFaultPublish        error
//
// Memory budget: 64 MiB, counted in configure (~37 MB used at the 1024x768 maximum): the
// image subscription ring (one StereoImage reserved to its bounds, 4.7 MB), the previous
// left plane (2.4 MB), demosaic buffers (1.6 MB), rectification maps (9.4 MB), the
// odometry's images, filter planes and four feature sets (~13 MB).
// Speed (one core, CPU time, bench_stereo_vo on rendered 1024x768 pairs, 22k features per
// image): ~19 ms per pair, 18-21 ms across runs on the loaded board (detect ~9, match ~7.5,
// motion ~2.4); EuRoC 752x480: ~8 ms per module step including rectification (odometry ~6.3);
// the SIMD remap (simd.hpp) took the rest of the step (rectification, checks) from a median
// 1.76 to 1.00 ms (stereo_vo_euroc_test, 10 runs each, 2026-12-25).
// After configure nothing allocates (tests: test::AllocationScope); OpenCV writes only into
// headers over these buffers (checked); cv::remap allocates, so the remap is our own;
// cv::setNumThreads(0) keeps OpenCV's work on this thread. Rebuilding the maps for a new
// calibration runs OpenCV's initUndistortRectifyMap, which allocates small temporaries
// (once per calibration, not per frame).
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "modules/stereo_vo/stereo_odometry.hpp"
#include "platform/runtime/module.hpp"

namespace rivermap::modules {

class StereoVo final : public runtime::Module {
 public:
  static constexpr std::uint16_t kFaultNoCalibration = 600;
  static constexpr std::uint16_t kFaultBadImage = 601;
  static constexpr std::uint16_t kFaultBlank = 602;
  static constexpr std::uint16_t kFaultFrozen = 603;
  static constexpr std::uint16_t kFaultFewFeatures = 604;
  static constexpr std::uint16_t kFaultRansac = 605;
  static constexpr std::uint16_t kFaultPublish = 606;

  static constexpr std::array<config::ParamSpec, 22> kParams{{
      {.key = "max_width_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "1024", .min = 64,
       .max = 2048, .description = "largest image accepted (buffers are allocated for it)"},
      {.key = "max_height_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "768", .min = 64,
       .max = 2048, .description = "largest image accepted"},
      {.key = "nms_radius_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "5", .min = 1, .max = 16,
       .description = "non-maximum suppression half window of the blob/corner responses"},
      {.key = "detect_threshold", .type = config::ParamType::kInt, .unit = "1", .default_value = "50", .min = 1,
       .max = 10000, .description = "least |filter response| of a feature (libviso2's nms_tau)"},
      {.key = "bucket_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "32", .min = 8, .max = 512,
       .description = "bucket side for the start features (spatial spread)"},
      {.key = "starts_per_bucket", .type = config::ParamType::kInt, .unit = "1", .default_value = "4", .min = 1,
       .max = 16, .description = "strongest left features matched per bucket"},
      {.key = "max_features", .type = config::ParamType::kInt, .unit = "1", .default_value = "32768", .min = 64,
       .max = 262144, .description = "detections kept per image"},
      {.key = "max_disparity_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "128", .min = 8,
       .max = 1024, .description = "stereo search range (nearest depth = fx b / this)"},
      {.key = "search_radius_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "48", .min = 4,
       .max = 512, .description = "temporal search half window around the predicted position"},
      {.key = "match_radius_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "160", .min = 4,
       .max = 1024, .description = "temporal search half window without a motion prediction"},
      {.key = "refine_radius_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "4", .min = 1,
       .max = 8, .description = "sub-pixel Lucas-Kanade patch half width"},
      {.key = "epipolar_tolerance_px", .type = config::ParamType::kDouble, .unit = "px", .default_value = "1.0",
       .min = 0.05, .max = 10, .description = "largest row difference of a refined stereo match"},
      {.key = "ransac_iterations", .type = config::ParamType::kInt, .unit = "1", .default_value = "64", .min = 1,
       .max = 10000, .description = "3-point RANSAC samples per frame (fixed)"},
      {.key = "inlier_threshold_px", .type = config::ParamType::kDouble, .unit = "px", .default_value = "2.0",
       .min = 0.1, .max = 50, .description = "inlier when the 4-vector reprojection residual norm is below"},
      {.key = "min_matches", .type = config::ParamType::kInt, .unit = "1", .default_value = "20", .min = 3,
       .max = 10000, .description = "fewer detections or circular matches: FAILED_FEW_FEATURES"},
      {.key = "min_inliers", .type = config::ParamType::kInt, .unit = "1", .default_value = "12", .min = 3,
       .max = 10000, .description = "fewer RANSAC inliers: FAILED_RANSAC"},
      {.key = "kalman", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "publish the framing Kalman filter's motion (false: the raw estimate)"},
      {.key = "jerk_sigma_m_s3", .type = config::ParamType::kDouble, .unit = "m/s^3", .default_value = "4.0",
       .min = 1e-4, .max = 1e4, .description = "white-jerk density of the translation (constant acceleration model)"},
      {.key = "jerk_sigma_rad_s3", .type = config::ParamType::kDouble, .unit = "rad/s^3", .default_value = "4.0",
       .min = 1e-4, .max = 1e4, .description = "white-jerk density of the rotation"},
      {.key = "blank_std_dn", .type = config::ParamType::kDouble, .unit = "DN", .default_value = "2.0", .min = 0,
       .max = 128, .description = "an image with a lower grey standard deviation is blank"},
      {.key = "frozen_check", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "flag a left image byte-identical to the previous one"},
      {.key = "seed", .type = config::ParamType::kInt, .unit = "1", .default_value = "1", .min = 0, .max = 1e15,
       .description = "RANSAC sampler seed (deterministic replay)"},
  }};

  struct Counters {
    std::uint64_t images = 0, published = 0, ok = 0, blank = 0, frozen = 0, few_features = 0, ransac_failed = 0;
    std::uint64_t bad_image = 0, no_calibration = 0, infos = 0, remapped = 0;
  };

  runtime::ModuleSpec spec() const override {
    return {.name = "stereo_vo", .thread = runtime::ThreadClass::kPerception,
            .memory_budget_bytes = 64u * 1024u * 1024u};
  }
  Status configure(runtime::ModuleContext& ctx) override;

  const Counters& counters() const { return counters_; }
  const msg::VisualOdometry& last_output() const { return out_; }
  const vo::StereoOdometry& odometry() const { return vo_; }
  // Rectified left camera in the body (for tools and tests).
  const vo::Rigid& body_camera() const { return body_cam_; }

 private:
  void on_image(const msg::StereoImage& m);
  void on_info(const msg::CameraInfo& m, bool right);
  bool setup_calibration();
  bool to_gray(const msg::ImagePlane& plane, int side, std::uint8_t* dst);
  void remap_bilinear(const std::uint8_t* src, std::size_t side, std::uint8_t* dst) const;
  void publish(const msg::StereoImage& m, msg::VoStatus status, const vo::FrameResult& r, bool advances);
  void fault(runtime::Severity s, std::uint16_t code, const char* text);

  runtime::ModuleContext* ctx_ = nullptr;
  runtime::Publisher<msg::VisualOdometry> pub_;
  vo::StereoOdometry vo_;
  vo::Params vp_;
  Counters counters_;
  msg::VisualOdometry out_;
  std::array<msg::CameraInfo, 2> info_{};
  std::array<bool, 2> have_info_{false, false};
  bool calibrated_ = false, remap_ = false, have_prev_left_ = false, fault_active_ = false;
  int w_ = 0, h_ = 0, max_w_ = 0, max_h_ = 0;
  double blank_std_dn_ = 0;
  bool frozen_check_ = true;
  vo::Rigid body_cam_;                       // body <- rectified left camera
  vo::Rigid acc_;                            // body_first <- body_ref
  std::vector<std::uint8_t> prev_left_;      // raw left plane of the previous pair
  std::array<std::vector<std::uint8_t>, 2> demosaic_;   // grey before rectification
  std::array<std::vector<std::int16_t>, 2> map_xy_;     // CV_16SC2, then int32 source offsets in place
  std::array<std::vector<std::uint16_t>, 2> map_a_;     // CV_16UC1
};

}  // namespace rivermap::modules
