// Rectification from CameraInfo (the consumer's side of the import), and a
// check of it: matched features of a rectified pair lie on the same row.
#pragma once

#include <cstddef>

#include <opencv2/core.hpp>

#include "idl/topics.hpp"
#include "platform/core/status.hpp"

namespace rivermap::import {

// cv::initUndistortRectifyMap from k, d, r and the 3x3 part of p.
struct RectifyMaps {
  cv::Mat map_x, map_y;  // CV_32FC1, the rectified image's size = the raw size
};
Result<RectifyMaps> rectify_maps(const msg::CameraInfo& info);
cv::Mat rectify(const cv::Mat& raw, const RectifyMaps& maps);

// An ImagePlane (MONO8) as a cv::Mat header over its data (no copy).
Result<cv::Mat> plane_view(const msg::ImagePlane& plane);

// Corners on the left image (goodFeaturesToTrack), tracked into the right by
// pyramidal LK with a forward-backward check; |dy| of the kept matches.
struct RowError {
  std::size_t matches = 0;
  double median_abs_dy_px = 0;
  double p90_abs_dy_px = 0;
};
RowError stereo_row_error(const cv::Mat& left, const cv::Mat& right);

}  // namespace rivermap::import
