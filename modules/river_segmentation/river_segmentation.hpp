// river_segmentation: self-supervised river segmentation of the left camera
// (Chambers et al., "Perception for a River Mapping Robot", Section IV).
//
// Inputs
//   rt/sensors/stereo/image          StereoImage, left plane BAYER_RGGB8 (1024x768 on the vehicle)
//   rt/sensors/stereo/left/camera_info  CameraInfo: K [px] and the mounting
//                                    (t_body_camera_m, q_body_camera = body FRD <- optical)
//   rt/gt/pose | rt/estimation/pose  PoseEstimate (world ENU <- body FRD), per `pose_source`;
//                                    a ring of kPoseRing poses, slerp at the image's timestamp_sample
// Output
//   rt/perception/river_probability  RiverProbabilityImage at the camera's FULL resolution,
//                                    FRAME_CAMERA_LEFT, timestamp_sample = the image's;
//                                    byte = round(254 * P(river)); 255 = not evaluated: every
//                                    pixel above the horizon (nothing there is river and it is
//                                    not on the water plane, so the river map must not use it),
//                                    and the whole image of a frame that could not be segmented
//                                    (bad frame, no pose, no calibration). eval counts 255 as
//                                    not river. horizon_row_px at column (width - 1) / 2 and
//                                    horizon_slope [px/px]; NaN when unknown.
// Rate: `rate_hz` (default 2 Hz) of the incoming frames, the rest skipped.
//
// Per processed frame (working resolution, default 640x480):
//   1. Demosaic (RGGB = OpenCV's COLOR_BayerBG), bilinear resize to the working size.
//   2. Horizon = vanishing line of the water plane l = K^-T n (n = world up in the camera).
//   3. Patches (patch_px): CIE Lab mean + std, texture (`texture`: rotation-invariant
//      uniform LBP histogram by default, chosen by the ablation on simulator frames in
//      test/sim_segmentation_test.cpp; gradient energy mean |dI/dx|, |dI/dy| the alternative).
//   4. GMMs (EM, diagonal) above / below the horizon -> P(river) per patch.
//   5. IV-A (`reflections`): Harris corners above the horizon; each corner's mirror
//      image about the water plane (camera height from the pose) lies on a curve
//      parameterised by the unknown depth; searched +- reflection_band_px with NCC of
//      the vertically flipped patch; matches make the patch under the reflection a
//      river example.
//   5b. Dense reflections (`dense_reflections`, beyond the paper): every below-horizon
//      patch, flipped, is matched along the segment where the scene it would mirror
//      lies (mirror_source_segment, object depth dense_min_depth_m..infinity): by NCC
//      (> dense_ncc_threshold, chroma within dense_ncc_chroma_dn compared at the
//      source's lightness) or, where either window is flat (the sky), by colour
//      (dense_flat_*). A match is a river example, never a novelty negative, and its
//      P(river) is at least reflection_floor. On the simulator the water that mirrors
//      the sky is otherwise called sky, and the GMM calls wide banks confident river.
//   6. IV-B (`adaptive`): P_old = GMM over a reservoir of earlier frames' river patches
//      (age k kept with probability lambda^k); eta = log P_cur / P_old; below-horizon
//      patches with eta > novelty_threshold are non-river examples.
//   7. Linear SVM (dual coordinate descent) on the examples: river = the reflection
//      matches (`positives: reflections`; a frame with fewer than
//      min_reflection_examples takes the GMM-confident patches) or, the paper's rule,
//      the GMM-confident patches and the matches (`positives: gmm`); non-river = the
//      above-horizon and the novel patches. Every patch scored, P = sigmoid(svm_prob_scale
//      * score); bilinear over patch centres to full resolution.
//
// Faults (report_fault; the output named is published, never NaN):
//   kFaultNoCalibration  error    no camera info, or it does not match the image: all 255
//   kFaultBadImage       error    wrong encoding / size / stride: all 255 (if the size is usable)
//   kFaultNoPose         warning  no pose at the image time: all 255, horizon NaN
//   kFaultExposure       warning  black or saturated frame: all 255, horizon filled
//   kFaultAllSky         info     horizon below the image: all 255 (no water in view)
//   kFaultAllWater       warning  horizon above the image: no non-river examples; the last
//                                 frame's SVM (else the below-horizon GMM posterior)
//   kFaultNoTraining     warning  no SVM this frame (one class missing): the same fallback
//   kFaultPublish        error
//
// Memory budget: 40 MiB, counted in configure: the image subscription ring (one
// StereoImage reserved to its bounds, 4.7 MB), the full-resolution BGR image
// (2.4 MB), the working planes (Lab, grey, gradients, LBP, Harris: ~9 MB at 640x480;
// the reflection searches' integral images of Lab, grey and grey^2: 7.4 MB),
// patch descriptors, GMM/SVM buffers, the reservoir, the output message (0.8 MB).
// After configure nothing allocates (tests: test::AllocationScope); OpenCV writes
// only into headers over these buffers (the pointer is checked after each call),
// and cv::setNumThreads(0) keeps its work on its thread: kMapping, since it
// feeds only the 2 Hz river map, and its 60-300 ms steps would hold back
// visual odometry on the perception thread.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "modules/river_segmentation/segmenter.hpp"
#include "platform/geometry/pose_history.hpp"
#include "platform/runtime/module.hpp"
#include "platform/runtime/rate_gate.hpp"

namespace rivermap::modules {

class RiverSegmentation final : public runtime::Module {
 public:
  static constexpr std::uint16_t kFaultNoCalibration = 500;
  static constexpr std::uint16_t kFaultBadImage = 501;
  static constexpr std::uint16_t kFaultNoPose = 502;
  static constexpr std::uint16_t kFaultExposure = 503;
  static constexpr std::uint16_t kFaultAllSky = 504;
  static constexpr std::uint16_t kFaultAllWater = 505;
  static constexpr std::uint16_t kFaultNoTraining = 506;
  static constexpr std::uint16_t kFaultPublish = 507;
  static constexpr std::size_t kPoseRing = 128;     // 0.64 s of 200 Hz poses
  static constexpr int kMaxImageSide_px = 2048;

  static constexpr std::array<config::ParamSpec, 43> kParams{{
      {.key = "pose_source", .type = config::ParamType::kEnum, .unit = "", .default_value = "ground_truth",
       .choices = "ground_truth|estimate", .description = "ground_truth = rt/gt/pose, estimate = rt/estimation/pose"},
      {.key = "pose_max_gap_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0.1", .min = 0.001,
       .max = 2, .description = "the image time may lie this far outside the pose ring (nearest pose used)"},
      {.key = "rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "2", .min = 0.1, .max = 15,
       .description = "frames processed per second; the others are skipped"},
      {.key = "working_width_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "640", .min = 64,
       .max = 2048, .description = "working resolution (the image is resized to it)"},
      {.key = "working_height_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "480", .min = 48,
       .max = 2048, .description = "working resolution"},
      {.key = "patch_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "16", .min = 4, .max = 64,
       .description = "patch side at the working resolution"},
      {.key = "texture", .type = config::ParamType::kEnum, .unit = "", .default_value = "lbp",
       .choices = "gradient|lbp|both|none", .description = "texture part of the descriptor (colour: Lab mean + std)"},
      {.key = "gmm_components", .type = config::ParamType::kInt, .unit = "1", .default_value = "3", .min = 1, .max = 8,
       .description = "components of each appearance GMM"},
      {.key = "gmm_iterations", .type = config::ParamType::kInt, .unit = "1", .default_value = "12", .min = 1,
       .max = 100, .description = "EM iterations"},
      {.key = "gmm_var_floor", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.01", .min = 1e-6,
       .max = 10, .description = "lowest variance of a descriptor dimension (descriptors are ~unit scale)"},
      {.key = "positives", .type = config::ParamType::kEnum, .unit = "", .default_value = "reflections",
       .choices = "gmm|reflections", .description = "river examples: gmm = the paper's GMM-confident patches and the "
       "reflection matches, reflections = the matches alone"},
      {.key = "min_reflection_examples", .type = config::ParamType::kInt, .unit = "1", .default_value = "20",
       .min = 0, .max = 100000, .description = "positives = reflections: a frame with fewer matches uses the GMM examples"},
      {.key = "river_confidence", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.9", .min = 0.5,
       .max = 1, .description = "GMM P(river) above which a below-horizon patch is a river example"},
      {.key = "svm_c", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.001", .min = 1e-4,
       .max = 1e4, .description = "SVM soft-margin constant (small: strong regularisation; measured best on the sim)"},
      {.key = "svm_epochs", .type = config::ParamType::kInt, .unit = "1", .default_value = "15", .min = 1, .max = 200,
       .description = "dual coordinate descent passes"},
      {.key = "svm_prob_scale", .type = config::ParamType::kDouble, .unit = "1", .default_value = "2", .min = 0.01,
       .max = 100, .description = "P(river) = sigmoid(scale * SVM score)"},
      {.key = "reflections", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "IV-A: reflections of Harris corners become river examples"},
      {.key = "max_corners", .type = config::ParamType::kInt, .unit = "1", .default_value = "48", .min = 1,
       .max = 512, .description = "strongest corners above the horizon searched (at most one per patch)"},
      {.key = "harris_rel_threshold", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.01",
       .min = 0, .max = 1, .description = "corner response relative to the frame's strongest"},
      {.key = "ncc_threshold", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.8", .min = 0,
       .max = 1, .description = "NCC of the flipped patch for an object-reflection pair"},
      {.key = "reflection_min_depth_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "2",
       .min = 0.1, .max = 1000, .description = "nearest depth of a corner searched"},
      {.key = "reflection_max_depth_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "200",
       .min = 1, .max = 100000, .description = "farthest depth of a corner searched"},
      {.key = "reflection_band_px", .type = config::ParamType::kInt, .unit = "px", .default_value = "2", .min = 0,
       .max = 16, .description = "searched either side of the reflection curve (working px)"},
      {.key = "dense_reflections", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "every below-horizon patch matched against its mirror source (beyond the paper's corners)"},
      {.key = "dense_ncc_threshold", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.6",
       .min = 0, .max = 1, .description = "NCC of a flipped patch with its mirror source for a dense match"},
      {.key = "dense_min_depth_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "5",
       .min = 0.1, .max = 1000, .description = "nearest mirrored object searched, from the water point"},
      {.key = "dense_max_steps", .type = config::ParamType::kInt, .unit = "1", .default_value = "96", .min = 1,
       .max = 4096, .description = "samples along a patch's mirror-source segment"},
      {.key = "dense_min_std_dn", .type = config::ParamType::kDouble, .unit = "DN", .default_value = "4", .min = 0,
       .max = 128, .description = "grey std below which a patch is flat and matches by colour, not NCC"},
      {.key = "dense_flat_chroma_dn", .type = config::ParamType::kDouble, .unit = "DN", .default_value = "10",
       .min = 0, .max = 255, .description = "Lab chroma distance of a flat patch to its mirror source"},
      {.key = "dense_flat_min_ratio", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.55",
       .min = 0, .max = 10, .description = "lowest lightness of a flat match relative to its source"},
      {.key = "dense_flat_max_ratio", .type = config::ParamType::kDouble, .unit = "1", .default_value = "1.1",
       .min = 0, .max = 10, .description = "highest lightness of a flat match relative to its source"},
      {.key = "dense_ncc_chroma_dn", .type = config::ParamType::kDouble, .unit = "DN", .default_value = "8",
       .min = 0, .max = 255, .description = "Lab chroma distance of an NCC match to its source (255: unchecked)"},
      {.key = "river_needs_reflection", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "a connected region called river with too few reflection matches in it is dropped"},
      {.key = "river_min_reflected_fraction", .type = config::ParamType::kDouble, .unit = "1",
       .default_value = "0.05", .min = 0, .max = 1,
       .description = "... fewer matches than this fraction of its patches (and at least one)"},
      {.key = "reflection_floor", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.8", .min = 0,
       .max = 1, .description = "P(river) of a reflection-matched patch is at least this (0: matches only train)"},
      {.key = "adaptive", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
       .description = "IV-B: novelty against earlier frames' river appearance"},
      {.key = "lambda", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.8", .min = 0.01,
       .max = 0.99, .description = "a patch from the k-th previous frame is kept with probability lambda^k"},
      {.key = "reservoir_capacity", .type = config::ParamType::kInt, .unit = "1", .default_value = "2048", .min = 16,
       .max = 65536, .description = "river patches remembered (fixed memory)"},
      {.key = "reservoir_per_frame", .type = config::ParamType::kInt, .unit = "1", .default_value = "300", .min = 1,
       .max = 65536, .description = "river patches offered per frame (steady state ~ this / (1 - lambda))"},
      {.key = "novelty_threshold", .type = config::ParamType::kDouble, .unit = "1", .default_value = "8", .min = 0,
       .max = 1000, .description = "eta [nats] above which a below-horizon patch is novel (non-river example)"},
      {.key = "water_plane_z_m", .type = config::ParamType::kDouble, .unit = "m", .default_value = "0",
       .min = -10000, .max = 10000, .description = "water surface height in FRAME_WORLD_ENU"},
      {.key = "dark_mean_dn", .type = config::ParamType::kDouble, .unit = "DN", .default_value = "6", .min = 0,
       .max = 128, .description = "a frame with a lower mean is black (not segmented)"},
      {.key = "saturated_mean_dn", .type = config::ParamType::kDouble, .unit = "DN", .default_value = "249",
       .min = 128, .max = 255, .description = "a frame with a higher mean is saturated (not segmented)"},
  }};

  struct Counters {
    std::uint64_t images = 0, processed = 0, skipped = 0, published = 0;
    std::uint64_t no_pose = 0, bad_image = 0, no_calibration = 0, exposure = 0, all_sky = 0, all_water = 0;
    std::uint64_t no_training = 0, bad_poses = 0;
  };

  runtime::ModuleSpec spec() const override {
    return {.name = "river_segmentation", .thread = runtime::ThreadClass::kMapping,
            .memory_budget_bytes = 40u * 1024u * 1024u};
  }
  Status configure(runtime::ModuleContext& ctx) override;

  const Counters& counters() const { return counters_; }
  const msg::RiverProbabilityImage& last_output() const { return out_; }
  const SegmentStats& last_stats() const { return stats_; }
  const RiverSegmenter& segmenter() const { return seg_; }
  // The working BGR image of the last processed frame (tests, tools).
  const std::uint8_t* working_bgr() const { return work_.data(); }

 private:
  using Pose = geometry::TimedPose;
  void on_image(const msg::StereoImage& m);
  void on_pose(const msg::PoseEstimate& m);
  void on_info(const msg::CameraInfo& m);
  bool pose_at(TimeNs t, Pose& out) const { return poses_.at(t, pose_max_gap_ns_, out); }
  // Publishes an all-255 image of w x h (when it fits) with the given horizon.
  void publish_unevaluated(const msg::StereoImage& m, int w, int h, float row, float slope);
  void publish();
  void fault(runtime::Severity s, std::uint16_t code, const char* text);
  void set_tables(int w, int h);

  runtime::ModuleContext* ctx_ = nullptr;
  runtime::Publisher<msg::RiverProbabilityImage> pub_;
  RiverSegmenter seg_;
  SegmenterParams sp_;
  SegmentStats stats_;
  Counters counters_;
  msg::RiverProbabilityImage out_;
  geometry::PoseHistory<kPoseRing> poses_;
  TimeNs pose_max_gap_ns_ = 0;
  runtime::RateGate rate_;
  // Calibration (from camera info).
  bool have_info_ = false;
  int cam_w_ = 0, cam_h_ = 0;
  Eigen::Matrix3d k_full_ = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t_body_cam_ = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q_body_cam_ = Eigen::Quaterniond::Identity();
  double water_z_m_ = 0.0, dark_dn_ = 0.0, saturated_dn_ = 255.0;
  // Buffers.
  std::vector<std::uint8_t> full_, work_;
  std::vector<int> rx0_, ry0_, ux0_, vy0_;      // resize / upsample source indices
  std::vector<float> rwx_, rwy_, uwx_, uwy_;    // and weights
  bool fault_active_ = false;
};

}  // namespace rivermap::modules
