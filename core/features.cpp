// Shi-Tomasi and Lucas-Kanade through OpenCV, with the thesis' rejection rules.
#include "core/features.h"

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <opencv2/core/hal/intrin.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

namespace vodom {

std::vector<cv::Point2f> detect(const cv::Mat& grey, const std::vector<cv::Point2f>& existing,
                                int max_corners, double min_distance_px, const DetectParams& params) {
  std::vector<cv::Point2f> corners;
  if (grey.empty() || max_corners <= 0) return corners;
  cv::Mat mask(grey.size(), CV_8U, cv::Scalar(255));
  const int radius = static_cast<int>(std::lround(params.mask_radius_px));
  for (const cv::Point2f& p : existing) {
    cv::circle(mask, cv::Point(cvRound(p.x), cvRound(p.y)), radius, cv::Scalar(0), cv::FILLED);
  }
  cv::goodFeaturesToTrack(grey, corners, max_corners, params.quality, min_distance_px, mask,
                          params.block_size_px, false);
  return corners;
}

namespace {

bool inside(const cv::Point2f& p, const cv::Size& size) {
  return std::isfinite(p.x) && std::isfinite(p.y) && p.x >= 0 && p.y >= 0 &&
         p.x <= static_cast<float>(size.width - 1) && p.y <= static_cast<float>(size.height - 1);
}

// OpenCV's verdict on a track, the error limit where there is one, and the image.
bool accepted(unsigned char status, float error, const cv::Point2f& p, const cv::Size& size,
              const LkParams& params) {
  return status != 0 && (!params.max_error || error <= *params.max_error) && inside(p, size);
}

FlowResult lucas_kanade(const cv::Mat& from, const cv::Mat& to, const std::vector<cv::Point2f>& points,
                        const LkParams& params) {
  FlowResult result;
  if (points.empty()) return result;
  std::vector<unsigned char> status;
  std::vector<float> error;
  const cv::TermCriteria criteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, params.max_iterations,
                                  params.epsilon_px);
  cv::calcOpticalFlowPyrLK(from, to, points, result.points, status, error,
                           cv::Size(params.window_px, params.window_px), params.max_level, criteria, 0,
                           params.min_eigen);
  result.ok.resize(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    result.ok[i] = accepted(status[i], error[i], result.points[i], to.size(), params);
  }
  return result;
}

}  // namespace

FlowResult track(const cv::Mat& from, const cv::Mat& to, const std::vector<cv::Point2f>& points,
                 const LkParams& params) {
  return lucas_kanade(from, to, points, params);
}

FlowResult match_stereo(const cv::Mat& left, const cv::Mat& right,
                        const std::vector<cv::Point2f>& points_left, const LkParams& params) {
  FlowResult result = lucas_kanade(left, right, points_left, params);
  for (std::size_t i = 0; i < result.ok.size(); ++i) {
    if (points_left[i].x - result.points[i].x <= 0.0f) result.ok[i] = 0;
  }
  return result;
}

bool triangulate(const cv::Matx44d& Q, const cv::Point2f& left, const cv::Point2f& right,
                 Eigen::Vector3d& point) {
  const double disparity = static_cast<double>(left.x) - static_cast<double>(right.x);
  const cv::Vec4d h = Q * cv::Vec4d(left.x, left.y, disparity, 1.0);
  if (!(std::abs(h[3]) > 1e-12)) return false;
  point = Eigen::Vector3d(h[0], h[1], h[2]) / h[3];
  return point.allFinite() && point.z() > 0.0;
}

}  // namespace vodom

// --- Keyframe method ---

namespace vodom {
namespace {

bool valid_at(const cv::Mat& valid, const cv::Point2f& p) {
  if (!inside(p, valid.size())) return false;
  return valid.at<unsigned char>(cvRound(p.y), cvRound(p.x)) != 0;
}

FlowResult lucas_kanade_guided(const Pyramid& from, const Pyramid& to, const std::vector<cv::Point2f>& points,
                               const std::vector<cv::Point2f>& guesses, const LkParams& params,
                               int max_level) {
  FlowResult result;
  if (points.empty()) return result;
  // A pyramid without its derivatives is a source at its base level only
  // (where derivatives_around has filled them in).
  if (!from.complete && std::min(max_level, from.max_level) > 0)
    throw std::logic_error("Lucas-Kanade from a pyramid without the derivatives of its upper levels");
  result.points = guesses;
  std::vector<unsigned char> status;
  std::vector<float> error;
  const cv::TermCriteria criteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, params.max_iterations,
                                  params.epsilon_px);
  cv::calcOpticalFlowPyrLK(from.levels, to.levels, points, result.points, status, error,
                           cv::Size(params.window_px, params.window_px), std::min(max_level, from.max_level),
                           criteria, cv::OPTFLOW_USE_INITIAL_FLOW, params.min_eigen);
  result.ok.resize(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    result.ok[i] = accepted(status[i], error[i], result.points[i], to.size, params);
  }
  return result;
}

}  // namespace

void build_pyramid(const cv::Mat& grey, const LkParams& params, Pyramid& p) {
  p.size = grey.size();
  p.window = cv::Size(params.window_px, params.window_px);
  p.max_level = cv::buildOpticalFlowPyramid(grey, p.levels, p.window, params.max_level, true);
  p.complete = true;
}

void build_pyramid_images(const cv::Mat& grey, const LkParams& params, Pyramid& p) {
  p.size = grey.size();
  p.window = cv::Size(params.window_px, params.window_px);
  // The images as build_pyramid makes them (OpenCV builds the images the
  // same way with or without the derivatives), into buffers of their own.
  p.max_level = cv::buildOpticalFlowPyramid(grey, p.images, p.window, params.max_level, false);
  const std::size_t levels = static_cast<std::size_t>(p.max_level) + 1;
  p.levels.resize(2 * levels);
  for (std::size_t k = 0; k < levels; ++k) {
    const cv::Mat& image = p.images[k];
    p.levels[2 * k] = image;
    // The derivatives' buffer, kept from the last build where it fits: its
    // margin is zero as OpenCV's (a constant border), and stays so, as only
    // the image's own pixels are ever written.
    cv::Mat& deriv = p.levels[2 * k + 1];
    cv::Size whole;
    cv::Point offset;
    if (!deriv.empty()) deriv.locateROI(whole, offset);
    if (deriv.empty() || deriv.type() != CV_16SC2 || deriv.size() != image.size() || offset.x != p.window.width ||
        offset.y != p.window.height || whole != image.size() + p.window * 2) {
      cv::Mat buffer(image.size() + p.window * 2, CV_16SC2, cv::Scalar::all(0));
      deriv = buffer(cv::Rect(cv::Point(p.window.width, p.window.height), image.size()));
    }
  }
  p.complete = false;
}

namespace {

// OpenCV's Scharr derivatives (calcScharrDeriv) of the pixels [x0, x1) x
// [y0, y1) of `image` into `deriv` (CV_16SC2, the image's size): 3-10-3
// smoothing across, a central difference along, the image mirrored at its
// edges without repeating the edge (BORDER_REFLECT_101), in 16-bit integers.
// For patches: each output reads its own nine pixels, which a patch's few
// rows need, where OpenCV's two passes over whole rows are the faster for
// a whole image.
void scharr_into(const cv::Mat& image, cv::Mat& deriv, int x0, int x1, int y0, int y1) {
  const int rows = image.rows, cols = image.cols;
  auto mirror = [](int i, int n) { return i < 0 ? (n > 1 ? 1 : 0) : i >= n ? (n > 1 ? n - 2 : 0) : i; };
  for (int y = y0; y < y1; ++y) {
    const unsigned char* above = image.ptr<unsigned char>(mirror(y - 1, rows));
    const unsigned char* row = image.ptr<unsigned char>(y);
    const unsigned char* below = image.ptr<unsigned char>(mirror(y + 1, rows));
    std::int16_t* out = deriv.ptr<std::int16_t>(y);
    auto across = [&](int x) { return (above[x] + below[x]) * 3 + row[x] * 10; };
    auto along = [&](int x) { return below[x] - above[x]; };
    int x = x0;
    // The edge columns one by one, mirrored.
    for (; x < x1 && x < 1; ++x) {
      const int l = mirror(x - 1, cols), r = mirror(x + 1, cols);
      out[2 * x] = static_cast<std::int16_t>(across(r) - across(l));
      out[2 * x + 1] = static_cast<std::int16_t>((along(r) + along(l)) * 3 + along(x) * 10);
    }
#if CV_SIMD128
    // Eight at a time while every pixel read is inside the image (the last
    // block may write a few past x1, with their own true values).
    const cv::v_int16x8 three = cv::v_setall_s16(3), ten = cv::v_setall_s16(10);
    auto load = [](const unsigned char* p) { return cv::v_reinterpret_as_s16(cv::v_load_expand(p)); };
    for (; x < x1 && x + 8 <= cols - 1; x += 8) {
      const cv::v_int16x8 a0 = load(above + x - 1), r0 = load(row + x - 1), b0 = load(below + x - 1);
      const cv::v_int16x8 a1 = load(above + x), b1 = load(below + x);
      const cv::v_int16x8 a2 = load(above + x + 1), r2 = load(row + x + 1), b2 = load(below + x + 1);
      const cv::v_int16x8 dx = ((a2 + b2) * three + r2 * ten) - ((a0 + b0) * three + r0 * ten);
      const cv::v_int16x8 dy = ((b2 - a2) + (b0 - a0)) * three + (b1 - a1) * ten;
      cv::v_int16x8 low, high;
      cv::v_zip(dx, dy, low, high);
      cv::v_store(out + 2 * x, low);
      cv::v_store(out + 2 * x + 8, high);
    }
#endif
    for (; x < x1; ++x) {
      const int l = mirror(x - 1, cols), r = mirror(x + 1, cols);
      out[2 * x] = static_cast<std::int16_t>(across(r) - across(l));
      out[2 * x + 1] = static_cast<std::int16_t>((along(r) + along(l)) * 3 + along(x) * 10);
    }
  }
}

}  // namespace

void derivatives_around(Pyramid& p, const std::vector<cv::Point2f>& points, int window_px) {
  if (p.complete || p.levels.size() < 2) return;
  const cv::Mat& image = p.levels[0];
  const float half = 0.5f * static_cast<float>(window_px - 1);
  // Lucas-Kanade reads the window from the floor of (point - half) and one
  // pixel past it for interpolation (and its vector loads a little beyond);
  // two pixels of slack on every side.
  constexpr int kSlack = 2;
  const int side = window_px + 1 + 2 * kSlack;
  for (const cv::Point2f& pt : points) {
    if (!std::isfinite(pt.x) || !std::isfinite(pt.y)) continue;
    const int x0 = static_cast<int>(std::floor(pt.x - half)) - kSlack;
    const int y0 = static_cast<int>(std::floor(pt.y - half)) - kSlack;
    const int xa = std::max(0, x0), xb = std::min(image.cols, x0 + side);
    const int ya = std::max(0, y0), yb = std::min(image.rows, y0 + side);
    if (xa < xb && ya < yb) scharr_into(image, p.levels[1], xa, xb, ya, yb);
  }
}

void complete_derivatives(Pyramid& p) {
  if (p.complete || p.levels.empty()) return;
  // Built again from its base image (in place, as before): the same images,
  // and every level's derivatives. OpenCV's own derivatives of the whole
  // pyramid (0.9 ms with the images at 1280x1024) are faster than
  // scharr_into's over every pixel (1.1-1.3 ms).
  const cv::Mat base = p.levels[0];
  LkParams params;
  params.window_px = p.window.width;
  params.max_level = p.max_level;
  build_pyramid(base, params, p);
}

namespace {

bool patch_inside(const cv::Mat& image, cv::Point2f centre, float half) {
  return centre.x - half >= 1.0f && centre.y - half >= 1.0f && centre.x + half < image.cols - 2.0f &&
         centre.y + half < image.rows - 2.0f;
}

}  // namespace

bool refine_scaled(const cv::Mat& from, const cv::Mat& to, cv::Point2f point, float scale, int window_px,
                   int iterations, double epsilon, cv::Point2f& start, bool photometric) {
  constexpr int kMaxSide = 31;
  const int half = std::min(window_px, kMaxSide) / 2;
  const int side = 2 * half + 1;
  const float reach = scale * static_cast<float>(half) + 2.0f;
  if (!(scale > 0.5f && scale < 2.0f) || !patch_inside(from, point, static_cast<float>(half + 2)) ||
      !patch_inside(to, start, reach)) {
    return false;
  }
  // The template on a grid one pixel wider than the window, every sample at
  // the same fraction of a pixel (so with the same weights), then its
  // gradient by central differences, in the units of `to`: a step of
  // `scale` pixels there is one pixel here.
  const int grid_side = side + 2;
  float grid[(kMaxSide + 2) * (kMaxSide + 2)];
  {
    const float gx0 = point.x - static_cast<float>(half + 1), gy0 = point.y - static_cast<float>(half + 1);
    const int x0 = static_cast<int>(gx0), y0 = static_cast<int>(gy0);
    const float ax = gx0 - static_cast<float>(x0), ay = gy0 - static_cast<float>(y0);
    const float w00 = (1 - ax) * (1 - ay), w01 = ax * (1 - ay), w10 = (1 - ax) * ay, w11 = ax * ay;
    for (int r = 0; r < grid_side; ++r) {
      const unsigned char* row = from.ptr<unsigned char>(y0 + r) + x0;
      const unsigned char* next = row + from.step;
      for (int c = 0; c < grid_side; ++c) {
        grid[r * grid_side + c] = w00 * row[c] + w01 * row[c + 1] + w10 * next[c] + w11 * next[c + 1];
      }
    }
  }
  float t[kMaxSide * kMaxSide], gx[kMaxSide * kMaxSide], gy[kMaxSide * kMaxSide];
  float hxx = 0, hxy = 0, hyy = 0;
  const float to_units = 0.5f / scale;
  for (int r = 0, k = 0; r < side; ++r) {
    const float* g = grid + (r + 1) * grid_side + 1;
    for (int c = 0; c < side; ++c, ++k) {
      t[k] = g[c];
      gx[k] = to_units * (g[c + 1] - g[c - 1]);
      gy[k] = to_units * (g[c + grid_side] - g[c - grid_side]);
      hxx += gx[k] * gx[k];
      hxy += gx[k] * gy[k];
      hyy += gy[k] * gy[k];
    }
  }
  const double det = static_cast<double>(hxx) * hyy - static_cast<double>(hxy) * hxy;
  const double trace = static_cast<double>(hxx) + hyy;
  if (!(trace > 0) || !(det > 1e-6 * trace * trace)) return false;
  // Bilinear samples of `to` on the window's grid around p, `scale` pixels
  // apart, in the template's order.
  float sampled[kMaxSide * kMaxSide];
  auto sample_scaled = [&](cv::Point2f p) {
    for (int r = 0, k = 0; r < side; ++r) {
      const float y = p.y + scale * static_cast<float>(r - half);
      const int y0 = static_cast<int>(y);
      const float ay = y - static_cast<float>(y0);
      const unsigned char* row = to.ptr<unsigned char>(y0);
      const unsigned char* next = row + to.step;
      for (int c = 0; c < side; ++c, ++k) {
        const float x = p.x + scale * static_cast<float>(c - half);
        const int x0 = static_cast<int>(x);
        const float ax = x - static_cast<float>(x0);
        const float top = row[x0] + ax * static_cast<float>(row[x0 + 1] - row[x0]);
        const float bottom = next[x0] + ax * static_cast<float>(next[x0 + 1] - next[x0]);
        sampled[k] = top + ay * (bottom - top);
      }
    }
  };
  const int n = side * side;
  cv::Point2f p = start;
  if (photometric) {
    // The patch's own gain and offset with its position: to(x + u) = gain
    // (t - mean t) + offset, by Gauss-Newton on all four (the template's
    // gradient, times the gain, for the image's).
    float mean = 0;
    for (int k = 0; k < n; ++k) mean += t[k];
    mean /= static_cast<float>(n);
    for (int k = 0; k < n; ++k) t[k] -= mean;
    double gain = 1.0, offset = mean;
    for (int it = 0; it < iterations; ++it) {
      if (!patch_inside(to, p, reach)) return false;
      sample_scaled(p);
      Eigen::Matrix4d H = Eigen::Matrix4d::Zero();
      Eigen::Vector4d g = Eigen::Vector4d::Zero();
      for (int k = 0; k < n; ++k) {
        const double e = sampled[k] - gain * t[k] - offset;
        const Eigen::Vector4d J(gain * gx[k], gain * gy[k], -t[k], -1.0);
        H.selfadjointView<Eigen::Lower>().rankUpdate(J);
        g += J * e;
      }
      const Eigen::Vector4d step = H.selfadjointView<Eigen::Lower>().ldlt().solve(-g);
      if (!step.allFinite()) return false;
      p.x += static_cast<float>(step[0]);
      p.y += static_cast<float>(step[1]);
      gain += step[2];
      offset += step[3];
      if (!(gain > 0.25 && gain < 4.0)) return false;
      if (step[0] * step[0] + step[1] * step[1] < epsilon * epsilon) break;
    }
  } else {
    for (int it = 0; it < iterations; ++it) {
      if (!patch_inside(to, p, reach)) return false;
      sample_scaled(p);
      float bx = 0, by = 0;
      for (int k = 0; k < n; ++k) {
        const float e = sampled[k] - t[k];
        bx += gx[k] * e;
        by += gy[k] * e;
      }
      const double ux = -(hyy * bx - hxy * by) / det, uy = -(hxx * by - hxy * bx) / det;
      p.x += static_cast<float>(ux);
      p.y += static_cast<float>(uy);
      if (ux * ux + uy * uy < epsilon * epsilon) break;
    }
  }
  const cv::Point2f moved = p - start;
  if (!(moved.dot(moved) <= 1.0f)) return false;
  start = p;
  return true;
}

double light_variation(const cv::Mat& from, const cv::Mat& to, const std::vector<cv::Point2f>& points,
                       const std::vector<cv::Point2f>& tracked, const std::vector<unsigned char>& ok,
                       const std::vector<float>& scales, int window_px) {
  const int half = std::min(window_px, 31) / 2;
  auto mean_at = [half](const cv::Mat& image, cv::Point2f c, float scale, double& mean) {
    if (!patch_inside(image, c, scale * static_cast<float>(half) + 1.0f)) return false;
    int columns[31];
    for (int q = -half; q <= half; ++q) columns[q + half] = cvRound(c.x + scale * static_cast<float>(q));
    int sum = 0;
    for (int r = -half; r <= half; ++r) {
      const unsigned char* row = image.ptr<unsigned char>(cvRound(c.y + scale * static_cast<float>(r)));
      for (int q = 0; q <= 2 * half; ++q) sum += row[columns[q]];
    }
    mean = static_cast<double>(sum) / ((2 * half + 1) * (2 * half + 1));
    return true;
  };
  std::vector<double> ratios;
  ratios.reserve(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (!ok[i]) continue;
    double a = 0, b = 0;
    const float scale = scales.size() == points.size() ? scales[i] : 1.0f;
    if (!mean_at(from, points[i], 1.0f, a) || !mean_at(to, tracked[i], scale, b) || a < 8 || b < 8) continue;
    ratios.push_back(std::log(b / a));
  }
  // Too few to tell the light's change from the odd track: none.
  constexpr std::size_t kMinTracks = 20;
  if (ratios.size() < kMinTracks) return 0.0;
  auto median = [](std::vector<double>& v) {
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    return v[v.size() / 2];
  };
  const double centre = median(ratios);
  for (double& r : ratios) r = std::abs(r - centre);
  // The median absolute deviation, as the deviation of a normal distribution.
  return 1.4826 * median(ratios);
}

FlowResult track_checked(const Pyramid& from, Pyramid& to, const std::vector<cv::Point2f>& points,
                         const std::vector<cv::Point2f>& guesses, const LkParams& params,
                         double round_trip_px, const cv::Mat& valid_to, const std::vector<float>& scales) {
  FlowResult forward = lucas_kanade_guided(from, to, points, guesses, params, params.max_level);
  if (forward.points.empty()) return forward;
  // The light's change on the tracked patches themselves: where it differs
  // across the image (bands of a rolling shutter under mains light, a
  // shadow), each patch's own gain and offset with its place.
  // Not the patches' median gain where it differs from the image's (an
  // image's mean moves with what comes into view): used to refine every
  // track, it took the ATE of `stations` from 4.1 to 2.5 mm and of
  // `plaster` from 13.1 to 7.2 mm, but doubled the rotation error at their
  // ends (0.05 to 0.11 degrees on `stations`, 0.04 to 0.08 on `line`).
  const bool photometric = params.light_variation &&
                           light_variation(from.image(0), to.image(0), points, forward.points, forward.ok, scales,
                                           params.window_px) > *params.light_variation;
  // It starts where the pyramid left it, a few tenths of a pixel away (the
  // light's two unknowns take a few more steps).
  forward.photometric = photometric;
  const int iterations = photometric ? 5 : 3;
  if (scales.size() == points.size() || photometric) {
    // Below a 1 % change of scale the square window's error is far below the
    // noise: those keep the pyramidal result, which saves the work.
    constexpr float kMinScaleChange = 0.01f;
    for (std::size_t i = 0; i < points.size(); ++i) {
      const float scale = scales.size() == points.size() ? scales[i] : 1.0f;
      if (!forward.ok[i] || (!photometric && std::abs(scale - 1.0f) < kMinScaleChange)) continue;
      if (!refine_scaled(from.image(0), to.image(0), points[i], scale, params.window_px, iterations,
                         params.epsilon_px, forward.points[i], photometric) &&
          photometric) {
        forward.ok[i] = 0;
      }
    }
  }
  // Back from where the forward pass ended, starting at the original point:
  // a track that slid along an edge or onto a different surface does not return.
  std::vector<cv::Point2f> sources, starts;
  std::vector<std::size_t> index;
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (!forward.ok[i] || !valid_at(valid_to, forward.points[i])) {
      forward.ok[i] = 0;
      continue;
    }
    sources.push_back(forward.points[i]);
    starts.push_back(points[i]);
    index.push_back(i);
  }
  // Close to its origin already: the full-resolution level alone. By
  // position alone also where the light varies across the image: that
  // rejects the tracks the light pulled most, where it changes within the
  // patch itself, beyond the patch's one gain and offset (measured on the
  // rolling shutter's bands: ATE 5.9 mm this way, 9.7 mm with the patch's
  // light on the way back too).
  derivatives_around(to, sources, params.window_px);
  const FlowResult backward = lucas_kanade_guided(to, from, sources, starts, params, 0);
  const double limit2 = round_trip_px * round_trip_px;
  for (std::size_t k = 0; k < index.size(); ++k) {
    const cv::Point2f d = backward.points[k] - points[index[k]];
    if (!backward.ok[k] || d.dot(d) > limit2) forward.ok[index[k]] = 0;
  }
  return forward;
}

namespace {

// Shi-Tomasi's score (the smaller eigenvalue of the mean gradient tensor of
// the (2 half + 1)^2 window, gradients in units of full scale per pixel) at
// (x, y); the window and its gradients must lie inside the image.
double min_eigen_at(const cv::Mat& grey, int x0, int y0, int half, double* max_eigen = nullptr) {
  double gxx = 0, gxy = 0, gyy = 0;
  for (int y = y0 - half; y <= y0 + half; ++y) {
    const unsigned char* row = grey.ptr<unsigned char>(y);
    const unsigned char* up = grey.ptr<unsigned char>(y - 1);
    const unsigned char* down = grey.ptr<unsigned char>(y + 1);
    for (int x = x0 - half; x <= x0 + half; ++x) {
      const double gx = 0.5 * (row[x + 1] - row[x - 1]) / 255.0;
      const double gy = 0.5 * (down[x] - up[x]) / 255.0;
      gxx += gx * gx;
      gxy += gx * gy;
      gyy += gy * gy;
    }
  }
  const double n = (2 * half + 1) * (2 * half + 1);
  gxx /= n, gxy /= n, gyy /= n;
  const double spread = std::sqrt((gxx - gyy) * (gxx - gyy) + 4 * gxy * gxy);
  if (max_eigen != nullptr) *max_eigen = 0.5 * (gxx + gyy + spread);
  return 0.5 * (gxx + gyy - spread);
}

bool window_inside(const cv::Mat& grey, int x, int y, int half) {
  return x - half - 1 >= 0 && y - half - 1 >= 0 && x + half + 1 < grey.cols && y + half + 1 < grey.rows;
}

}  // namespace

double estimate_noise_sigma(const cv::Mat& grey, const cv::Mat& valid) {
  // Immerkaer's mask (1996): second differences that cancel any plane, so
  // that smooth shading does not count; for white noise of deviation sigma
  // its response has deviation 6 sigma. The median of its magnitude is
  // robust to the texture that reaches it. Every fourth row is plenty for a
  // median and keeps the cost at a keyframe small.
  constexpr int kRowStep = 4;
  if (grey.rows < 3 || grey.cols < 3) return 0.0;
  CV_Assert(valid.empty() || valid.size() == grey.size());
  std::vector<int> histogram(16 * 255 + 1, 0);
  int count = 0;
  for (int y = 1; y + 1 < grey.rows; y += kRowStep) {
    const unsigned char* up = grey.ptr<unsigned char>(y - 1);
    const unsigned char* row = grey.ptr<unsigned char>(y);
    const unsigned char* down = grey.ptr<unsigned char>(y + 1);
    const unsigned char* usable = valid.empty() ? nullptr : valid.ptr<unsigned char>(y);
    for (int x = 1; x + 1 < grey.cols; ++x) {
      if (usable != nullptr && usable[x] == 0) continue;
      const int l = up[x - 1] - 2 * up[x] + up[x + 1] - 2 * row[x - 1] + 4 * row[x] - 2 * row[x + 1] + down[x - 1] -
                    2 * down[x] + down[x + 1];
      ++histogram[static_cast<std::size_t>(std::abs(l))];
      ++count;
    }
  }
  if (count == 0) return 0.0;
  // The median, interpolated inside its bin (bin b holds [b - 0.5, b + 0.5),
  // bin 0 only [0, 0.5)), so that it is not locked to whole grey levels.
  int below = 0;
  std::size_t bin = 0;
  while (bin + 1 < histogram.size() && 2 * (below + histogram[bin]) < count) below += histogram[bin++];
  const double low = bin == 0 ? 0.0 : bin - 0.5, width = bin == 0 ? 0.5 : 1.0;
  const double median = low + width * (0.5 * count - below) / std::max(1, histogram[bin]);
  // The median of |N(0, 36 sigma^2)| is 0.6745 * 6 sigma.
  return median / (6.0 * 0.6745);
}

std::vector<cv::Point2f> detect_grid(const Pyramid& pyramid, const cv::Mat& valid,
                                     const std::vector<cv::Point2f>& existing, const GridParams& params,
                                     double noise_sigma, GridPass pass, cv::Range cell_rows) {
  std::vector<cv::Point2f> out;
  if (pyramid.empty() || params.cells_x <= 0 || params.cells_y <= 0) return out;
  const cv::Mat& grey = pyramid.image(0);
  if (cell_rows == cv::Range::all()) cell_rows = cv::Range(0, params.cells_y);
  cell_rows.start = std::max(cell_rows.start, 0);
  cell_rows.end = std::min(cell_rows.end, params.cells_y);
  if (cell_rows.empty()) return out;
  const double cell_w = static_cast<double>(grey.cols) / params.cells_x;
  const double cell_h = static_cast<double>(grey.rows) / params.cells_y;
  auto cell_of = [&](const cv::Point2f& p) {
    const int cx = std::clamp(static_cast<int>(p.x / cell_w), 0, params.cells_x - 1);
    const int cy = std::clamp(static_cast<int>(p.y / cell_h), 0, params.cells_y - 1);
    return cy * params.cells_x + cx;
  };
  std::vector<unsigned char> occupied(static_cast<std::size_t>(params.cells_x * params.cells_y), 0);
  for (const cv::Point2f& p : existing) occupied[static_cast<std::size_t>(cell_of(p))] = 1;

  constexpr int kHalf = 3;  // of the Shi-Tomasi window
  if (pass == GridPass::weak) {
    // The noise score is measured at weak_level: no other level will do.
    if (params.weak_level <= 0 || noise_sigma <= 0.0 || pyramid.max_level < params.weak_level) return out;
    // Weak texture (plaster, whitewash, stone), whose gradients are lost in
    // the noise of single pixels: a coarser level of the pyramid averages
    // the noise away and sharpens the texture; there, the best-scoring
    // point of each empty cell is taken when its score stands out of the
    // noise's by weak_noise_factor.
    const int level = params.weak_level;
    // The window and its gradients at that level, in pixels of the base image.
    const float reach = static_cast<float>((kHalf + 1) * (1 << level));
    const cv::Mat& coarse = pyramid.image(level);
    const int scale = 1 << level;
    const double floor =
        params.weak_noise_factor * params.weak_noise_score * noise_sigma * noise_sigma / (255.0 * 255.0);
    for (int cy = cell_rows.start; cy < cell_rows.end; ++cy) {
      for (int cx = 0; cx < params.cells_x; ++cx) {
        if (occupied[static_cast<std::size_t>(cy * params.cells_x + cx)]) continue;
        const int xa = static_cast<int>(std::ceil(cx * cell_w / scale)), xb = static_cast<int>((cx + 1) * cell_w / scale);
        const int ya = static_cast<int>(std::ceil(cy * cell_h / scale)), yb = static_cast<int>((cy + 1) * cell_h / scale);
        double best_score = floor;
        cv::Point2f best_point(-1, -1);
        for (int y = ya; y < yb; ++y) {
          for (int x = xa; x < xb; ++x) {
            const cv::Point2f p(static_cast<float>((x + 0.5) * scale - 0.5), static_cast<float>((y + 0.5) * scale - 0.5));
            if (!window_inside(coarse, x, y, kHalf) || !valid_at(valid, p) ||
                !valid_at(valid, p + cv::Point2f(-reach, -reach)) || !valid_at(valid, p + cv::Point2f(reach, -reach)) ||
                !valid_at(valid, p + cv::Point2f(-reach, reach)) || !valid_at(valid, p + cv::Point2f(reach, reach)))
              continue;
            double largest = 0.0;
            const double score = min_eigen_at(coarse, x, y, kHalf, &largest);
            // A blotch, not an edge: an edge's texture along it is the noise's.
            if (score > best_score && score >= params.weak_isotropy * largest) {
              best_score = score;
              best_point = p;
            }
          }
        }
        if (best_point.x >= 0) out.push_back(best_point);
      }
    }
    return out;
  }

  // FAST over the band of those cell rows only. The band is widened by four
  // rows each side: a corner's score needs three rows around it and the
  // non-maximum suppression its neighbours' scores, so the corners inside the
  // band are exactly those a pass over the whole image would find there.
  const int y0 = std::max(0, static_cast<int>(std::floor(cell_rows.start * cell_h)) - 4);
  const int y1 = std::min(grey.rows, static_cast<int>(std::ceil(cell_rows.end * cell_h)) + 4);
  // Both thresholds rise with the noise, so that noise alone makes no corner.
  const int fast_threshold =
      std::max(params.fast_threshold, static_cast<int>(std::ceil(params.fast_noise_factor * noise_sigma)));
  const double min_eigen =
      std::max(params.min_eigen, params.weak_noise_factor * 0.5 * noise_sigma * noise_sigma / (255.0 * 255.0));
  std::vector<cv::KeyPoint> corners;
  cv::FAST(grey.rowRange(y0, y1), corners, fast_threshold, true);
  for (cv::KeyPoint& k : corners) k.pt.y += static_cast<float>(y0);
  std::vector<int> best(occupied.size(), -1);
  for (int i = 0; i < static_cast<int>(corners.size()); ++i) {
    const cv::Point2f& p = corners[static_cast<std::size_t>(i)].pt;
    const int cell_row = std::clamp(static_cast<int>(p.y / cell_h), 0, params.cells_y - 1);
    if (cell_row < cell_rows.start || cell_row >= cell_rows.end) continue;
    const auto cell = static_cast<std::size_t>(cell_of(p));
    if (occupied[cell] || !valid_at(valid, p)) continue;
    if (best[cell] < 0 || corners[static_cast<std::size_t>(i)].response >
                              corners[static_cast<std::size_t>(best[cell])].response) {
      best[cell] = i;
    }
  }
  // Shi-Tomasi score of the chosen corners only: rejects corners on a
  // straight edge or in noise, at the cost of one small window each.
  for (const int i : best) {
    if (i < 0) continue;
    const cv::Point2f p = corners[static_cast<std::size_t>(i)].pt;
    const int x = cvRound(p.x), y = cvRound(p.y);
    if (window_inside(grey, x, y, kHalf) && min_eigen_at(grey, x, y, kHalf) >= min_eigen) out.push_back(p);
  }
  return out;
}

namespace {

// Integer disparity of the best zero-mean NCC along the row, at pyramid level `level`;
// -1 when no position is similar enough or the best is not distinct.
int search_disparity(const cv::Mat& left, const cv::Mat& right, cv::Point2f p, int d_min, int d_max, int half,
                     double min_ncc) {
  const int x = cvRound(p.x), y = cvRound(p.y);
  if (x - half < 0 || y - half < 0 || x + half >= left.cols || y + half >= left.rows) return -1;
  const int x_lo = std::max(half, x - d_max), x_hi = std::min(right.cols - 1 - half, x - d_min);
  if (x_hi < x_lo) return -1;
  const cv::Mat templ = left(cv::Rect(x - half, y - half, 2 * half + 1, 2 * half + 1));
  const cv::Mat strip = right(cv::Rect(x_lo - half, y - half, x_hi - x_lo + 2 * half + 1, 2 * half + 1));
  cv::Mat score;
  cv::matchTemplate(strip, templ, score, cv::TM_CCOEFF_NORMED);
  const float* s = score.ptr<float>(0);
  int best = -1;
  for (int i = 0; i < score.cols; ++i) {
    if (std::isfinite(s[i]) && (best < 0 || s[i] > s[best])) best = i;
  }
  if (best < 0 || s[best] < min_ncc) return -1;
  // A second, separate peak nearly as good: repeated texture, no decision.
  for (int i = 0; i < score.cols; ++i) {
    if (std::abs(i - best) > 2 && std::isfinite(s[i]) && s[i] > s[best] - 0.02f) {
      bool local_peak = (i == 0 || s[i] >= s[i - 1]) && (i + 1 == score.cols || s[i] >= s[i + 1]);
      if (local_peak) return -1;
    }
  }
  return x - (x_lo + best);
}

}  // namespace

FlowResult match_stereo_rectified(const Pyramid& left, const Pyramid& right,
                                  const std::vector<cv::Point2f>& points, double min_disparity,
                                  double max_disparity, const CheckParams& checks, const LkParams& params,
                                  const cv::Mat& valid_right) {
  FlowResult result;
  result.points = points;
  result.ok.assign(points.size(), 0);
  if (points.empty() || left.empty() || right.empty()) return result;
  // The coarsest level at which the search range stays short and the patch still
  // covers texture; a disparity error of one coarse pixel is left to Lucas-Kanade.
  int level = 0;
  while (level < left.max_level && (max_disparity - min_disparity) / (1 << level) > 64.0) ++level;
  const double scale = 1 << level;
  const int half = checks.search_patch_px / 2;
  std::vector<cv::Point2f> sources, guesses;
  std::vector<std::size_t> index;
  for (std::size_t i = 0; i < points.size(); ++i) {
    const int d = search_disparity(left.image(level), right.image(level), points[i] * (1.0 / scale),
                                   static_cast<int>(std::floor(min_disparity / scale)),
                                   static_cast<int>(std::ceil(max_disparity / scale)), half, checks.min_ncc);
    if (d < 0) continue;
    sources.push_back(points[i]);
    guesses.emplace_back(points[i].x - static_cast<float>(d * scale), points[i].y);
    index.push_back(i);
  }
  const int refine_levels = std::max(params.max_level, level);
  FlowResult forward = lucas_kanade_guided(left, right, sources, guesses, params, refine_levels);
  std::vector<cv::Point2f> back_sources, back_starts;
  std::vector<std::size_t> back_index;
  for (std::size_t k = 0; k < sources.size(); ++k) {
    const cv::Point2f& l = sources[k];
    const cv::Point2f& r = forward.points[k];
    const double disparity = l.x - r.x;
    if (!forward.ok[k] || std::abs(l.y - r.y) > checks.row_px || disparity < min_disparity ||
        disparity > max_disparity || !valid_at(valid_right, r)) {
      continue;
    }
    back_sources.push_back(r);
    back_starts.push_back(l);
    back_index.push_back(k);
  }
  const FlowResult backward = lucas_kanade_guided(right, left, back_sources, back_starts, params, 1);
  const double limit2 = checks.left_right_px * checks.left_right_px;
  for (std::size_t j = 0; j < back_index.size(); ++j) {
    const std::size_t k = back_index[j];
    const cv::Point2f d = backward.points[j] - sources[k];
    if (!backward.ok[j] || d.dot(d) > limit2) continue;
    result.points[index[k]] = forward.points[k];
    result.ok[index[k]] = 1;
  }
  return result;
}

}  // namespace vodom
