// Place recognition for relocalization (core/place.h): OpenCV's ORB and PnP
// RANSAC; the matching rules (ratio, distance, one match per corner) here.
#include "core/place.h"

#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/features2d.hpp>

namespace vodom {

namespace {

constexpr int kPatch = 31;  // ORB's patch and border

PlaceFeatures to_features(const std::vector<cv::KeyPoint>& keypoints, cv::Mat descriptors) {
  PlaceFeatures f;
  f.pixels.reserve(keypoints.size());
  f.index.reserve(keypoints.size());
  for (const cv::KeyPoint& k : keypoints) {
    f.pixels.push_back(k.pt);
    f.index.push_back(k.class_id);
  }
  f.descriptors = std::move(descriptors);
  return f;
}

}  // namespace

PlaceFeatures describe_points(const cv::Mat& image, const std::vector<cv::Point2f>& points) {
  std::vector<cv::KeyPoint> keypoints;
  keypoints.reserve(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    keypoints.emplace_back(points[i], static_cast<float>(kPatch), 0.0f, 0.0f, 0, static_cast<int>(i));
  }
  const cv::Ptr<cv::ORB> orb = cv::ORB::create(static_cast<int>(points.size()), 1.2f, 1, kPatch, 0, 2,
                                               cv::ORB::HARRIS_SCORE, kPatch);
  cv::Mat descriptors;
  orb->compute(image, keypoints, descriptors);
  return to_features(keypoints, descriptors);
}

PlaceFeatures detect_and_describe(const cv::Mat& image, const RelocalizationParams& params, int fast_threshold) {
  const cv::Ptr<cv::ORB> orb =
      cv::ORB::create(params.features, static_cast<float>(params.level_scale), params.levels, kPatch, 0, 2,
                      cv::ORB::HARRIS_SCORE, kPatch, std::max(1, fast_threshold));
  std::vector<cv::KeyPoint> keypoints;
  orb->detect(image, keypoints);
  for (std::size_t i = 0; i < keypoints.size(); ++i) {
    keypoints[i].angle = 0.0f;  // upright, like the keyframe's
    keypoints[i].class_id = static_cast<int>(i);
  }
  cv::Mat descriptors;
  orb->compute(image, keypoints, descriptors);
  return to_features(keypoints, descriptors);
}

PlaceMatch match_place(const cv::Mat& keyframe, const std::vector<Eigen::Vector3f>& points,
                       const PlaceFeatures& current, const RectifiedRig& rig, const RelocalizationParams& params) {
  PlaceMatch m;
  if (keyframe.rows < 2 || current.descriptors.rows < 2 || points.size() != static_cast<std::size_t>(keyframe.rows)) {
    return m;
  }
  const cv::BFMatcher matcher(cv::NORM_HAMMING);
  std::vector<std::vector<cv::DMatch>> knn;
  matcher.knnMatch(keyframe, current.descriptors, knn, 2);
  // Distinct: a corner of the current view taken by two keyframe features
  // keeps the better one only.
  std::vector<int> best(current.pixels.size(), -1);
  for (std::size_t q = 0; q < knn.size(); ++q) {
    if (knn[q].size() < 2) continue;
    const cv::DMatch& a = knn[q][0];
    if (a.distance > params.max_distance || a.distance > params.ratio * knn[q][1].distance) continue;
    int& b = best[static_cast<std::size_t>(a.trainIdx)];
    if (b < 0 || knn[static_cast<std::size_t>(b)][0].distance > a.distance) b = static_cast<int>(q);
  }
  std::vector<cv::Point3f> object;
  std::vector<cv::Point2f> image;
  for (std::size_t t = 0; t < best.size(); ++t) {
    if (best[t] < 0) continue;
    const Eigen::Vector3f& p = points[static_cast<std::size_t>(best[t])];
    object.emplace_back(p.x(), p.y(), p.z());
    image.push_back(current.pixels[t]);
    m.pairs.emplace_back(best[t], static_cast<int>(t));
  }
  m.inlier.assign(m.pairs.size(), 0);
  m.matches = static_cast<int>(object.size());
  if (m.matches < std::max(6, params.min_inliers)) return m;
  const cv::Matx33d K(rig.fx, 0, rig.cx, 0, rig.fy, rig.cy, 0, 0, 1);
  cv::Mat rvec, tvec;
  std::vector<int> inliers;
  if (!cv::solvePnPRansac(object, image, K, cv::noArray(), rvec, tvec, false, params.pnp_iterations,
                          static_cast<float>(params.pnp_px), 0.999, inliers)) {
    return m;
  }
  m.inliers = static_cast<int>(inliers.size());
  std::vector<cv::Point3f> in_object;
  std::vector<cv::Point2f> in_image, projected;
  for (int i : inliers) {
    in_object.push_back(object[static_cast<std::size_t>(i)]);
    in_image.push_back(image[static_cast<std::size_t>(i)]);
    m.inlier[static_cast<std::size_t>(i)] = 1;
  }
  if (!in_object.empty()) {
    cv::projectPoints(in_object, rvec, tvec, K, cv::noArray(), projected);
    double sum = 0;
    for (std::size_t i = 0; i < projected.size(); ++i) {
      const cv::Point2f d = projected[i] - in_image[i];
      sum += d.dot(d);
    }
    m.rms_px = std::sqrt(sum / static_cast<double>(projected.size()));
  }
  cv::Matx33d R;
  cv::Rodrigues(rvec, R);
  Pose T_cur_kf = Pose::Identity();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) T_cur_kf.linear()(r, c) = R(r, c);
    T_cur_kf.translation()(r) = tvec.at<double>(r);
  }
  m.T_kf_cur = T_cur_kf.inverse(Eigen::Isometry);
  m.found = m.inliers >= params.min_inliers &&
            m.inliers >= params.min_inlier_ratio * static_cast<double>(m.matches);
  return m;
}

}  // namespace vodom
