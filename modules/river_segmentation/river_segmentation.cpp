#include "modules/river_segmentation/river_segmentation.hpp"

#include <algorithm>
#include <cmath>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>

namespace rivermap::modules {

namespace {
constexpr std::size_t kImageDepth = 1;   // frames waiting (each 4.7 MB reserved)
constexpr std::size_t kPoseDepth = 64;   // 200 Hz poses between two image steps
constexpr std::size_t kInfoDepth = 2;
constexpr double kMinPoseNorm = 0.5;     // a quaternion further from unit is garbage
constexpr int kExposureStride = 7;       // raw pixels sampled for the exposure check
constexpr std::uint8_t kUnevaluated = 255;
constexpr double kProbScale = 254.0;

TimeNs seconds_to_ns(double s) { return static_cast<TimeNs>(std::llround(s * static_cast<double>(kNsPerSecond))); }
}  // namespace

Status RiverSegmentation::configure(runtime::ModuleContext& ctx) {
  ctx_ = &ctx;
  Result<config::Section> cfg = ctx.config().section(spec().name, kParams);
  if (!cfg) return cfg.status();
  const std::string& texture = cfg->get_string("texture");
  sp_ = SegmenterParams{};
  sp_.width_px = static_cast<int>(cfg->get_int("working_width_px"));
  sp_.height_px = static_cast<int>(cfg->get_int("working_height_px"));
  sp_.patch_px = static_cast<int>(cfg->get_int("patch_px"));
  sp_.use_gradient = texture == "gradient" || texture == "both";
  sp_.use_lbp = texture == "lbp" || texture == "both";
  sp_.gmm_components = static_cast<int>(cfg->get_int("gmm_components"));
  sp_.gmm_iterations = static_cast<int>(cfg->get_int("gmm_iterations"));
  sp_.gmm_var_floor = cfg->get_double("gmm_var_floor");
  sp_.gmm_positives = cfg->get_string("positives") == "gmm";
  sp_.river_confidence = cfg->get_double("river_confidence");
  sp_.min_reflection_examples = static_cast<int>(cfg->get_int("min_reflection_examples"));
  sp_.svm_c = cfg->get_double("svm_c");
  sp_.svm_epochs = static_cast<int>(cfg->get_int("svm_epochs"));
  sp_.svm_prob_scale = cfg->get_double("svm_prob_scale");
  sp_.reflections = cfg->get_bool("reflections");
  sp_.max_corners = static_cast<int>(cfg->get_int("max_corners"));
  sp_.harris_rel_threshold = cfg->get_double("harris_rel_threshold");
  sp_.ncc_threshold = cfg->get_double("ncc_threshold");
  sp_.reflection_min_depth_m = cfg->get_double("reflection_min_depth_m");
  sp_.reflection_max_depth_m = cfg->get_double("reflection_max_depth_m");
  sp_.reflection_band_px = static_cast<int>(cfg->get_int("reflection_band_px"));
  sp_.dense_reflections = cfg->get_bool("dense_reflections");
  sp_.dense_ncc_threshold = cfg->get_double("dense_ncc_threshold");
  sp_.dense_min_depth_m = cfg->get_double("dense_min_depth_m");
  sp_.dense_max_steps = static_cast<int>(cfg->get_int("dense_max_steps"));
  sp_.dense_min_std_dn = cfg->get_double("dense_min_std_dn");
  sp_.dense_flat_chroma_dn = cfg->get_double("dense_flat_chroma_dn");
  sp_.dense_flat_min_ratio = cfg->get_double("dense_flat_min_ratio");
  sp_.dense_flat_max_ratio = cfg->get_double("dense_flat_max_ratio");
  sp_.dense_ncc_chroma_dn = cfg->get_double("dense_ncc_chroma_dn");
  sp_.reflection_floor = cfg->get_double("reflection_floor");
  sp_.river_needs_reflection = cfg->get_bool("river_needs_reflection");
  sp_.river_min_reflected_fraction = cfg->get_double("river_min_reflected_fraction");
  sp_.adaptive = cfg->get_bool("adaptive");
  sp_.lambda = cfg->get_double("lambda");
  sp_.reservoir_capacity = static_cast<int>(cfg->get_int("reservoir_capacity"));
  sp_.reservoir_per_frame = static_cast<int>(cfg->get_int("reservoir_per_frame"));
  sp_.novelty_threshold = cfg->get_double("novelty_threshold");
  if (!sp_.gmm_positives && !sp_.reflections && !sp_.dense_reflections) {
    return Status(ErrorCode::kConfig,
                  "river_segmentation.positives: 'reflections' needs reflections or dense_reflections enabled");
  }
  if (sp_.reflection_min_depth_m >= sp_.reflection_max_depth_m) {
    return Status(ErrorCode::kConfig, "river_segmentation.reflection_min_depth_m must be below reflection_max_depth_m");
  }
  if (!seg_.configure(sp_)) {
    return Status(ErrorCode::kConfig, "river_segmentation: working size must hold at least 2x2 patches");
  }
  water_z_m_ = cfg->get_double("water_plane_z_m");
  dark_dn_ = cfg->get_double("dark_mean_dn");
  saturated_dn_ = cfg->get_double("saturated_mean_dn");
  pose_max_gap_ns_ = seconds_to_ns(cfg->get_double("pose_max_gap_s"));
  rate_.set_period(seconds_to_ns(1.0 / cfg->get_double("rate_hz")));
  // OpenCV's worker threads would run outside the static thread table and
  // allocate there: all its work stays on the perception thread.
  cv::setNumThreads(0);

  full_.assign(msg::IMAGE_MAX_BYTES, 0);
  work_.assign(static_cast<std::size_t>(3 * sp_.width_px * sp_.height_px), 0);
  rx0_.assign(static_cast<std::size_t>(sp_.width_px), 0), rwx_.assign(rx0_.size(), 0.f);
  ry0_.assign(static_cast<std::size_t>(sp_.height_px), 0), rwy_.assign(ry0_.size(), 0.f);
  ux0_.assign(kMaxImageSide_px, 0), uwx_.assign(kMaxImageSide_px, 0.f);
  vy0_.assign(kMaxImageSide_px, 0), uwy_.assign(kMaxImageSide_px, 0.f);
  out_.probability().reserve(msg::RIVER_IMAGE_MAX_PIXELS);
  out_.camera_frame(msg::FRAME_CAMERA_LEFT);

  Result<runtime::Publisher<msg::RiverProbabilityImage>> pub = ctx.advertise(msgs::topics::river_probability);
  if (!pub) return pub.status();
  pub_ = *pub;
  Status st = ctx.subscribe(msgs::topics::stereo_image, kImageDepth, [this](const msg::StereoImage& m) { on_image(m); });
  if (!st) return st;
  st = ctx.subscribe(msgs::topics::camera_info_left, kInfoDepth, [this](const msg::CameraInfo& m) { on_info(m); });
  if (!st) return st;
  const bool truth = cfg->get_string("pose_source") == "ground_truth";
  return ctx.subscribe(truth ? msgs::topics::gt_pose : msgs::topics::pose, kPoseDepth,
                       [this](const msg::PoseEstimate& m) { on_pose(m); });
}

void RiverSegmentation::fault(runtime::Severity s, std::uint16_t code, const char* text) {
  ctx_->report_fault(s, code, text);
  fault_active_ = true;
}

void RiverSegmentation::on_pose(const msg::PoseEstimate& m) {
  const auto& p = m.position_m();
  const auto& q = m.orientation_q();
  const Eigen::Quaterniond quat(q[0], q[1], q[2], q[3]);
  const bool finite = std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]) && std::isfinite(quat.norm());
  // push refuses a pose not newer than the newest.
  if (!finite || quat.norm() < kMinPoseNorm || m.frame() != msg::FRAME_WORLD_ENU ||
      !poses_.push(Pose{static_cast<TimeNs>(m.timestamp_sample()), quat.normalized(), Eigen::Vector3d(p[0], p[1], p[2])})) {
    ++counters_.bad_poses;
  }
}

void RiverSegmentation::on_info(const msg::CameraInfo& m) {
  const auto& k = m.k();
  const auto& q = m.q_body_camera();
  const Eigen::Quaterniond quat(q[0], q[1], q[2], q[3]);
  bool ok = m.camera_frame() == msg::FRAME_CAMERA_LEFT && m.width_px() > 0 && m.height_px() > 0 &&
            m.width_px() <= kMaxImageSide_px && m.height_px() <= kMaxImageSide_px && k[0] > 0 && k[4] > 0 &&
            std::isfinite(quat.norm()) && quat.norm() > kMinPoseNorm;
  for (double v : k) ok = ok && std::isfinite(v);
  for (double v : m.t_body_camera_m()) ok = ok && std::isfinite(v);
  if (!ok) {
    have_info_ = false;
    ++counters_.no_calibration;
    fault(runtime::Severity::kError, kFaultNoCalibration, "camera info invalid");
    return;
  }
  k_full_ << k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8];
  t_body_cam_ = Eigen::Vector3d(m.t_body_camera_m()[0], m.t_body_camera_m()[1], m.t_body_camera_m()[2]);
  q_body_cam_ = quat.normalized();
  set_tables(m.width_px(), m.height_px());
  have_info_ = true;
}

void RiverSegmentation::set_tables(int w, int h) {
  cam_w_ = w, cam_h_ = h;
  const auto table = [](int n_dst, std::vector<int>& i0, std::vector<float>& wt, double step, int last) {
    for (int d = 0; d < n_dst; ++d) {
      const double s = std::clamp((d + 0.5) * step - 0.5, 0.0, static_cast<double>(last));
      const int i = std::min(static_cast<int>(s), std::max(last - 1, 0));
      i0[static_cast<std::size_t>(d)] = i;
      wt[static_cast<std::size_t>(d)] = static_cast<float>(s - i);
    }
  };
  // Camera -> working (resize), bilinear at pixel centres.
  table(sp_.width_px, rx0_, rwx_, static_cast<double>(w) / sp_.width_px, w - 1);
  table(sp_.height_px, ry0_, rwy_, static_cast<double>(h) / sp_.height_px, h - 1);
  // Camera pixel -> patch-centre grid (centres at ps/2 - 0.5 + i ps in working px).
  const double ps = sp_.patch_px;
  const double sx = static_cast<double>(sp_.width_px) / w, sy = static_cast<double>(sp_.height_px) / h;
  for (int u = 0; u < w; ++u) {
    const double x = (u + 0.5) * sx - 0.5;
    const double g = std::clamp((x - (ps / 2 - 0.5)) / ps, 0.0, static_cast<double>(seg_.patches_x() - 1));
    const int i = std::min(static_cast<int>(g), seg_.patches_x() - 2);
    ux0_[static_cast<std::size_t>(u)] = i;
    uwx_[static_cast<std::size_t>(u)] = static_cast<float>(g - i);
  }
  for (int v = 0; v < h; ++v) {
    const double y = (v + 0.5) * sy - 0.5;
    const double g = std::clamp((y - (ps / 2 - 0.5)) / ps, 0.0, static_cast<double>(seg_.patches_y() - 1));
    const int i = std::min(static_cast<int>(g), seg_.patches_y() - 2);
    vy0_[static_cast<std::size_t>(v)] = i;
    uwy_[static_cast<std::size_t>(v)] = static_cast<float>(g - i);
  }
}

void RiverSegmentation::publish() {
  if (const Status st = pub_.publish(out_); !st) {
    fault(runtime::Severity::kError, kFaultPublish, "river_probability publish failed");
    return;
  }
  ++counters_.published;
}

void RiverSegmentation::publish_unevaluated(const msg::StereoImage& m, int w, int h, float row, float slope) {
  if (w <= 0 || h <= 0 || static_cast<std::size_t>(w) * static_cast<std::size_t>(h) > msg::RIVER_IMAGE_MAX_PIXELS) return;
  out_.timestamp_sample(m.timestamp_sample());
  out_.width_px(static_cast<std::uint16_t>(w));
  out_.height_px(static_cast<std::uint16_t>(h));
  out_.horizon_row_px(row);
  out_.horizon_slope(slope);
  out_.probability().assign(static_cast<std::size_t>(w) * static_cast<std::size_t>(h), kUnevaluated);  // within reserve
  publish();
}

void RiverSegmentation::on_image(const msg::StereoImage& m) {
  ++counters_.images;
  const TimeNs t = static_cast<TimeNs>(m.timestamp_sample());
  if (!rate_.take(t)) {
    ++counters_.skipped;
    return;
  }
  ++counters_.processed;
  const msg::ImagePlane& plane = m.left();
  const int w = plane.width_px(), h = plane.height_px();
  const float nan = std::nanf("");
  if (plane.encoding() != msg::PIXEL_ENCODING_BAYER_RGGB8 || w < 2 || h < 2 || w > kMaxImageSide_px ||
      h > kMaxImageSide_px || plane.stride_bytes() < static_cast<std::uint32_t>(w) ||
      plane.data().size() < static_cast<std::size_t>(plane.stride_bytes()) * static_cast<std::size_t>(h) ||
      static_cast<std::size_t>(3 * w * h) > full_.size()) {
    ++counters_.bad_image;
    fault(runtime::Severity::kError, kFaultBadImage, "left image: not BAYER_RGGB8 or inconsistent size");
    publish_unevaluated(m, w, h, nan, nan);
    return;
  }
  if (!have_info_ || cam_w_ != w || cam_h_ != h) {
    ++counters_.no_calibration;
    fault(runtime::Severity::kError, kFaultNoCalibration, "no camera info matching the image size");
    publish_unevaluated(m, w, h, nan, nan);
    return;
  }
  Pose pose;
  if (!pose_at(t, pose)) {
    ++counters_.no_pose;
    fault(runtime::Severity::kWarning, kFaultNoPose, "no pose at the image time");
    publish_unevaluated(m, w, h, nan, nan);
    return;
  }
  // Geometry at full resolution: horizon for the output.
  const Eigen::Matrix3d r_world_cam = (pose.q * q_body_cam_).toRotationMatrix();
  const double cam_z = (pose.p_m + pose.q * t_body_cam_).z() - water_z_m_;
  WaterGeometry full_geo{.k = k_full_, .r_world_cam = r_world_cam, .height_m = cam_z};
  const Eigen::Vector3d l = full_geo.horizon();
  const double centre_u = 0.5 * (w - 1);
  const bool has_row = std::fabs(l.y()) > 1e-9 * l.norm();
  const float row = has_row ? static_cast<float>(-(l.x() * centre_u + l.z()) / l.y()) : nan;
  const float slope = has_row ? static_cast<float>(-l.x() / l.y()) : nan;
  // Exposure check on the raw mosaic.
  double sum = 0.0;
  std::size_t n = 0;
  for (int y = 0; y < h; y += kExposureStride) {
    const std::uint8_t* r = &plane.data()[static_cast<std::size_t>(y) * plane.stride_bytes()];
    for (int x = 0; x < w; x += kExposureStride) sum += r[x], ++n;
  }
  const double mean = sum / static_cast<double>(n);
  if (mean < dark_dn_ || mean > saturated_dn_) {
    ++counters_.exposure;
    fault(runtime::Severity::kWarning, kFaultExposure, mean < dark_dn_ ? "black frame" : "saturated frame");
    publish_unevaluated(m, w, h, row, slope);
    return;
  }
  // Which image corners see the water.
  int corners_below = 0;
  for (int k = 0; k < 4; ++k) {
    const double u = (k & 1) ? w - 0.5 : -0.5, v = (k & 2) ? h - 0.5 : -0.5;
    corners_below += l.dot(Eigen::Vector3d(u, v, 1.0)) < 0.0 ? 1 : 0;
  }
  if (corners_below == 0) {
    ++counters_.all_sky;
    fault(runtime::Severity::kInfo, kFaultAllSky, "horizon below the image: no water in view");
    publish_unevaluated(m, w, h, row, slope);
    return;
  }
  const bool all_water = corners_below == 4;

  // Demosaic (RGGB: R at (0,0), which OpenCV names BayerBG) and resize.
  const cv::Mat raw(h, w, CV_8UC1, const_cast<std::uint8_t*>(plane.data().data()), plane.stride_bytes());
  cv::Mat bgr(h, w, CV_8UC3, full_.data());
  cv::cvtColor(raw, bgr, cv::COLOR_BayerBG2BGR);
  if (bgr.data != full_.data()) {  // OpenCV reallocated: would break the memory contract
    ++counters_.bad_image;
    fault(runtime::Severity::kError, kFaultBadImage, "demosaic reallocated its output");
    publish_unevaluated(m, w, h, row, slope);
    return;
  }
  const std::size_t fs = static_cast<std::size_t>(3 * w);
  for (int y = 0; y < sp_.height_px; ++y) {
    const std::size_t y0 = static_cast<std::size_t>(ry0_[static_cast<std::size_t>(y)]);
    const std::size_t y1 = std::min<std::size_t>(y0 + 1, static_cast<std::size_t>(h - 1));
    const float fy = rwy_[static_cast<std::size_t>(y)];
    std::uint8_t* dst = &work_[static_cast<std::size_t>(y) * 3 * static_cast<std::size_t>(sp_.width_px)];
    for (int x = 0; x < sp_.width_px; ++x) {
      const std::size_t x0 = static_cast<std::size_t>(rx0_[static_cast<std::size_t>(x)]);
      const std::size_t x1 = std::min<std::size_t>(x0 + 1, static_cast<std::size_t>(w - 1));
      const float fx = rwx_[static_cast<std::size_t>(x)];
      for (std::size_t c = 0; c < 3; ++c) {
        const float a = full_[y0 * fs + 3 * x0 + c], b = full_[y0 * fs + 3 * x1 + c];
        const float cc = full_[y1 * fs + 3 * x0 + c], d = full_[y1 * fs + 3 * x1 + c];
        const float v = (a + (b - a) * fx) * (1 - fy) + (cc + (d - cc) * fx) * fy;
        dst[3 * static_cast<std::size_t>(x) + c] = static_cast<std::uint8_t>(v + 0.5f);
      }
    }
  }
  // Working-resolution geometry: x_w = S x_full.
  const double sx = static_cast<double>(sp_.width_px) / w, sy = static_cast<double>(sp_.height_px) / h;
  Eigen::Matrix3d s;
  s << sx, 0, 0.5 * sx - 0.5, 0, sy, 0.5 * sy - 0.5, 0, 0, 1;
  const WaterGeometry work_geo{.k = s * k_full_, .r_world_cam = r_world_cam, .height_m = cam_z};
  const bool trained = seg_.segment(work_.data(), work_geo.horizon(), work_geo, stats_);
  if (all_water) {
    ++counters_.all_water;
    fault(runtime::Severity::kWarning, kFaultAllWater, "horizon above the image: no non-river examples");
  } else if (!trained) {
    ++counters_.no_training;
    fault(runtime::Severity::kWarning, kFaultNoTraining, "no SVM this frame (a class had no examples)");
  } else if (fault_active_) {
    ctx_->clear_fault();
    fault_active_ = false;
  }

  // Bilinear over patch centres to the camera resolution; 255 above the horizon.
  const std::span<const float> prob = seg_.patch_probability();
  const int nx = seg_.patches_x();
  out_.timestamp_sample(m.timestamp_sample());
  out_.width_px(static_cast<std::uint16_t>(w));
  out_.height_px(static_cast<std::uint16_t>(h));
  out_.horizon_row_px(row);
  out_.horizon_slope(slope);
  out_.probability().resize(static_cast<std::size_t>(w) * static_cast<std::size_t>(h));  // within reserve
  std::uint8_t* o = out_.probability().data();
  for (int v = 0; v < h; ++v) {
    const int j = vy0_[static_cast<std::size_t>(v)];
    const float fy = uwy_[static_cast<std::size_t>(v)];
    const float* r0 = &prob[static_cast<std::size_t>(j * nx)];
    const float* r1 = r0 + nx;
    // Pixels with l . (u, v, 1) >= 0 are at or above the horizon.
    const double base = l.y() * v + l.z();
    for (int u = 0; u < w; ++u) {
      std::uint8_t& px = o[static_cast<std::size_t>(v * w + u)];
      if (l.x() * u + base >= 0.0) {
        px = kUnevaluated;
        continue;
      }
      const int i = ux0_[static_cast<std::size_t>(u)];
      const float fx = uwx_[static_cast<std::size_t>(u)];
      const float p = (r0[i] + (r0[i + 1] - r0[i]) * fx) * (1 - fy) + (r1[i] + (r1[i + 1] - r1[i]) * fx) * fy;
      px = static_cast<std::uint8_t>(std::clamp(p, 0.0f, 1.0f) * kProbScale + 0.5f);  // rounded (>= 0)
    }
  }
  publish();
}

}  // namespace rivermap::modules
