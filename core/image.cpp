// Grey conversion and rectification with maps computed once per calibration.
#include "core/image.h"

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

namespace vodom {

cv::Mat to_grey8(const cv::Mat& image) {
  cv::Mat grey = image;
  if (image.channels() == 3) {
    cv::cvtColor(image, grey, cv::COLOR_BGR2GRAY);
  } else if (image.channels() == 4) {
    cv::cvtColor(image, grey, cv::COLOR_BGRA2GRAY);
  }
  if (grey.depth() == CV_16U) {
    cv::Mat out;
    grey.convertTo(out, CV_8U, 1.0 / 257.0);
    return out;
  }
  if (grey.depth() != CV_8U) {
    cv::Mat out;
    grey.convertTo(out, CV_8U);
    return out;
  }
  return grey;
}

bool grey_pair(const StereoFrame& frame, cv::Mat grey[2]) {
  grey[0] = to_grey8(frame.left);
  grey[1] = to_grey8(frame.right);
  return !grey[0].empty() && !grey[1].empty() && grey[0].size() == grey[1].size();
}

RectificationMaps make_rectification_maps(const StereoCalibration& c, cv::Size size) {
  RectificationMaps maps;
  maps.size = size;
  if (c.rectified_input) {
    maps.identity = true;
    return maps;
  }
  cv::initUndistortRectifyMap(cv::Mat(c.K_left), c.dist_left, cv::Mat(c.R_left), cv::Mat(c.P_left), size,
                              CV_16SC2, maps.left_x, maps.left_y);
  cv::initUndistortRectifyMap(cv::Mat(c.K_right), c.dist_right, cv::Mat(c.R_right), cv::Mat(c.P_right), size,
                              CV_16SC2, maps.right_x, maps.right_y);
  return maps;
}

namespace {
cv::Mat remap_with(const cv::Mat& grey, const cv::Mat& mx, const cv::Mat& my, bool identity) {
  if (identity) return grey;
  cv::Mat out;
  remap_bilinear(grey, mx, my, out);
  return out;
}
}  // namespace

void rectify_into(const RectificationMaps& maps, bool right_camera, const cv::Mat& grey, cv::Mat& out) {
  if (maps.identity) {
    grey.copyTo(out);
    return;
  }
  remap_bilinear(grey, right_camera ? maps.right_x : maps.left_x, right_camera ? maps.right_y : maps.left_y,
                 out);
}

cv::Mat ImagePool::acquire(cv::Size size, int border) {
  const cv::Size whole(size.width + 2 * border, size.height + 2 * border);
  const cv::Rect view(border, border, size.width, size.height);
  for (cv::Mat& buffer : buffers_) {
    // Held by the pool alone: nobody can see it change.
    if (buffer.size() == whole && buffer.u != nullptr && buffer.u->refcount == 1) return buffer(view);
  }
  cv::Mat buffer(whole, CV_8U, cv::Scalar(0));
  constexpr std::size_t kMaxBuffers = 6;  // beyond this, holders keep their images to themselves
  if (buffers_.size() < kMaxBuffers) buffers_.push_back(buffer);
  return buffer(view);
}

cv::Mat rectify_left(const RectificationMaps& maps, const cv::Mat& grey) {
  return remap_with(grey, maps.left_x, maps.left_y, maps.identity);
}

cv::Mat rectify_right(const RectificationMaps& maps, const cv::Mat& grey) {
  return remap_with(grey, maps.right_x, maps.right_y, maps.identity);
}

}  // namespace vodom
