#include "tools/import/rectify.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

namespace rivermap::import {

namespace {
constexpr int kMaxCorners = 600;
constexpr double kCornerQuality = 0.01;
constexpr double kCornerMinDistance_px = 8.0;
constexpr int kLkWindow_px = 21;
constexpr int kLkPyramidLevels = 3;
constexpr double kForwardBackwardMax_px = 0.5;  // a match must track back to where it started
constexpr double kMaxNegativeDisparity_px = 2.0;  // the right image sees points further left
constexpr double kMaxDy_px = 40.0;                // beyond this a match is wrong, not misaligned

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  const std::size_t k = std::min(v.size() - 1, static_cast<std::size_t>(q * static_cast<double>(v.size())));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}
}  // namespace

Result<RectifyMaps> rectify_maps(const msg::CameraInfo& info) {
  if (info.width_px() == 0 || info.height_px() == 0) return Status(ErrorCode::kCorrupt, "camera info without a size");
  const cv::Matx33d K(info.k().data());
  const cv::Matx33d R(info.r().data());
  const cv::Matx33d P(info.p()[0], info.p()[1], info.p()[2], info.p()[4], info.p()[5], info.p()[6], info.p()[8],
                      info.p()[9], info.p()[10]);
  cv::Mat D;
  if (info.distortion_model() == msg::DISTORTION_RADTAN) {
    D = cv::Mat(cv::Matx<double, 5, 1>(info.d().data()));
  } else if (info.distortion_model() != msg::DISTORTION_NONE) {
    return Status(ErrorCode::kUnsupported, "only radtan and no distortion are rectified here");
  }
  RectifyMaps maps;
  cv::initUndistortRectifyMap(K, D, R, P, cv::Size(info.width_px(), info.height_px()), CV_32FC1, maps.map_x,
                              maps.map_y);
  return maps;
}

cv::Mat rectify(const cv::Mat& raw, const RectifyMaps& maps) {
  cv::Mat out;
  cv::remap(raw, out, maps.map_x, maps.map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT);
  return out;
}

Result<cv::Mat> plane_view(const msg::ImagePlane& plane) {
  if (plane.encoding() != msg::PIXEL_ENCODING_MONO8) return Status(ErrorCode::kUnsupported, "plane is not MONO8");
  if (plane.data().size() < static_cast<std::size_t>(plane.height_px()) * plane.stride_bytes() ||
      plane.stride_bytes() < plane.width_px()) {
    return Status(ErrorCode::kCorrupt, "plane data shorter than height x stride");
  }
  // cv::Mat wants a non-const pointer; the header is only read from.
  return cv::Mat(plane.height_px(), plane.width_px(), CV_8UC1, const_cast<std::uint8_t*>(plane.data().data()),
                 plane.stride_bytes());
}

RowError stereo_row_error(const cv::Mat& left, const cv::Mat& right) {
  std::vector<cv::Point2f> pl, pr, back;
  cv::goodFeaturesToTrack(left, pl, kMaxCorners, kCornerQuality, kCornerMinDistance_px);
  RowError out;
  if (pl.empty()) return out;
  std::vector<unsigned char> ok, ok_back;
  std::vector<float> err;
  const cv::Size win(kLkWindow_px, kLkWindow_px);
  cv::calcOpticalFlowPyrLK(left, right, pl, pr, ok, err, win, kLkPyramidLevels);
  cv::calcOpticalFlowPyrLK(right, left, pr, back, ok_back, err, win, kLkPyramidLevels);
  std::vector<double> dy;
  for (std::size_t i = 0; i < pl.size(); ++i) {
    if (!ok[i] || !ok_back[i] || cv::norm(back[i] - pl[i]) > kForwardBackwardMax_px) continue;
    const double d = pl[i].x - pr[i].x;
    const double ady = std::abs(pr[i].y - pl[i].y);
    if (d < -kMaxNegativeDisparity_px || ady > kMaxDy_px) continue;
    dy.push_back(ady);
  }
  out.matches = dy.size();
  out.median_abs_dy_px = percentile(dy, 0.5);
  out.p90_abs_dy_px = percentile(dy, 0.9);
  return out;
}

}  // namespace rivermap::import
