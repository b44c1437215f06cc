#include "modules/stereo_vo/stereo_vo.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>

#include "modules/stereo_vo/simd.hpp"

namespace rivermap::modules {

namespace {
constexpr std::size_t kImageDepth = 1;  // pairs waiting (each 4.7 MB reserved)
constexpr std::size_t kInfoDepth = 2;
constexpr double kCalibTolerance = 1e-9;  // relative: K = P, R = I, cx_left = cx_right
constexpr int kBlankStride = 4;           // [px] subsampling of the blank check
constexpr double kMinQuatNorm = 0.5;

bool finite_all(const double* v, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i)
    if (!std::isfinite(v[i])) return false;
  return true;
}

// Grey-level standard deviation on a grid (cheap; a blank frame has none).
double grey_std(const std::uint8_t* img, int w, int h) {
  double s = 0, s2 = 0;
  std::size_t n = 0;
  for (int y = 0; y < h; y += kBlankStride) {
    const std::uint8_t* r = img + static_cast<std::ptrdiff_t>(y) * w;
    for (int x = 0; x < w; x += kBlankStride) s += r[x], s2 += static_cast<double>(r[x]) * r[x], ++n;
  }
  const double mean = s / static_cast<double>(n);
  return std::sqrt(std::max(s2 / static_cast<double>(n) - mean * mean, 0.0));
}

void put_rigid(const vo::Rigid& t, std::array<double, 3>& p, std::array<double, 4>& q) {
  const Eigen::Quaterniond qq(t.r);
  p = {t.t.x(), t.t.y(), t.t.z()};
  q = {qq.w(), qq.x(), qq.y(), qq.z()};
}
}  // namespace

Status StereoVo::configure(runtime::ModuleContext& ctx) {
  ctx_ = &ctx;
  Result<config::Section> cfg = ctx.config().section("stereo_vo", kParams);
  if (!cfg) return cfg.status();
  max_w_ = static_cast<int>(cfg->get_int("max_width_px"));
  max_h_ = static_cast<int>(cfg->get_int("max_height_px"));
  vp_.nms_radius_px = static_cast<int>(cfg->get_int("nms_radius_px"));
  vp_.detect_threshold = static_cast<int>(cfg->get_int("detect_threshold"));
  vp_.bucket_px = static_cast<int>(cfg->get_int("bucket_px"));
  vp_.starts_per_bucket = static_cast<int>(cfg->get_int("starts_per_bucket"));
  vp_.max_features = static_cast<int>(cfg->get_int("max_features"));
  vp_.max_disparity_px = static_cast<int>(cfg->get_int("max_disparity_px"));
  vp_.search_radius_px = static_cast<int>(cfg->get_int("search_radius_px"));
  vp_.match_radius_px = static_cast<int>(cfg->get_int("match_radius_px"));
  vp_.refine_radius_px = static_cast<int>(cfg->get_int("refine_radius_px"));
  vp_.epipolar_tolerance_px = cfg->get_double("epipolar_tolerance_px");
  vp_.ransac_iterations = static_cast<int>(cfg->get_int("ransac_iterations"));
  vp_.inlier_threshold_px = cfg->get_double("inlier_threshold_px");
  vp_.min_matches = static_cast<int>(cfg->get_int("min_matches"));
  vp_.min_inliers = static_cast<int>(cfg->get_int("min_inliers"));
  vp_.kalman = cfg->get_bool("kalman");
  vp_.jerk_sigma_m_s3 = cfg->get_double("jerk_sigma_m_s3");
  vp_.jerk_sigma_rad_s3 = cfg->get_double("jerk_sigma_rad_s3");
  vp_.seed = static_cast<std::uint64_t>(cfg->get_int("seed"));
  blank_std_dn_ = cfg->get_double("blank_std_dn");
  frozen_check_ = cfg->get_bool("frozen_check");
  if (!vo_.configure(vp_, max_w_, max_h_)) return Status(ErrorCode::kConfig, "stereo_vo: inconsistent parameters");
  cv::setNumThreads(0);  // OpenCV's workers would run (and allocate) outside the thread table

  const std::size_t px = static_cast<std::size_t>(max_w_) * static_cast<std::size_t>(max_h_);
  prev_left_.assign(msg::IMAGE_MAX_BYTES, 0);
  for (int s = 0; s < 2; ++s) {
    demosaic_[static_cast<std::size_t>(s)].assign(px, 0);
    map_xy_[static_cast<std::size_t>(s)].assign(2 * px, 0);
    map_a_[static_cast<std::size_t>(s)].assign(px, 0);
  }
  Result<runtime::Publisher<msg::VisualOdometry>> pub = ctx.advertise(msgs::topics::visual_odometry);
  if (!pub) return pub.status();
  pub_ = *pub;
  Status st = ctx.subscribe(msgs::topics::stereo_image, kImageDepth, [this](const msg::StereoImage& m) { on_image(m); });
  if (!st) return st;
  st = ctx.subscribe(msgs::topics::camera_info_left, kInfoDepth, [this](const msg::CameraInfo& m) { on_info(m, false); });
  if (!st) return st;
  return ctx.subscribe(msgs::topics::camera_info_right, kInfoDepth,
                       [this](const msg::CameraInfo& m) { on_info(m, true); });
}

void StereoVo::fault(runtime::Severity s, std::uint16_t code, const char* text) {
  ctx_->report_fault(s, code, text);
  fault_active_ = true;
}

void StereoVo::on_info(const msg::CameraInfo& m, bool right) {
  ++counters_.infos;
  const std::size_t side = right ? 1 : 0;
  const msg::Frame want = right ? msg::FRAME_CAMERA_RIGHT : msg::FRAME_CAMERA_LEFT;
  const auto& q = m.q_body_camera();
  const double qn = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  const bool ok = m.camera_frame() == want && m.width_px() >= 64 && m.height_px() >= 64 && m.width_px() <= max_w_ &&
                  m.height_px() <= max_h_ && finite_all(m.k().data(), 9) && finite_all(m.d().data(), 5) &&
                  finite_all(m.r().data(), 9) && finite_all(m.p().data(), 12) && finite_all(m.t_body_camera_m().data(), 3) &&
                  std::isfinite(qn) && qn > kMinQuatNorm && m.p()[0] > 0 && m.p()[5] > 0;
  if (!ok) {
    have_info_[side] = false;
    calibrated_ = false;
    ++counters_.no_calibration;
    fault(runtime::Severity::kError, kFaultNoCalibration, "camera info invalid");
    return;
  }
  info_[side] = m;
  have_info_[side] = true;
  if (have_info_[0] && have_info_[1]) calibrated_ = setup_calibration();
}

bool StereoVo::setup_calibration() {
  const msg::CameraInfo& l = info_[0];
  const msg::CameraInfo& r = info_[1];
  const auto& pl = l.p();
  const auto& pr = r.p();
  const double scale = std::max(pl[0], 1.0);
  const bool same = l.width_px() == r.width_px() && l.height_px() == r.height_px() &&
                    std::fabs(pl[0] - pr[0]) <= kCalibTolerance * scale && std::fabs(pl[5] - pr[5]) <= kCalibTolerance * scale &&
                    std::fabs(pl[2] - pr[2]) <= kCalibTolerance * scale && std::fabs(pl[6] - pr[6]) <= kCalibTolerance * scale &&
                    pr[3] < 0;
  vo::Intrinsics k{.width_px = l.width_px(), .height_px = l.height_px(), .fx_px = pl[0], .fy_px = pl[5],
                   .cx_px = pl[2], .cy_px = pl[6], .baseline_m = -pr[3] / pr[0]};
  if (!same || !vo_.set_camera(k)) {
    fault(runtime::Severity::kError, kFaultNoCalibration, "left/right camera info do not form a rectified pair");
    return false;
  }
  w_ = k.width_px, h_ = k.height_px;
  // Already rectified when D = 0, R = I and K equals P's left 3x3.
  const auto ideal = [&](const msg::CameraInfo& c) {
    bool id = true;
    for (double d : c.d()) id = id && d == 0.0;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) {
        id = id && std::fabs(c.r()[static_cast<std::size_t>(3 * i + j)] - (i == j ? 1.0 : 0.0)) <= kCalibTolerance;
        id = id && std::fabs(c.k()[static_cast<std::size_t>(3 * i + j)] - c.p()[static_cast<std::size_t>(4 * i + j)]) <=
                       kCalibTolerance * scale;
      }
    }
    return id;
  };
  remap_ = !(ideal(l) && ideal(r));
  if (remap_) {
    for (std::size_t s = 0; s < 2; ++s) {
      const msg::CameraInfo& c = info_[s];
      const cv::Mat kk(3, 3, CV_64F, const_cast<double*>(c.k().data()));
      const cv::Mat rr(3, 3, CV_64F, const_cast<double*>(c.r().data()));
      const cv::Mat pp(3, 4, CV_64F, const_cast<double*>(c.p().data()));
      cv::Mat m1(h_, w_, CV_16SC2, map_xy_[s].data()), m2(h_, w_, CV_16UC1, map_a_[s].data());
      if (c.distortion_model() == msg::DISTORTION_EQUIDISTANT) {
        const cv::Mat dd(1, 4, CV_64F, const_cast<double*>(c.d().data()));
        cv::fisheye::initUndistortRectifyMap(kk, dd, rr, pp.colRange(0, 3), cv::Size(w_, h_), CV_16SC2, m1, m2);
      } else {
        const cv::Mat dd(1, 5, CV_64F, const_cast<double*>(c.d().data()));
        cv::initUndistortRectifyMap(kk, dd, rr, pp.colRange(0, 3), cv::Size(w_, h_), CV_16SC2, m1, m2);
      }
      if (m1.data != reinterpret_cast<std::uint8_t*>(map_xy_[s].data()) ||
          m2.data != reinterpret_cast<std::uint8_t*>(map_a_[s].data())) {
        fault(runtime::Severity::kError, kFaultNoCalibration, "rectification maps reallocated");
        return false;
      }
      // In place: the (x, y) pair of each pixel becomes the int32 offset of its
      // source pixel in a contiguous w x h image, -1 when the 2x2 support leaves it.
      std::int16_t* xy = map_xy_[s].data();
      for (std::size_t i = 0; i < static_cast<std::size_t>(w_) * static_cast<std::size_t>(h_); ++i) {
        const int sx = xy[2 * i], sy = xy[2 * i + 1];
        const std::int32_t o = (sx < 0 || sy < 0 || sx + 1 >= w_ || sy + 1 >= h_) ? -1 : sy * w_ + sx;
        std::memcpy(&xy[2 * i], &o, sizeof(o));
      }
    }
  }
  // body <- rectified left: the raw mounting composed with raw <- rectified (R^T).
  const auto& q = l.q_body_camera();
  const Eigen::Matrix3d r_body_raw = Eigen::Quaterniond(q[0], q[1], q[2], q[3]).normalized().toRotationMatrix();
  Eigen::Matrix3d r_rect_raw;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r_rect_raw(i, j) = l.r()[static_cast<std::size_t>(3 * i + j)];
  body_cam_.r = r_body_raw * r_rect_raw.transpose();
  body_cam_.t = Eigen::Vector3d(l.t_body_camera_m()[0], l.t_body_camera_m()[1], l.t_body_camera_m()[2]);
  acc_ = vo::Rigid{};
  have_prev_left_ = false;
  return true;
}

bool StereoVo::to_gray(const msg::ImagePlane& plane, int side, std::uint8_t* dst) {
  const cv::Mat raw(h_, w_, CV_8UC1, const_cast<std::uint8_t*>(plane.data().data()), plane.stride_bytes());
  std::uint8_t* grey_buf = remap_ ? demosaic_[static_cast<std::size_t>(side)].data() : dst;
  cv::Mat grey(h_, w_, CV_8UC1, grey_buf);
  const bool direct = remap_ && plane.encoding() == msg::PIXEL_ENCODING_MONO8 && plane.stride_bytes() == static_cast<std::uint32_t>(w_);
  if (plane.encoding() == msg::PIXEL_ENCODING_BAYER_RGGB8) {
    cv::cvtColor(raw, grey, cv::COLOR_BayerBG2GRAY);
  } else if (!direct) {
    raw.copyTo(grey);  // contiguous (the remap offsets assume stride = width)
  }
  if (grey.data != grey_buf) return false;
  if (remap_) remap_bilinear(direct ? plane.data().data() : grey_buf, static_cast<std::size_t>(side), dst);
  return true;
}

// cv::remap allocates its block buffers on every call, so the fixed-point maps
// (CV_16SC2 integer source pixel + CV_16UC1 5+5-bit fraction) are applied here,
// by the SIMD twin of the build (simd.hpp): bilinear with OpenCV's 32x32
// interpolation grid, 0 where the 2x2 block leaves the source.
void StereoVo::remap_bilinear(const std::uint8_t* src, std::size_t side, std::uint8_t* dst) const {
  const auto* ofs = reinterpret_cast<const std::int32_t*>(map_xy_[side].data());
  const std::size_t n = static_cast<std::size_t>(w_) * static_cast<std::size_t>(h_);
  vo::simd::Native::remap_bilinear(src, n, w_, ofs, map_a_[side].data(), n, dst);
}

void StereoVo::publish(const msg::StereoImage& m, msg::VoStatus status, const vo::FrameResult& r, bool advances) {
  // Camera motion to the body: T_b = A T_c A^-1; left perturbations map by Ad_A.
  vo::Rigid rel = body_cam_ * r.prev_cur * body_cam_.inverse();
  vo::Matrix6d cov = vo::adjoint(body_cam_) * r.covariance * vo::adjoint(body_cam_).transpose();
  if (!rel.r.allFinite() || !rel.t.allFinite() || !cov.allFinite()) {  // never publish NaN
    rel = vo::Rigid{};
    cov = vo::Matrix6d::Identity() * 1e4;
    if (status == msg::VO_STATUS_OK) status = msg::VO_STATUS_FAILED_RANSAC;
  }
  const vo::Rigid acc = acc_ * rel;
  if (advances) acc_ = acc;
  out_.timestamp_sample(m.timestamp_sample());
  out_.timestamp_sample_prev_ns(static_cast<std::uint64_t>(r.t_prev_ns));
  out_.status(status);
  put_rigid(rel, out_.translation_m(), out_.rotation_q());
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 6; ++j) out_.covariance()[static_cast<std::size_t>(6 * i + j)] = 0.5 * (cov(i, j) + cov(j, i));
  out_.inlier_count(static_cast<std::uint32_t>(r.inliers));
  out_.match_count(static_cast<std::uint32_t>(r.matches));
  out_.reprojection_rms_px(status == msg::VO_STATUS_OK ? static_cast<float>(r.rms_px) : std::nanf(""));
  put_rigid(acc, out_.accumulated_position_m(), out_.accumulated_orientation_q());
  if (const Status st = pub_.publish(out_); !st) {
    fault(runtime::Severity::kError, kFaultPublish, "visual_odometry publish failed");
    return;
  }
  ++counters_.published;
}

void StereoVo::on_image(const msg::StereoImage& m) {
  ++counters_.images;
  const auto t = static_cast<std::int64_t>(m.timestamp_sample());
  if (!calibrated_) {
    ++counters_.no_calibration;
    fault(runtime::Severity::kError, kFaultNoCalibration, "no usable camera info");
    publish(m, msg::VO_STATUS_NO_CALIBRATION, vo_.predict_only(t, vo::FrameStatus::kFewFeatures), false);
    return;
  }
  const auto plane_ok = [&](const msg::ImagePlane& p) {
    return (p.encoding() == msg::PIXEL_ENCODING_MONO8 || p.encoding() == msg::PIXEL_ENCODING_BAYER_RGGB8) &&
           p.width_px() == w_ && p.height_px() == h_ && p.stride_bytes() >= static_cast<std::uint32_t>(w_) &&
           p.data().size() >= static_cast<std::size_t>(p.stride_bytes()) * static_cast<std::size_t>(h_);
  };
  if (!plane_ok(m.left()) || !plane_ok(m.right()) ||
      static_cast<std::size_t>(m.left().stride_bytes()) * static_cast<std::size_t>(h_) > prev_left_.size()) {
    ++counters_.bad_image;
    fault(runtime::Severity::kError, kFaultBadImage, "stereo image: encoding or size does not match the camera info");
    publish(m, msg::VO_STATUS_NO_CALIBRATION, vo_.predict_only(t, vo::FrameStatus::kFewFeatures), false);
    return;
  }
  if (!to_gray(m.left(), 0, vo_.input_left()) || !to_gray(m.right(), 1, vo_.input_right())) {
    ++counters_.bad_image;
    fault(runtime::Severity::kError, kFaultBadImage, "OpenCV reallocated an output buffer");
    publish(m, msg::VO_STATUS_NO_CALIBRATION, vo_.predict_only(t, vo::FrameStatus::kFewFeatures), false);
    return;
  }
  if (remap_) ++counters_.remapped;
  if (grey_std(vo_.input_left(), w_, h_) < blank_std_dn_ || grey_std(vo_.input_right(), w_, h_) < blank_std_dn_) {
    ++counters_.blank;
    fault(runtime::Severity::kWarning, kFaultBlank, "blank image (no contrast)");
    publish(m, msg::VO_STATUS_BLANK_IMAGE, vo_.predict_only(t, vo::FrameStatus::kFewFeatures), false);
    return;
  }
  // Frozen: the same bytes as the previous left image (a stuck driver or camera).
  const std::size_t bytes = static_cast<std::size_t>(m.left().stride_bytes()) * static_cast<std::size_t>(h_);
  const bool frozen = frozen_check_ && have_prev_left_ && std::memcmp(prev_left_.data(), m.left().data().data(), bytes) == 0;
  std::memcpy(prev_left_.data(), m.left().data().data(), bytes);
  have_prev_left_ = true;
  if (frozen) {
    ++counters_.frozen;
    fault(runtime::Severity::kWarning, kFaultFrozen, "left image identical to the previous one");
    publish(m, msg::VO_STATUS_FROZEN_IMAGE, vo_.predict_only(t, vo::FrameStatus::kFewFeatures), false);
    return;
  }
  const vo::FrameResult& r = vo_.process(t);
  switch (r.status) {
    case vo::FrameStatus::kFirstFrame:
      return;  // nothing to relate it to yet
    case vo::FrameStatus::kOk:
      ++counters_.ok;
      if (fault_active_) {
        ctx_->clear_fault();
        fault_active_ = false;
      }
      publish(m, msg::VO_STATUS_OK, r, true);
      return;
    case vo::FrameStatus::kFewFeatures:
    case vo::FrameStatus::kFewMatches:
      ++counters_.few_features;
      fault(runtime::Severity::kWarning, kFaultFewFeatures, "too few features or circular matches");
      publish(m, msg::VO_STATUS_FAILED_FEW_FEATURES, r, r.status == vo::FrameStatus::kFewMatches);
      return;
    case vo::FrameStatus::kRansacFailed:
      ++counters_.ransac_failed;
      fault(runtime::Severity::kWarning, kFaultRansac, "RANSAC found too few inliers");
      publish(m, msg::VO_STATUS_FAILED_RANSAC, r, true);
      return;
  }
}

}  // namespace rivermap::modules
