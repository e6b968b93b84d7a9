// The keyframe method's per-frame loop (docs/architecture.md, "The keyframe method").
#include "core/keyframe_odometer.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <opencv2/imgproc.hpp>

#include "core/pose_graph.h"
#include <cstdio>
#include <opencv2/video/tracking.hpp>

namespace vodom {

// The share of the detection grid's cells that hold a feature of `tracks`.
double KeyframeOdometer::grid_coverage(const std::vector<Track>& tracks, cv::Size size) const {
  const int cx = params_.grid.cells_x, cy = params_.grid.cells_y;
  if (cx <= 0 || cy <= 0 || size.area() == 0) return 0.0;
  std::vector<unsigned char> covered(static_cast<std::size_t>(cx * cy), 0);
  for (const Track& t : tracks) {
    const int x = std::clamp(static_cast<int>(t.ref.x() * cx / size.width), 0, cx - 1);
    const int y = std::clamp(static_cast<int>(t.ref.y() * cy / size.height), 0, cy - 1);
    covered[static_cast<std::size_t>(y * cx + x)] = 1;
  }
  return static_cast<double>(std::count(covered.begin(), covered.end(), 1)) / static_cast<double>(covered.size());
}

KeyframeOdometer::KeyframeOdometer(StereoCalibration calibration, KeyframeParams params)
    : calibration_(std::move(calibration)),
      params_(std::move(params)),
      rig_(RectifiedRig::from(calibration_)) {}

void KeyframeOdometer::reset_origin() {
  finish();  // the keyframe work of the last frame, under the old origin
  // The keyframe keeps its place relative to the camera, so tracking goes on
  // unchanged in the new frame.
  const Pose T_new_old = T_origin_cam_.inverse(Eigen::Isometry);
  keyframe_.T_origin_kf = T_new_old * keyframe_.T_origin_kf;
  for (WindowEntry& entry : window_) entry.T_origin_kf = T_new_old * entry.T_origin_kf;
  for (MapKeyframe& m : map_) {
    // Kept keyframes too: their pose in the new origin, and their path and
    // uncertainty from it (the drift term grows with the path from the origin).
    m.kf.T_origin_kf = T_new_old * m.kf.T_origin_kf;
    m.travelled_m = std::abs(travelled_m_ - m.travelled_m);
    m.turned_rad = std::abs(turned_rad_ - m.turned_rad);
    m.covariance = covariance_step_;
    m.graph_covariance.reset();  // of the old origin
  }
  T_held_ = T_new_old * T_held_;
  T_origin_cam_ = Pose::Identity();
  // The current pose is exact by definition; the keyframe is as uncertain
  // as the motion that leads from it to here.
  covariance_cam_ = Matrix6::Zero();
  covariance_kf_ = covariance_step_;
  travelled_kf_m_ = travelled_m_ = turned_kf_rad_ = turned_rad_ = 0;
}

namespace {

// A covariance with the drift model's for a path of this length and turn
// added: as a pose measured that far is reported.
Matrix6 with_drift(Matrix6 c, const UncertaintyParams& up, double travelled_m, double turned_rad) {
  const double position = up.drift_per_metre * travelled_m;
  const double rotation = up.drift_per_radian * turned_rad;
  c.topLeftCorner<3, 3>().diagonal().array() += position * position;
  c.bottomRightCorner<3, 3>().diagonal().array() += rotation * rotation;
  return c;
}

}  // namespace

Matrix6 KeyframeOdometer::blind_covariance(std::int64_t until_ns) const {
  const RelocalizationParams& rp = params_.relocalization;
  const double t = std::max(0.0, 1e-9 * static_cast<double>(until_ns - lost_at_ns_));
  const double reach_m = rp.max_speed_mps * t;
  const double reach_rad = std::min(M_PI, rp.max_turn_dps * M_PI / 180.0 * t);
  Matrix6 c = Matrix6::Zero();
  c.topLeftCorner<3, 3>().diagonal().setConstant(reach_m * reach_m / 3.0);
  c.bottomRightCorner<3, 3>().diagonal().setConstant(reach_rad * reach_rad / 3.0);
  return c;
}

Matrix6 KeyframeOdometer::reported_covariance() const {
  Matrix6 c = covariance_cam_;
  // Held since the loss: the rig may have gone on while blind.
  if (seeking_ && new_segment_pending_) c += blind_covariance(frame_t_ns_);
  return with_drift(c, params_.uncertainty, travelled_m_, turned_rad_);
}

void KeyframeOdometer::start_from(const Pose& T_origin_cam) {
  pending_.reset();  // nothing of before is kept
  forget_reference();
  // A new start: nothing kept from before relates to this pose.
  map_.clear();
  segment_ = 0;
  next_segment_ = 1;
  seeking_ = new_segment_pending_ = keep_pending_ = false;
  held_segment_ = 0;
  proposed_join_.reset();
  joined_from_.reset();
  closures_.clear();
  last_closure_ = 0;
  T_last_cur_ = Pose::Identity();
  T_origin_cam_ = T_origin_cam;
  covariance_kf_ = covariance_cam_ = covariance_step_ = Matrix6::Zero();
  travelled_kf_m_ = travelled_m_ = turned_kf_rad_ = turned_rad_ = 0;
}

void KeyframeOdometer::forget_reference() {
  have_keyframe_ = false;
  window_.clear();
}

void KeyframeOdometer::ensure_maps(cv::Size size) {
  if (maps_.size == size) return;
  // A keyframe of another image size is no reference for these images.
  forget_reference();
  map_.clear();
  closures_.clear();
  if (started_) start_seeking();
  maps_ = make_rectification_maps(calibration_, size);
  // Pixels of the rectified images that see the scene, less a border where
  // tracking windows would reach outside.
  const cv::Mat all(size, CV_8U, cv::Scalar(255));
  const int border = params_.grid.border_px;
  const cv::Mat kernel = cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * border + 1, 2 * border + 1));
  auto valid = [&](const cv::Mat& rectified) {
    cv::Mat out;
    cv::erode(rectified, out, kernel, cv::Point(-1, -1), 1, cv::BORDER_CONSTANT, cv::Scalar(0));
    return out;
  };
  valid_left_ = valid(rectify_left(maps_, all));
  valid_right_ = valid(rectify_right(maps_, all));
  // The buffers the keyframe method cycles through (per camera: the
  // keyframe's image and pyramid, the spare pyramid, the current image), made
  // and written now. A fresh megapixel buffer costs page faults worth a
  // frame's work; made here, they are paid once with the maps, and the
  // frames that follow run at their steady cost from the first.
  for (int i = 0; i < 2; ++i) {
    cv::Mat held[3];
    for (cv::Mat& image : held) image = pools_[i].acquire(size, image_margin());
    build_pyramid(held[0], pyramid_params(), spare_[i]);
    build_pyramid(held[1], pyramid_params(), i == 0 ? keyframe_.left : keyframe_.right);
  }
}

int KeyframeOdometer::image_margin() const {
  // The pyramids use an image with this margin in place.
  return pyramid_params().window_px + 1;
}

LkParams KeyframeOdometer::pyramid_params() const {
  LkParams p = params_.tracking;
  p.window_px = std::max({params_.tracking.window_px, params_.stereo.window_px, params_.weak_window_px});
  p.max_level = std::max(params_.tracking.max_level, params_.stereo.max_level);
  return p;
}

namespace {

// Mean grey level of the valid pixels, over every fourth row: a third of a
// million pixels of a megapixel image estimate an exposure change as well as
// all of them, at a quarter of the memory traffic.
double mean_brightness(const cv::Mat& image, const cv::Mat& valid) {
  constexpr int kRowStep = 4;
  const int rows = (image.rows + kRowStep - 1) / kRowStep;
  const cv::Mat sampled(rows, image.cols, CV_8U, image.data, image.step * kRowStep);
  const cv::Mat mask(rows, valid.cols, CV_8U, valid.data, valid.step * kRowStep);
  return cv::mean(sampled, mask)[0];
}

// The sum of the grey levels of an 8-bit image over `r` (inside it). By hand,
// for a patch of 121 pixels: cv::mean's generic dispatch is for whole images,
// and the brightness match takes two patches per sampled feature per camera
// on every frame (measured together with the sampling: docs/product.md,
// "Conditions of a real day").
int patch_sum(const cv::Mat& image, const cv::Rect& r) {
  int sum = 0;
  for (int y = r.y; y < r.y + r.height; ++y) {
    const std::uint8_t* row = image.ptr<std::uint8_t>(y) + r.x;
    for (int x = 0; x < r.width; ++x) sum += row[x];
  }
  return sum;
}

// The median ratio of the mean grey levels of `a` around `at_a` to those of
// `b` around `at_b` (the same surfaces, pairwise): a gain between the two
// images that what covers part of one (a visitor's coat, a lamp come into
// view) does not move. None with fewer than 20 pairs inside both images.
std::optional<double> median_patch_ratio(const cv::Mat& a, const std::vector<cv::Point2d>& at_a, const cv::Mat& b,
                                         const std::vector<cv::Point2d>& at_b) {
  constexpr int kHalf = 5;
  const cv::Rect inside_a(0, 0, a.cols, a.rows), inside_b(0, 0, b.cols, b.rows);
  auto patch = [](const cv::Point2d& p) {
    return cv::Rect(static_cast<int>(std::lround(p.x)) - kHalf, static_cast<int>(std::lround(p.y)) - kHalf,
                    2 * kHalf + 1, 2 * kHalf + 1);
  };
  std::vector<double> ratios;
  ratios.reserve(at_a.size());
  for (std::size_t i = 0; i < at_a.size(); ++i) {
    const cv::Rect pa = patch(at_a[i]), pb = patch(at_b[i]);
    if ((pa & inside_a) != pa || (pb & inside_b) != pb) continue;
    const int sa = patch_sum(a, pa), sb = patch_sum(b, pb);
    if (sa > 2 * pa.area() && sb > 2 * pb.area()) ratios.push_back(static_cast<double>(sa) / sb);
  }
  if (ratios.size() < 20) return std::nullopt;
  auto middle = ratios.begin() + static_cast<std::ptrdiff_t>(ratios.size() / 2);
  std::nth_element(ratios.begin(), middle, ratios.end());
  return *middle;
}

// The gain that brings the right image to the left one's brightness, measured
// around each carried landmark in the two images (the same surface in both).
// 1 with fewer than 20 landmarks to judge by.
template <typename Sightings>
double stereo_gain(const cv::Mat& left, const cv::Mat& right, const Sightings& carried) {
  std::vector<cv::Point2d> in_left, in_right;
  in_left.reserve(carried.size());
  in_right.reserve(carried.size());
  for (const auto& s : carried) {
    in_left.emplace_back(s.observation.x(), s.observation.y());
    in_right.emplace_back(s.observation.z(), s.observation.y());
  }
  return median_patch_ratio(left, in_left, right, in_right).value_or(1.0);
}

}  // namespace

void KeyframeOdometer::make_keyframe(Pyramid left, Pyramid right, const double brightness[2],
                             const std::vector<Sighting>& seen, bool connected, bool fresh) {
  // The landmarks it keeps; all it saw measure the stereo gain below.
  const std::vector<Sighting> none;
  const std::vector<Sighting>& carried = fresh ? none : seen;
  Keyframe& kf = keyframe_;
  // The map's edge to this keyframe: from the one it was measured from.
  made_parent_ = connected ? kf.id : 0;
  made_step_covariance_ = covariance_step_;
  // The stereo matches compare like with like: the right image brought to the
  // left one's brightness, measured where both see the same surface (around
  // the landmarks this keyframe carries, in each image). Two cameras whose
  // exposures differ, or that are exposed at different instants of a
  // flickering light, would otherwise bias the disparities (under 100 Hz
  // flicker with the right camera 1.3 ms late the steps came out 1.8 % long;
  // docs/product.md). The frames after follow this keyframe's brightness in
  // each camera, so it is done here only.
  double kept_brightness[2] = {brightness[0], brightness[1]};
  complete_derivatives(left);
  // Differences below 1.5 % are left alone: a pair's steady mismatch (1 % in
  // the renders) is absorbed as before; matching those too made nothing
  // measurably better (on the KITTI recording the rotation moved by tenths of
  // a degree either way), while flicker and exposure steps reach 10-100 %.
  constexpr double kStereoGainTolerance = 0.015;
  if (const double g = stereo_gain(left.image(0), right.image(0), seen);
      std::abs(g - 1.0) > kStereoGainTolerance) {
    cv::Mat matched;
    right.image(0).convertTo(matched, CV_8U, g);
    build_pyramid(matched, pyramid_params(), right);
    kept_brightness[1] *= g;
  } else {
    complete_derivatives(right);
  }
  kf.tracks.clear();
  std::vector<cv::Point2f> existing;
  existing.reserve(carried.size());
  // The window gains this frame as its newest keyframe, with the landmarks it carries.
  if (!connected || fresh) window_.clear();
  WindowEntry entry{T_origin_cam_, {}, keyframes_made_ + 1};
  entry.sightings.reserve(carried.size());
  for (const Sighting& s : carried) {
    Eigen::Vector3d point;
    const StereoObservation& o = s.observation;
    if (!rig_.triangulate(o, point)) continue;
    kf.tracks.push_back({s.landmark, o, point, o, s.weight});
    entry.sightings.push_back(s);
    existing.emplace_back(static_cast<float>(o.x()), static_cast<float>(o.y()));
  }
  window_.push_back(std::move(entry));
  while (static_cast<int>(window_.size()) > std::max(1, params_.window.enabled ? params_.window.keyframes : 1)) window_.pop_front();

  const double offset = rig_.cx - rig_.cx_right;  // pixel disparity of a point at infinity
  const double min_disparity = rig_.disparity_at_depth(params_.checks.max_depth_m) + offset;
  const double max_disparity =
      std::min(rig_.disparity_at_depth(params_.checks.min_depth_m) + offset, 0.5 * left.size.width);
  // Two pieces of work that share nothing, side by side: the bundle
  // adjustment of the window, and new features in the empty cells (detection
  // and stereo search, in bands of cell rows). The new features are seen in
  // this keyframe only, so they say nothing about the poses and the
  // adjustment would leave them out anyway. The bands are joined in order,
  // so the result does not depend on how the work was spread.
  constexpr int kBands = 4;
  const int cells_y = params_.grid.cells_y;
  WindowAdjustment adjustment;
  auto add_features = [&](GridPass pass, bool adjust) {
    const double weight = pass == GridPass::weak ? params_.grid.weak_weight : 1.0;
    std::vector<cv::Point2f> candidates[kBands];
    FlowResult match[kBands];
    cv::parallel_for_(
        cv::Range(0, kBands + 1),
        [&](const cv::Range& range) {
          for (int task = range.start; task < range.end; ++task) {
            if (task == 0) {
              if (adjust && params_.window.enabled && window_.size() >= 2) adjustment = adjust_window();
              continue;
            }
            const int band = task - 1;
            const cv::Range rows(band * cells_y / kBands, (band + 1) * cells_y / kBands);
            candidates[band] = detect_grid(left, valid_left_, existing, params_.grid, noise_sigma_, pass, rows);
            match[band] = match_stereo_rectified(left, right, candidates[band], min_disparity, max_disparity,
                                                 params_.checks, params_.stereo, valid_right_);
          }
        },
        kBands + 1);
    for (int band = 0; band < kBands; ++band) {
      for (std::size_t i = 0; i < candidates[band].size(); ++i) {
        if (!match[band].ok[i]) continue;
        const cv::Point2f& l = candidates[band][i];
        const cv::Point2f& r = match[band].points[i];
        // A clear corner's fresh match: where its row lies in the right image.
        if (pass == GridPass::clear) add_row_sample({l.x, l.y, r.y - l.y});
        const StereoObservation o(l.x, 0.5 * (l.y + r.y), r.x);
        Eigen::Vector3d point;
        if (rig_.triangulate(o, point)) {
          kf.tracks.push_back({next_landmark_++, o, point, o, weight});
          existing.push_back(l);
        }
      }
    }
  };
  // The sensor noise, measured in this image: corners are judged against it.
  noise_sigma_ = estimate_noise_sigma(left.image(0), valid_left_);
  const std::size_t carried_tracks = kf.tracks.size();
  add_features(GridPass::clear, true);
  // Too few clear corners (plaster, whitewash, stone): the cells still empty
  // get the best of their weak texture.
  if (static_cast<int>(kf.tracks.size()) < params_.grid.weak_below) add_features(GridPass::weak, false);
  kf.brightness[0] = kept_brightness[0];
  kf.brightness[1] = kept_brightness[1];
  spare_[0] = std::move(kf.left);
  spare_[1] = std::move(kf.right);
  kf.left = std::move(left);
  kf.right = std::move(right);
  kf.T_origin_kf = T_origin_cam_;
  covariance_kf_ = covariance_cam_;
  covariance_step_ = Matrix6::Zero();
  travelled_kf_m_ = travelled_m_;
  turned_kf_rad_ = turned_rad_;
  kf.initial_tracks = kf.tracks.size();
  cells_covered_ = grid_coverage(kf.tracks, kf.left.size);
  if (rows_sampled_) {
    if (std::optional<RowAgreement> rows = fit_row_agreement(row_samples_, kf.left.size, rig_.cx, rig_.cy)) rows_ = rows;
    rows_sampled_ = false;
  }
  T_kf_last_ = Pose::Identity();
  have_keyframe_ = static_cast<int>(kf.tracks.size()) >= params_.robust.min_inliers;
  if (!have_keyframe_) {
    forget_reference();
    // The next frame has nothing to be measured against: lost, and looking
    // for the places of before.
    if (started_) start_seeking();
    return;
  }
  for (std::size_t i = carried_tracks; i < kf.tracks.size(); ++i) {
    window_.back().sightings.push_back({kf.tracks[i].landmark, kf.tracks[i].ref, kf.tracks[i].weight});
  }
  if (adjustment.report.improved) apply_adjustment(adjustment);
  // Kept for relocalization: made from a tracked frame, at once (the last
  // one before a loss is the nearest place to recognise after it); made
  // after a loss, once a frame has been tracked against it (one made of
  // sensor noise in the dark never is).
  ++keyframes_made_;
  kf.id = keyframes_made_;
  made_tracks_ = kf.tracks;
  keep_pending_ = true;
  if (connected) keep_keyframe();
}

void KeyframeOdometer::keep_keyframe() {
  keep_pending_ = false;
  if (new_segment_pending_) {
    // The first keyframe after a loss that relocalization did not repair:
    // a new segment begins at the held pose.
    new_segment_pending_ = false;
    segment_ = next_segment_++;
    segment_start_ns_ = frame_t_ns_;
    // Its poses are the held one plus what it tracks: as uncertain as the
    // blind walk that may lie between (until it is joined to a kept place).
    // (The frame's own covariance is carried from the keyframe's next.)
    covariance_kf_ += blind_covariance(segment_start_ns_);
  }
  const RelocalizationParams& rp = params_.relocalization;
  if (!rp.enabled || rp.map_keyframes <= 0) return;
  MapKeyframe m;
  // The newest keep their images and tracks: the oldest of those gives them
  // up (and lends its image buffers), keeping its place descriptors.
  std::size_t with_images = 0;
  while (with_images < map_.size() && !map_[map_.size() - 1 - with_images].left.empty()) ++with_images;
  if (rp.keyframes > 0 && with_images >= static_cast<std::size_t>(rp.keyframes)) {
    MapKeyframe& oldest = map_[map_.size() - with_images];
    m.left = std::move(oldest.left);
    m.right = std::move(oldest.right);
    oldest.left.release();
    oldest.right.release();
    std::vector<Track>().swap(oldest.kf.tracks);
    trim_place(oldest);
    merge_place(map_.size() - with_images);
  }
  if (static_cast<int>(map_.size()) >= rp.map_keyframes) {
    // The oldest gives way, and the closures that reached it with it: the
    // graph could no longer place them, and they would pile up for as long
    // as the odometer runs.
    const std::uint64_t gone = map_.front().id;
    map_.pop_front();
    closures_.erase(std::remove_if(closures_.begin(), closures_.end(),
                                   [gone](const Closure& c) { return c.from == gone || c.to == gone; }),
                    closures_.end());
  }
  const MapKeyframe* parent = made_parent_ != 0 ? kept(made_parent_) : nullptr;
  m.recognised = parent && !map_.empty() && parent != &map_.back();
  m.id = keyframes_made_;
  m.parent = parent ? made_parent_ : 0;
  m.segment = segment_;
  m.kf.id = keyframes_made_;
  m.kf.T_origin_kf = keyframe_.T_origin_kf;
  m.kf.brightness[0] = keyframe_.brightness[0];
  m.kf.brightness[1] = keyframe_.brightness[1];
  m.kf.initial_tracks = keyframe_.initial_tracks;
  m.covariance = covariance_kf_;
  m.step_covariance = made_step_covariance_;
  m.travelled_m = travelled_kf_m_;
  m.turned_rad = turned_kf_rad_;
  // The whole path walked, which no closure resets (travelled_m is the
  // drift model's, and a closure takes the recognised keyframe's).
  if (parent) {
    // The step as measured: the pose graph's edge, which no later closure
    // changes.
    m.T_parent_kf = parent->kf.T_origin_kf.inverse(Eigen::Isometry) * m.kf.T_origin_kf;
    m.path_m = parent->path_m + m.T_parent_kf.translation().norm();
    m.step_m = m.T_parent_kf.translation().norm();
    m.step_rad = Eigen::AngleAxisd(m.T_parent_kf.rotation()).angle();
  } else if (!map_.empty()) {
    m.path_m = map_.back().path_m;
  }
  m.t_ns = frame_t_ns_;
  // The place descriptors, at the keyframe's own features.
  std::vector<cv::Point2f> refs;
  refs.reserve(made_tracks_.size());
  for (const Track& t : made_tracks_) refs.emplace_back(static_cast<float>(t.ref.x()), static_cast<float>(t.ref.y()));
  const PlaceFeatures place = describe_points(keyframe_.left.image(0), refs);
  m.descriptors = place.descriptors;
  m.observations.reserve(place.index.size());
  m.points.reserve(place.index.size());
  const cv::Mat& image = keyframe_.left.image(0);
  m.patches.create(static_cast<int>(place.index.size()), kClosurePatch * kClosurePatch, CV_8U);
  const cv::Rect inside(0, 0, image.cols, image.rows);
  for (std::size_t row = 0; row < place.index.size(); ++row) {
    const Track& t = made_tracks_[static_cast<std::size_t>(place.index[row])];
    m.observations.push_back(t.ref.cast<float>());
    m.points.push_back(t.point.cast<float>());
    const cv::Rect r(static_cast<int>(std::lround(t.ref.x())) - kClosurePatch / 2,
                     static_cast<int>(std::lround(t.ref.y())) - kClosurePatch / 2, kClosurePatch, kClosurePatch);
    cv::Mat out = m.patches.row(static_cast<int>(row)).reshape(1, kClosurePatch);
    if ((r & inside) == r) {
      image(r).copyTo(out);
    } else {
      out.setTo(0);
    }
  }
  if (rp.keyframes > 0) {
    m.kf.tracks = std::move(made_tracks_);
    keyframe_.left.image(0).copyTo(m.left);
    keyframe_.right.image(0).copyTo(m.right);
  } else {
    m.left.release();
    m.right.release();
    trim_place(m);
  }
  made_tracks_.clear();
  map_.push_back(std::move(m));
}

void KeyframeOdometer::trim_place(MapKeyframe& m) const {
  // Of its place, the features spread evenly over its rows (carried
  // landmarks first, then the grid's bands top to bottom).
  const int limit = params_.relocalization.place_features;
  const int rows = m.descriptors.rows;
  if (limit <= 0 || rows <= limit) return;
  cv::Mat descriptors(limit, m.descriptors.cols, m.descriptors.type());
  cv::Mat patches(limit, m.patches.cols, m.patches.type());
  std::vector<Eigen::Vector3f> observations, points;
  for (int i = 0; i < limit; ++i) {
    const int row = static_cast<int>(static_cast<std::int64_t>(i) * rows / limit);
    m.descriptors.row(row).copyTo(descriptors.row(i));
    m.patches.row(row).copyTo(patches.row(i));
    observations.push_back(m.observations[static_cast<std::size_t>(row)]);
    points.push_back(m.points[static_cast<std::size_t>(row)]);
  }
  m.descriptors = descriptors;
  m.patches = patches;
  m.observations = std::move(observations);
  m.points = std::move(points);
}

namespace {

double angle_deg(const Pose& T) { return Eigen::AngleAxisd(T.rotation()).angle() * 180.0 / M_PI; }

// The median depth of a kept keyframe's place features, metres (0: none).
double median_depth(const std::vector<Eigen::Vector3f>& points) {
  std::vector<float> z;
  z.reserve(points.size());
  for (const Eigen::Vector3f& p : points) z.push_back(p.z());
  if (z.empty()) return 0.0;
  std::nth_element(z.begin(), z.begin() + static_cast<std::ptrdiff_t>(z.size() / 2), z.end());
  return z[z.size() / 2];
}

}  // namespace

bool KeyframeOdometer::merge_place(std::size_t index) {
  const RelocalizationParams& rp = params_.relocalization;
  const LoopParams& lp = params_.loop;
  const KeyframeSelection& ks = params_.selection;
  if (!rp.merge_places || !lp.enabled || index >= map_.size()) return false;
  const MapKeyframe& x = map_[index];
  // Held by the frame path still, or holding a segment's gauge (no parent).
  if (x.parent == 0 || x.id == keyframe_.id || x.id == made_parent_) return false;
  for (const WindowEntry& w : window_)
    if (w.id == x.id) return false;
  MapKeyframe* parent = kept(x.parent);
  if (!parent || parent->segment != x.segment) return false;
  // Its one child, which is measured from its parent instead.
  MapKeyframe* child = nullptr;
  for (std::size_t i = index + 1; i < map_.size(); ++i) {
    if (map_[i].parent != x.id) continue;
    if (child) return false;
    child = &map_[i];
  }
  if (!child || child->segment != x.segment) return false;
  // Recognised: the map's poses there have been brought to the earlier
  // visit's by a closure near it, or measured from it by a relocalization.
  const std::uint64_t near = static_cast<std::uint64_t>(std::max(1, lp.every));
  auto close_to = [&](std::uint64_t id) { return id + near >= x.id && id <= x.id + near; };
  bool recognised = std::any_of(closures_.begin(), closures_.end(), [&](const Closure& c) { return close_to(c.to); });
  for (std::size_t i = index >= near ? index - near : 0; !recognised && i < map_.size() && i <= index + near; ++i)
    recognised = map_[i].recognised && close_to(map_[i].id);
  if (!recognised) return false;
  // Its own walk there: the keyframes it was measured from, back along the
  // parents for LoopParams::min_path_m.
  std::vector<std::uint64_t> own;
  double walked = 0;
  for (const MapKeyframe* k = &x; k && k->parent != 0 && walked < lp.min_path_m; k = kept(k->parent)) {
    walked += k->T_parent_kf.translation().norm();
    own.push_back(k->parent);
  }
  // A kept keyframe of another visit (not of its own walk there: one it
  // walked away from and came back to, or of a walk it was relocalized
  // from) that sees the same view: within half of what makes a new
  // keyframe.
  const MapKeyframe* into = nullptr;
  double best = 0;
  for (std::size_t i = 0; i < index; ++i) {
    const MapKeyframe& e = map_[i];
    if (e.segment != x.segment || std::find(own.begin(), own.end(), e.id) != own.end()) continue;
    if (e.descriptors.rows < rp.confirm_inliers || 2 * e.descriptors.rows < x.descriptors.rows) continue;
    const Pose D = e.kf.T_origin_kf.inverse(Eigen::Isometry) * x.kf.T_origin_kf;
    const double reach_deg = 0.5 * ks.max_rotation_deg;
    const double turned = angle_deg(D);
    if (turned > reach_deg) continue;  // most of a day's map, before its depths are sorted
    const double reach_m = 0.5 * ks.max_translation_ratio * median_depth(e.points);
    const double moved = D.translation().norm();
    if (moved > reach_m) continue;
    const double score = moved / reach_m + turned / reach_deg;
    if (!into || score < best) into = &e, best = score;
  }
  if (!into) return false;
  // Its closures reach its child (those to it) or its parent (those from
  // it), their measurement carried by its step; the step's noise then
  // counts twice (in the child's edge too), a little overconfident where
  // the exact elimination of the pose would join the three. Each step
  // carries all the graph would have given its edge (the drift model's
  // share and the floors), so a stretch of merged steps bends as the steps
  // did.
  const Pose T_x_child = child->T_parent_kf;
  const Pose& T_parent_x = x.T_parent_kf;
  const Matrix6 x_step = x.step_covariance + edge_noise(x.step_m, x.step_rad);
  const Matrix6 child_step = child->step_covariance + edge_noise(child->step_m, child->step_rad);
  std::vector<std::size_t> moved;
  for (std::size_t i = 0; i < closures_.size(); ++i) {
    Closure& c = closures_[i];
    if (c.to == x.id) {
      c.covariance = covariance_carried(T_x_child, c.covariance) + child_step;
      c.T_from_to = c.T_from_to * T_x_child;
      c.to = child->id;
      moved.push_back(i);
    } else if (c.from == x.id) {
      c.covariance = covariance_carried(c.T_from_to, x_step) + c.covariance;
      c.T_from_to = T_parent_x * c.T_from_to;
      c.from = parent->id;
      moved.push_back(i);
    }
  }
  // Two closures now on the same pair of keyframes: the more certain one
  // stays. Kept as one, not fused: passes over a place see the same views,
  // so their errors are not independent, and a place walked over and over
  // (a closure every few keyframes) would otherwise pile them up for as
  // long as the odometer runs.
  auto certainty = [](const Closure& c) { return c.covariance.topLeftCorner<3, 3>().trace(); };
  for (const std::size_t i : moved) {
    Closure& c = closures_[i];
    if (c.from == c.to) continue;
    for (Closure& other : closures_) {
      if (&other == &c || other.from != c.from || other.to != c.to) continue;
      Closure& lost = certainty(other) <= certainty(c) ? c : other;
      lost.to = lost.from;  // taken out below
      if (&lost == &c) break;
    }
  }
  closures_.erase(std::remove_if(closures_.begin(), closures_.end(), [](const Closure& c) { return c.from == c.to; }),
                  closures_.end());
  child->step_covariance = covariance_carried(T_x_child, x_step) + child->step_covariance;
  child->T_parent_kf = T_parent_x * T_x_child;
  child->parent = parent->id;
  // Where it is now from the kept keyframe of its place, as the map holds
  // the two: what is measured from it follows that place as the map moves it.
  merged_.push_back({x.id, into->id, into->kf.T_origin_kf.inverse(Eigen::Isometry) * x.kf.T_origin_kf,
                     x_step});
  if (static_cast<int>(merged_.size()) > rp.map_keyframes) merged_.pop_front();
  map_.erase(map_.begin() + static_cast<std::ptrdiff_t>(index));
  return true;
}

Matrix6 KeyframeOdometer::edge_noise(double step_m, double step_rad) const {
  const UncertaintyParams& up = params_.uncertainty;
  const LoopParams& lp = params_.loop;
  const double m = std::hypot(up.drift_per_metre * step_m, lp.floor_m);
  const double rad = std::hypot(up.drift_per_radian * step_rad, lp.floor_deg * M_PI / 180.0);
  Matrix6 e = Matrix6::Zero();
  e.diagonal() << Eigen::Vector3d::Constant(m * m), Eigen::Vector3d::Constant(rad * rad);
  return e;
}

KeyframeOdometer::MapKeyframe* KeyframeOdometer::kept(std::uint64_t id) {
  const auto it = std::lower_bound(map_.begin(), map_.end(), id,
                                   [](const MapKeyframe& m, std::uint64_t v) { return m.id < v; });
  return it != map_.end() && it->id == id ? &*it : nullptr;
}

std::optional<Odometer::KeptKeyframe> KeyframeOdometer::kept_keyframe(std::uint64_t id) const {
  auto& self = const_cast<KeyframeOdometer&>(*this);
  if (const MapKeyframe* m = self.kept(id)) return KeptKeyframe{m->kf.T_origin_kf, m->segment, m->graph_covariance};
  // A merged keyframe is where it was from the kept one of its place (which
  // had left the newest before it, so is never merged itself).
  const auto it = std::lower_bound(merged_.begin(), merged_.end(), id,
                                   [](const Merged& g, std::uint64_t v) { return g.id < v; });
  if (it == merged_.end() || it->id != id) return std::nullopt;
  const MapKeyframe* into = self.kept(it->into);
  if (!into) return std::nullopt;
  KeptKeyframe k{into->kf.T_origin_kf * it->T_into_id, into->segment, std::nullopt};
  if (into->graph_covariance)
    k.covariance = covariance_carried(it->T_into_id, *into->graph_covariance) + it->step_covariance;
  return k;
}

std::size_t KeyframeOdometer::MapKeyframe::bytes() const {
  return sizeof(MapKeyframe) + descriptors.total() * descriptors.elemSize() + patches.total() * patches.elemSize() +
         (observations.capacity() + points.capacity()) * sizeof(Eigen::Vector3f) +
         kf.tracks.capacity() * sizeof(Track) + left.total() * left.elemSize() + right.total() * right.elemSize();
}

std::size_t KeyframeOdometer::map_bytes() const {
  std::size_t bytes = closures_.capacity() * sizeof(Closure) + merged_.size() * sizeof(Merged);
  for (const MapKeyframe& m : map_) bytes += m.bytes();
  return bytes;
}

std::size_t KeyframeOdometer::map_capacity() const {
  const RelocalizationParams& rp = params_.relocalization;
  return rp.enabled ? static_cast<std::size_t>(std::max(rp.map_keyframes, 0)) : 0;
}

void KeyframeOdometer::start_seeking() {
  // A new loss, not one more frame of the same blindness: its own time, and
  // the segment it leaves (whose places the held pose relates to).
  if (!seeking_ || !new_segment_pending_) {
    lost_at_ns_ = last_tracked_ns_;
    held_segment_ = segment_;
  }
  seeking_ = true;
  proposed_join_.reset();
  // Held from here; a segment begun after an earlier loss is left, and its
  // own recognition starts over.
  T_held_ = T_origin_cam_;
  new_segment_pending_ = true;
}

KeyframeOdometer::WindowAdjustment KeyframeOdometer::adjust_window() const {
  WindowAdjustment a;
  BundleProblem& problem = a.problem;
  for (std::size_t k = 0; k < window_.size(); ++k) {
    problem.T_origin_kf.push_back(window_[k].T_origin_kf);
    for (const auto& [landmark, o, weight] : window_[k].sightings) {
      auto [it, added] = a.index.try_emplace(landmark, static_cast<int>(problem.points.size()));
      if (added) {
        // First seen here: its stereo point in this keyframe, in the origin frame.
        Eigen::Vector3d point;
        if (!rig_.triangulate(o, point)) {
          a.index.erase(it);
          continue;
        }
        problem.points.push_back(window_[k].T_origin_kf * point);
      }
      problem.observations.push_back({static_cast<int>(k), it->second, o, weight});
    }
  }
  problem.fixed = 1;
  a.report = bundle_adjust(rig_, problem, params_.window.iterations, params_.robust.huber_px);
  return a;
}

void KeyframeOdometer::apply_adjustment(const WindowAdjustment& a) {
  for (std::size_t k = 0; k < window_.size(); ++k) {
    window_[k].T_origin_kf = a.problem.T_origin_kf[k];
    // The kept keyframe of the same id follows (the newest is kept after this).
    if (MapKeyframe* m = kept(window_[k].id)) m->kf.T_origin_kf = window_[k].T_origin_kf;
  }
  // The current frame is the newest keyframe: its pose and points follow.
  keyframe_.T_origin_kf = window_.back().T_origin_kf;
  T_origin_cam_ = keyframe_.T_origin_kf;
  const Pose T_kf_origin = keyframe_.T_origin_kf.inverse(Eigen::Isometry);
  for (Track& t : keyframe_.tracks) {
    const auto it = a.index.find(t.landmark);
    if (it == a.index.end()) continue;
    const Eigen::Vector3d point = T_kf_origin * a.problem.points[static_cast<std::size_t>(it->second)];
    if (point.z() > 0.0) t.point = point;
  }
}

namespace {

double keyframe_quality(const RobustMotionEstimate& e, int tracked) {
  if (e.inliers <= 0 || tracked <= 0) return 0.0;
  const double support = std::min(1.0, e.inliers / 150.0);
  const double agreement = static_cast<double>(e.inliers) / tracked;
  const double precision = 1.0 / (1.0 + e.translation_sigma_m / 0.005);
  return support * agreement * precision;
}

}  // namespace

KeyframeOdometer::Measurement KeyframeOdometer::measure(const Keyframe& kf, Pyramid pyramids[2],
                                                       const Pose& T_kf_predicted, const Pose& T_kf_last,
                                                       bool still) const {
  // Where the keyframe's features should be now, by the prediction.
  const Pose T_predicted_kf = T_kf_predicted.inverse(Eigen::Isometry);
  const std::size_t n = kf.tracks.size();
  std::vector<cv::Point2f> from[2], guess[2];
  std::vector<float> scales;
  scales.reserve(n);
  for (int side = 0; side < 2; ++side) from[side].reserve(n), guess[side].reserve(n);
  const cv::Size size = pyramids[0].size;
  auto in_image = [&](double x, double y) { return x >= 0 && y >= 0 && x < size.width && y < size.height; };
  for (const Track& t : kf.tracks) {
    from[0].emplace_back(static_cast<float>(t.ref.x()), static_cast<float>(t.ref.y()));
    from[1].emplace_back(static_cast<float>(t.ref.z()), static_cast<float>(t.ref.y()));
    const Eigen::Vector3d q = T_predicted_kf * t.point;
    StereoObservation g = t.last;
    float scale = 1.0f;
    if (q.z() > 0.05) {
      const StereoObservation p = rig_.project(q);
      if (in_image(p.x(), p.y()) && in_image(p.z(), p.y())) g = p;
      // Nearer now than in the keyframe, its surroundings look larger by the ratio of the depths.
      scale = static_cast<float>(t.point.z() / q.z());
    }
    scales.push_back(scale);
    guess[0].emplace_back(static_cast<float>(g.x()), static_cast<float>(g.y()));
    guess[1].emplace_back(static_cast<float>(g.z()), static_cast<float>(g.y()));
  }
  // Keyframe to current frame in each camera, side by side.
  FlowResult flow[2];
  const Pyramid* kf_pyramid[2] = {&kf.left, &kf.right};
  const cv::Mat* valid[2] = {&valid_left_, &valid_right_};
  // Weak texture (soft blotches found at a coarse level) has little
  // gradient per pixel: standing still, where nothing moves the patches
  // between frames, and where weak texture holds most of the view, its
  // tracks are measured again with a larger window, unless the light varies
  // across the image (then it would vary across the larger window too).
  std::vector<std::size_t> weak;
  if (still) {
    for (std::size_t i = 0; i < n; ++i)
      if (kf.tracks[i].weak()) weak.push_back(i);
    if (2 * weak.size() < n) weak.clear();
  }
  const LkParams weak_tracking = params_.weak(params_.tracking);
  cv::parallel_for_(cv::Range(0, 2), [&](const cv::Range& range) {
    for (int i = range.start; i < range.end; ++i) {
      flow[i] = track_checked(*kf_pyramid[i], pyramids[i], from[i], guess[i], params_.tracking,
                              params_.checks.forward_backward_px, *valid[i], scales);
      if (weak.empty() || flow[i].photometric || weak_tracking.window_px == params_.tracking.window_px) continue;
      std::vector<cv::Point2f> weak_from, weak_guess;
      std::vector<float> weak_scales;
      for (std::size_t k : weak) {
        weak_from.push_back(from[i][k]);
        weak_guess.push_back(guess[i][k]);
        weak_scales.push_back(scales[k]);
      }
      const FlowResult f = track_checked(*kf_pyramid[i], pyramids[i], weak_from, weak_guess, weak_tracking,
                                         params_.checks.forward_backward_px, *valid[i], weak_scales);
      for (std::size_t k = 0; k < weak.size(); ++k) {
        flow[i].points[weak[k]] = f.points[k];
        flow[i].ok[weak[k]] = f.ok[k];
      }
    }
  });

  Measurement m;
  m.correspondences.reserve(n);
  for (std::size_t i = 0; i < n; ++i) {
    if (!flow[0].ok[i] || !flow[1].ok[i]) continue;
    const cv::Point2f& l = flow[0].points[i];
    const cv::Point2f& r = flow[1].points[i];
    if (std::abs(l.y - r.y) > params_.checks.row_px) continue;
    StereoCorrespondence c;
    c.ref = kf.tracks[i].ref;
    c.point_ref = kf.tracks[i].point;
    c.weight = kf.tracks[i].weight;
    c.cur = StereoObservation(l.x, 0.5 * (l.y + r.y), r.x);
    if (!rig_.triangulate(c.cur, c.point_cur)) continue;
    m.correspondences.push_back(c);
    m.track_of.push_back(i);
  }
  m.motion = estimate_motion_robust(rig_, m.correspondences, {T_kf_predicted, T_kf_last, Pose::Identity()},
                                    params_.robust, frames_);
  return m;
}

bool KeyframeOdometer::relocalize(const cv::Mat rectified[2], const double brightness[2], bool rejoin,
                                  const Pose& T_origin_now, double blind_s, Pyramid pyramids[2],
                                  double matched_brightness[2], Measurement& m) {
  const bool others_only = rejoin;
  const RelocalizationParams& rp = params_.relocalization;
  if (!rp.enabled) return false;
  std::vector<std::size_t> order;
  for (std::size_t i = 0; i < map_.size(); ++i) {
    // Those with their images: tracking confirms a place from them.
    // Rejoining: the places of the segment the loss left, which the held pose relates to.
    if ((!others_only || (map_[i].segment != segment_ && map_[i].segment == held_segment_)) && !map_[i].left.empty())
      order.push_back(i);
  }
  // Nothing to confirm against (the places of before have given up their
  // images): a keyframe of the segment may still be joined to them
  // (close_loop).
  if (order.empty()) return false;
  // The kept keyframes nearest to where the odometer thinks it is first;
  // the rest take turns for the other tries.
  const Eigen::Vector3d here = T_origin_now.translation();
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return (map_[a].kf.T_origin_kf.translation() - here).squaredNorm() <
           (map_[b].kf.T_origin_kf.translation() - here).squaredNorm();
  });
  std::vector<std::size_t> tries{order[0]};
  for (int j = 1; j < rp.candidates_per_frame && j < static_cast<int>(order.size()); ++j) {
    const std::size_t rest = order.size() - 1;
    tries.push_back(order[1 + (attempts_ * static_cast<std::size_t>(rp.candidates_per_frame - 1) +
                               static_cast<std::size_t>(j - 1)) % rest]);
  }
  ++attempts_;
  // FAST's threshold follows the noise of the last image measured, as the
  // grid detection's does.
  const int threshold = std::clamp(static_cast<int>(std::lround(4.0 * noise_sigma_)), 5, 20);
  const PlaceFeatures current = detect_and_describe(rectified[0], rp, threshold);
  if (current.descriptors.rows < rp.min_inliers) return false;
  // The segment's own motion since the loss: the truth is T_held * B * S for
  // the motion B while blind, which must be one the rig can make.
  const Pose S = T_held_.inverse(Eigen::Isometry) * T_origin_now;
  const Pose S_inv = S.inverse(Eigen::Isometry);
  auto plausible = [&](const Pose& T_origin_cur) {
    const Pose B = T_held_.inverse(Eigen::Isometry) * T_origin_cur * S_inv;
    const double angle_deg = Eigen::AngleAxisd(B.rotation()).angle() * 180.0 / M_PI;
    return B.translation().norm() <= rp.max_speed_mps * blind_s + rp.slack_m &&
           angle_deg <= rp.max_turn_dps * blind_s + rp.slack_deg;
  };
  for (std::size_t c : tries) {
    MapKeyframe& k = map_[c];
    const PlaceMatch place = match_place(k.descriptors, k.points, current, rig_, rp);
    if (!place.found || !plausible(k.kf.T_origin_kf * place.T_kf_cur)) continue;
    // Confirmed by the method itself: the keyframe's features tracked from
    // the guess, in its own images, at its brightness.
    Keyframe candidate;
    candidate.tracks = k.kf.tracks;
    candidate.T_origin_kf = k.kf.T_origin_kf;
    candidate.initial_tracks = k.kf.initial_tracks;
    candidate.id = k.id;
    Pyramid current_pyramids[2];
    double matched[2] = {brightness[0], brightness[1]};
    for (int i = 0; i < 2; ++i) {
      candidate.brightness[i] = k.kf.brightness[i];
      build_pyramid(i == 0 ? k.left : k.right, pyramid_params(), i == 0 ? candidate.left : candidate.right);
      // Into an image of its own: the frame's own stays as it is (it is its
      // pyramid's base and the image a view shows).
      cv::Mat image = rectified[i];
      if (brightness[i] > 1.0 && std::abs(k.kf.brightness[i] / brightness[i] - 1.0) > 1e-3) {
        cv::Mat brought;
        rectified[i].convertTo(brought, CV_8U, k.kf.brightness[i] / brightness[i]);
        image = brought;
        matched[i] = k.kf.brightness[i];
      }
      build_pyramid(image, pyramid_params(), current_pyramids[i]);
    }
    Measurement confirm = measure(candidate, current_pyramids, place.T_kf_cur, place.T_kf_cur);
    const Pose D = place.T_kf_cur.inverse(Eigen::Isometry) * confirm.motion.T_ref_cur;
    if (confirm.motion.status != MotionStatus::ok || confirm.motion.inliers < rp.confirm_inliers) continue;
    if (D.translation().norm() > rp.confirm_m ||
        Eigen::AngleAxisd(D.rotation()).angle() * 180.0 / M_PI > rp.confirm_deg ||
        !plausible(k.kf.T_origin_kf * confirm.motion.T_ref_cur)) {
      continue;
    }
    const double share = share_held(candidate, confirm, rectified[0].size());
    if (share < rp.tracked_share) continue;
    // The kept keyframe is the reference again; the old one's buffers serve the next frame.
    if (!keyframe_.left.empty()) spare_[0] = std::move(keyframe_.left);
    if (!keyframe_.right.empty()) spare_[1] = std::move(keyframe_.right);
    keyframe_ = std::move(candidate);
    have_keyframe_ = true;
    for (int i = 0; i < 2; ++i) {
      pyramids[i] = std::move(current_pyramids[i]);
      matched_brightness[i] = matched[i];
    }
    // Its window starts again from it: the next keyframe carries its landmarks.
    window_.clear();
    WindowEntry entry{keyframe_.T_origin_kf, {}, k.id};
    for (const Track& t : keyframe_.tracks) entry.sightings.push_back({t.landmark, t.ref, t.weight});
    window_.push_back(std::move(entry));
    covariance_kf_ = k.covariance;
    travelled_kf_m_ = k.travelled_m;
    turned_kf_rad_ = k.turned_rad;
    // Rejoining, the segment begun after the loss is joined: its kept
    // keyframes move with it into the recognised one's frame. Lost, the
    // frame has no pose of its own to move anything by: the segment it was
    // in stays as it was.
    const Pose T_joined = k.kf.T_origin_kf * confirm.motion.T_ref_cur * T_origin_now.inverse(Eigen::Isometry);
    const int joined_from = segment_;
    const int joined_to = k.segment;
    joined_from_.reset();
    if (rejoin && joined_from != joined_to) {
      joined_from_ = joined_from;
      T_joined_ = T_joined;
      move_segment(joined_from, joined_to, T_joined);
    }
    segment_ = joined_to;
    new_segment_pending_ = false;
    // A segment other than the first can still be joined to an earlier one.
    seeking_ = segment_ != 0;
    m = std::move(confirm);
    return true;
  }
  return false;
}

double KeyframeOdometer::share_held(const Keyframe& kf, const Measurement& m, cv::Size size) const {
  const Pose T_cur_kf = m.motion.T_ref_cur.inverse(Eigen::Isometry);
  const double margin = 8.0;
  const RelocalizationParams& rp = params_.relocalization;
  std::vector<char> expected(kf.tracks.size(), 0);
  int n = 0;
  for (std::size_t i = 0; i < kf.tracks.size(); ++i) {
    const Eigen::Vector3d q = T_cur_kf * kf.tracks[i].point;
    if (q.z() <= 0.1) continue;
    // At the scale it was kept at, or near it: tracking can be expected to hold it.
    const double scale = kf.tracks[i].point.norm() / q.norm();
    if (scale < 1 / rp.share_scale || scale > rp.share_scale) continue;
    const StereoObservation p = rig_.project(q);
    const bool seen = p.x() >= margin && p.z() >= margin && p.y() >= margin && p.x() < size.width - margin &&
                      p.z() < size.width - margin && p.y() < size.height - margin;
    expected[i] = seen;
    n += seen;
  }
  // Too few to tell: the other checks decide.
  if (n < rp.share_min_features) return 1.0;
  int held = 0;
  for (std::size_t k = 0; k < m.correspondences.size(); ++k)
    held += m.motion.inlier[k] && expected[m.track_of[k]];
  return static_cast<double>(held) / n;
}

RobustMotionEstimate KeyframeOdometer::refine_closure(const MapKeyframe& e, const Pose& T_e_cur, int& tried) const {
  const cv::Mat& left = keyframe_.left.image(0);
  const cv::Size size = left.size();
  // e's patches where they were, on an empty image of the same size (the
  // tracking's template), at the newest keyframe's brightness.
  cv::Mat sparse(size, CV_8U, cv::Scalar(0));
  const double gain = e.kf.brightness[0] > 1.0 ? keyframe_.brightness[0] / e.kf.brightness[0] : 1.0;
  const Pose T_cur_e = T_e_cur.inverse(Eigen::Isometry);
  constexpr int kHalf = kClosurePatch / 2;
  const int margin = kClosurePatch;
  std::vector<cv::Point2f> from, to;
  std::vector<int> rows;
  for (int row = 0; row < e.patches.rows; ++row) {
    const Eigen::Vector3d q = T_cur_e * e.points[static_cast<std::size_t>(row)].cast<double>();
    if (q.z() <= 0.1) continue;
    const StereoObservation p = rig_.project(q);
    if (p.x() < margin || p.y() < margin || p.x() >= size.width - margin || p.y() >= size.height - margin) continue;
    const Eigen::Vector3f& o = e.observations[static_cast<std::size_t>(row)];
    const cv::Rect r(static_cast<int>(std::lround(o.x())) - kHalf, static_cast<int>(std::lround(o.y())) - kHalf,
                     kClosurePatch, kClosurePatch);
    if ((r & cv::Rect(0, 0, size.width, size.height)) != r) continue;
    e.patches.row(row).reshape(1, kClosurePatch).convertTo(sparse(r), CV_8U, gain);
    from.emplace_back(o.x(), o.y());
    to.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()));
    rows.push_back(row);
  }
  RobustMotionEstimate none;
  tried = static_cast<int>(rows.size());
  if (tried < params_.relocalization.confirm_inliers) return none;
  // Level 0 only (the template is patches), from the guess, checked back.
  const cv::Size window(kClosurePatch - 4, kClosurePatch - 4);
  const cv::TermCriteria stop(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 30, 0.01);
  std::vector<unsigned char> status, back_status;
  std::vector<float> error;
  cv::calcOpticalFlowPyrLK(sparse, left, from, to, status, error, window, 0, stop, cv::OPTFLOW_USE_INITIAL_FLOW);
  std::vector<cv::Point2f> back = from;
  cv::calcOpticalFlowPyrLK(left, sparse, to, back, back_status, error, window, 0, stop, cv::OPTFLOW_USE_INITIAL_FLOW);
  std::vector<cv::Point2f> found;
  std::vector<int> found_rows;
  for (std::size_t i = 0; i < rows.size(); ++i) {
    if (!status[i] || !back_status[i]) continue;
    const cv::Point2f d = back[i] - from[i];
    if (d.dot(d) > params_.checks.forward_backward_px * params_.checks.forward_backward_px) continue;
    found.push_back(to[i]);
    found_rows.push_back(rows[i]);
  }
  const double offset = rig_.cx - rig_.cx_right;
  const double min_disparity = rig_.disparity_at_depth(params_.checks.max_depth_m) + offset;
  const double max_disparity =
      std::min(rig_.disparity_at_depth(params_.checks.min_depth_m) + offset, 0.5 * size.width);
  const FlowResult stereo = match_stereo_rectified(keyframe_.left, keyframe_.right, found, min_disparity,
                                                   max_disparity, params_.checks, params_.stereo, valid_right_);
  std::vector<StereoCorrespondence> cs;
  for (std::size_t i = 0; i < found.size(); ++i) {
    if (!stereo.ok[i]) continue;
    const cv::Point2f& l = found[i];
    const cv::Point2f& r = stereo.points[i];
    StereoCorrespondence c;
    c.ref = e.observations[static_cast<std::size_t>(found_rows[i])].cast<double>();
    c.point_ref = e.points[static_cast<std::size_t>(found_rows[i])].cast<double>();
    c.cur = StereoObservation(l.x, 0.5 * (l.y + r.y), r.x);
    if (!rig_.triangulate(c.cur, c.point_cur)) continue;
    cs.push_back(c);
  }
  return estimate_motion_robust(rig_, cs, {T_e_cur}, params_.robust.at_inlier_px(), frames_);
}

namespace {

// For each node, the first node (the smallest index) of the part of the
// graph its edges connect it to.
std::vector<int> gauge_of_parts(const PoseGraph& graph) {
  std::vector<int> part(graph.T_origin_node.size());
  for (std::size_t n = 0; n < part.size(); ++n) part[n] = static_cast<int>(n);
  auto root = [&](int n) {
    while (part[static_cast<std::size_t>(n)] != n) {
      part[static_cast<std::size_t>(n)] = part[static_cast<std::size_t>(part[static_cast<std::size_t>(n)])];
      n = part[static_cast<std::size_t>(n)];
    }
    return n;
  };
  for (const PoseGraphEdge& edge : graph.edges) {
    const int a = root(edge.from), b = root(edge.to);
    // The smaller index stays the root, so each part's root is its first node.
    if (a != b) part[static_cast<std::size_t>(std::max(a, b))] = std::min(a, b);
  }
  std::vector<int> gauge(part.size());
  for (std::size_t n = 0; n < part.size(); ++n) gauge[n] = root(static_cast<int>(n));
  return gauge;
}

Matrix6 information_of(Matrix6 covariance, double floor_m, double floor_rad) {
  covariance.topLeftCorner<3, 3>().diagonal().array() += floor_m * floor_m;
  covariance.bottomRightCorner<3, 3>().diagonal().array() += floor_rad * floor_rad;
  return covariance.ldlt().solve(Matrix6::Identity());
}

}  // namespace

bool KeyframeOdometer::close_loop(OdometryResult& result) {
  const LoopParams& lp = params_.loop;
  const RelocalizationParams& rp = params_.relocalization;
  // The keyframe just made and kept (not one that could not be made).
  if (!lp.enabled || !have_keyframe_ || map_.size() < 2 || map_.back().id != keyframe_.id) return false;
  // A segment begun after a loss and not yet joined looks for the places of
  // the segments before it at every keyframe; a loop within a segment is
  // closed at most once in `every` keyframes.
  const bool joining = seeking_ && !new_segment_pending_ && map_.back().segment == segment_ && segment_ != 0;
  const bool spaced = last_closure_ == 0 || keyframe_.id >= last_closure_ + static_cast<std::uint64_t>(std::max(1, lp.every));
  if (!joining && !spaced) return false;
  const MapKeyframe& cur = map_.back();
  if (cur.descriptors.rows < rp.confirm_inliers) return false;
  const Pose& T_cur = cur.kf.T_origin_kf;
  // Kept keyframes of this segment that the rig has walked or turned away
  // from, where the drift since lets them be, looking the same way.
  auto allowed_m = [&](const MapKeyframe& e) { return lp.radius_m + lp.drift_share * (cur.path_m - e.path_m); };
  auto allowed_deg = [&](const MapKeyframe& e) { return lp.slack_deg + lp.drift_deg_per_m * (cur.path_m - e.path_m); };
  std::vector<std::pair<double, std::size_t>> candidates;
  for (std::size_t i = 0; spaced && i + 1 < map_.size(); ++i) {
    const MapKeyframe& e = map_[i];
    if (e.segment != cur.segment || e.descriptors.rows < rp.confirm_inliers) continue;
    if (cur.path_m - e.path_m < lp.min_path_m) continue;
    const double d = (e.kf.T_origin_kf.translation() - T_cur.translation()).norm();
    if (d > allowed_m(e)) continue;
    const double view =
        std::acos(std::clamp(e.kf.T_origin_kf.linear().col(2).dot(T_cur.linear().col(2)), -1.0, 1.0)) * 180.0 / M_PI;
    if (view > lp.view_deg) continue;
    candidates.emplace_back(d, i);
  }
  std::sort(candidates.begin(), candidates.end());
  if (static_cast<int>(candidates.size()) > lp.candidates) candidates.resize(static_cast<std::size_t>(std::max(0, lp.candidates)));
  // The places of other segments, for a segment begun after a loss: the
  // truth is T_held * B * S (S the segment's own motion since the loss, B
  // the motion while blind, which must be one the rig can make: the
  // relocalization's gate). Where the segment has walked far, its rotation
  // while blind turns its whole path, so the place is judged by the B it
  // would take, within the view's slack: the nearest first, the rest in
  // turns on the keyframes after. These are the places a relocalization can
  // no longer try, having given up their images.
  const double blind_s = 1e-9 * static_cast<double>(segment_start_ns_ - lost_at_ns_);
  const Pose S = T_held_.inverse(Eigen::Isometry) * T_cur;
  const Pose S_inv = S.inverse(Eigen::Isometry);
  auto blind_motion = [&](const Pose& T_origin_true) {
    return Pose(T_held_.inverse(Eigen::Isometry) * T_origin_true * S_inv);
  };
  auto plausible = [&](const Pose& B, double slack_m, double slack_deg) {
    return B.translation().norm() <= rp.max_speed_mps * blind_s + rp.slack_m + slack_m &&
           angle_deg(B) <= rp.max_turn_dps * blind_s + rp.slack_deg + slack_deg;
  };
  std::size_t own = candidates.size();
  if (joining) {
    const double reach_m = lp.radius_m + lp.view_deg * M_PI / 180.0 * S.translation().norm();
    std::vector<std::pair<double, std::size_t>> others;
    for (std::size_t i = 0; i + 1 < map_.size(); ++i) {
      const MapKeyframe& e = map_[i];
      if (e.segment == cur.segment || e.segment != held_segment_ || e.descriptors.rows < rp.confirm_inliers) continue;
      const Pose B = blind_motion(e.kf.T_origin_kf);
      if (plausible(B, reach_m, lp.view_deg)) others.emplace_back(B.translation().norm(), i);
    }
    std::sort(others.begin(), others.end());
    const int tries = std::max(1, rp.candidates_per_frame);
    for (int j = 0; j < tries && j < static_cast<int>(others.size()); ++j) {
      const std::size_t k = j == 0 || others.size() < 2
                                ? 0
                                : 1 + (join_attempts_ * static_cast<std::size_t>(tries - 1) +
                                       static_cast<std::size_t>(j - 1)) % (others.size() - 1);
      candidates.push_back(others[k]);
    }
    ++join_attempts_;
    // A join proposed by a keyframe waits for a later one to agree, for
    // three keyframes at most.
    if (proposed_join_ && ++proposed_join_age_ > 3) proposed_join_.reset();
  }
  if (candidates.empty()) return false;
  PlaceFeatures here;
  here.descriptors = cur.descriptors;
  for (std::size_t r = 0; r < cur.observations.size(); ++r) {
    here.pixels.emplace_back(cur.observations[r].x(), cur.observations[r].y());
    here.index.push_back(static_cast<int>(r));
  }
  for (std::size_t tried_candidate = 0; tried_candidate < candidates.size(); ++tried_candidate) {
    const std::size_t index = candidates[tried_candidate].second;
    const bool join = tried_candidate >= own;
    const MapKeyframe& e = map_[index];
    // The descriptors' guess (PnP on the kept keyframe's stereo points) ...
    const PlaceMatch place = match_place(e.descriptors, e.points, here, rig_, rp);
    if (!place.found) continue;
    // ... bettered, where it can be, by the method's own robust motion
    // between the two keyframes' stereo features, from every match (as
    // many inliers as PnP needs, agreeing with it) ...
    std::vector<StereoCorrespondence> cs;
    cs.reserve(place.pairs.size());
    for (const auto& [row_e, row_c] : place.pairs) {
      StereoCorrespondence c;
      c.ref = e.observations[static_cast<std::size_t>(row_e)].cast<double>();
      c.point_ref = e.points[static_cast<std::size_t>(row_e)].cast<double>();
      c.cur = cur.observations[static_cast<std::size_t>(row_c)].cast<double>();
      c.point_cur = cur.points[static_cast<std::size_t>(row_c)].cast<double>();
      cs.push_back(c);
    }
    const Pose T_e_cur_odometry = e.kf.T_origin_kf.inverse(Eigen::Isometry) * T_cur;
    auto agrees = [&](const Pose& T) {
      const Pose D = place.T_kf_cur.inverse(Eigen::Isometry) * T;
      return D.translation().norm() <= rp.confirm_m && angle_deg(D) <= rp.confirm_deg;
    };
    // A place is matched by descriptors and confirmed strictly: at inlier_px.
    RobustParams matching = params_.robust.at_inlier_px();
    matching.min_inliers = rp.min_inliers;
    // (Across segments the odometry's relative pose means nothing: PnP's alone.)
    const RobustMotionEstimate matched =
        join ? estimate_motion_robust(rig_, cs, {place.T_kf_cur}, matching, frames_)
             : estimate_motion_robust(rig_, cs, {T_e_cur_odometry, place.T_kf_cur}, matching, frames_);
    const Pose guess = matched.status == MotionStatus::ok && agrees(matched.T_ref_cur) ? matched.T_ref_cur
                                                                                      : place.T_kf_cur;
    // ... and measured by tracking the kept keyframe's features from there:
    // as many inliers as a relocalization's confirmation, and most of the
    // features in view (from a guess too far off, tracking settles on a
    // consistent few: 52 of some 200 at 12 mm off the truth), agreeing
    // with PnP.
    int tried = 0;
    const RobustMotionEstimate motion = refine_closure(e, guess, tried);
    if (motion.status != MotionStatus::ok || motion.inliers < rp.confirm_inliers ||
        motion.inliers < lp.tracked_share * tried || !agrees(motion.T_ref_cur)) {
      continue;
    }
    if (join) {
      // A blind walk the rig can make, or no join.
      if (!plausible(blind_motion(e.kf.T_origin_kf * motion.T_ref_cur), 0.0, 0.0)) continue;
      // The gate is wide after a long blind walk (a turn of 180° a second),
      // and a join is not undone: two keyframes, each verified on its own,
      // must put the segment at the same place (within the agreement a
      // relocalization's confirmation asks of its guess).
      const Pose T_joined = e.kf.T_origin_kf * motion.T_ref_cur * T_cur.inverse(Eigen::Isometry);
      if (proposed_join_) {
        const Pose D = proposed_join_->inverse(Eigen::Isometry) * T_joined;
        if (D.translation().norm() <= rp.confirm_m && angle_deg(D) <= rp.confirm_deg) {
          join_segment(e, motion, result);
          return true;
        }
      }
      proposed_join_ = T_joined;
      proposed_join_age_ = 0;
      return false;
    }
    // The correction it asks for is one the drift can explain.
    const Pose C = T_e_cur_odometry.inverse(Eigen::Isometry) * motion.T_ref_cur;
    if (C.translation().norm() > allowed_m(e) || angle_deg(C) > allowed_deg(e)) continue;

    closures_.push_back({e.id, cur.id, motion.T_ref_cur, motion.covariance});
    // The pose graph of the segment's kept keyframes: each from its parent
    // as measured (its step's uncertainty, widened by the drift model), and
    // every closure; a keyframe without a parent in it holds the gauge.
    PoseGraph graph;
    std::unordered_map<std::uint64_t, int> node;
    std::vector<std::size_t> entry_of;
    for (std::size_t i = 0; i < map_.size(); ++i) {
      if (map_[i].segment != cur.segment) continue;
      node.emplace(map_[i].id, static_cast<int>(graph.T_origin_node.size()));
      graph.T_origin_node.push_back(map_[i].kf.T_origin_kf);
      entry_of.push_back(i);
    }
    for (std::size_t n = 0; n < entry_of.size(); ++n) {
      const MapKeyframe& k = map_[entry_of[n]];
      const auto p = k.parent != 0 ? node.find(k.parent) : node.end();
      if (p == node.end()) continue;
      graph.edges.push_back({p->second, static_cast<int>(n), k.T_parent_kf,
                             information_of(k.step_covariance + edge_noise(k.step_m, k.step_rad), 0.0, 0.0)});
    }
    for (const Closure& c : closures_) {
      const auto from = node.find(c.from), to = node.find(c.to);
      if (from == node.end() || to == node.end()) continue;
      graph.edges.push_back({from->second, to->second, c.T_from_to,
                             information_of(c.covariance, lp.floor_m, lp.floor_deg * M_PI / 180.0)});
    }
    // The oldest keyframe of each connected part holds its gauge: the first
    // of the segment, and of a part that lost its link when the keyframes
    // between gave way. A segment joined after a loss is linked by its
    // join, and moves with the rest.
    const std::vector<int> gauge = gauge_of_parts(graph);
    graph.fixed.assign(graph.T_origin_node.size(), false);
    for (std::size_t n = 0; n < gauge.size(); ++n) graph.fixed[static_cast<std::size_t>(gauge[n])] = true;
    const PoseGraphReport report = optimize_pose_graph(graph, lp.iterations);
    if (!report.solved) {
      closures_.pop_back();
      continue;
    }
    last_closure_ = cur.id;
    const Pose T_before = T_origin_cam_;
    // The keyframes' new poses, and their uncertainty as the graph now
    // holds it (its edges' drift and floors included): relative to the
    // keyframe holding the gauge of their part of the graph (reached along
    // the parents), plus that one's own carried to them, and the drift
    // model's for its path. Without it, one of before no longer holds.
    const auto covariances = pose_graph_covariances(graph);
    for (std::size_t n = 0; n < entry_of.size(); ++n) {
      MapKeyframe& k = map_[entry_of[n]];
      k.kf.T_origin_kf = graph.T_origin_node[n];
      k.graph_covariance.reset();
      if (!covariances) continue;
      const std::size_t root = static_cast<std::size_t>(gauge[n]);
      const MapKeyframe& gauge_keyframe = map_[entry_of[root]];
      const Pose T_gauge_k = graph.T_origin_node[root].inverse(Eigen::Isometry) * graph.T_origin_node[n];
      k.graph_covariance = with_drift((*covariances)[n] + covariance_carried(T_gauge_k, gauge_keyframe.covariance),
                                      params_.uncertainty, gauge_keyframe.travelled_m, gauge_keyframe.turned_rad);
    }
    for (WindowEntry& w : window_) {
      if (const auto it = node.find(w.id); it != node.end()) w.T_origin_kf = graph.T_origin_node[static_cast<std::size_t>(it->second)];
    }
    MapKeyframe& closed = map_.back();
    keyframe_.T_origin_kf = closed.kf.T_origin_kf;
    T_origin_cam_ = keyframe_.T_origin_kf * T_kf_last_;
    take_recognised(e, motion, closed);
    result.loop_closed = true;
    result.loop_keyframe = e.id;
    result.T_loop = motion.T_ref_cur;
    result.T_jump = T_before.inverse(Eigen::Isometry) * T_origin_cam_;
    return false;
  }
  return false;
}

void KeyframeOdometer::move_segment(int from, int to, const Pose& T_to_from) {
  for (MapKeyframe& other : map_) {
    if (other.segment != from) continue;
    other.segment = to;
    other.kf.T_origin_kf = T_to_from * other.kf.T_origin_kf;
    // Its graph's uncertainty was from the joined segment's start.
    other.graph_covariance.reset();
  }
}

void KeyframeOdometer::take_recognised(const MapKeyframe& e, const RobustMotionEstimate& motion, MapKeyframe& newest) {
  // The uncertainty is the recognised keyframe's, carried by the measurement.
  covariance_kf_ = covariance_carried(motion.T_ref_cur, e.covariance) + motion.covariance;
  covariance_cam_ = covariance_kf_;
  travelled_kf_m_ = travelled_m_ = e.travelled_m;
  turned_kf_rad_ = turned_rad_ = e.turned_rad;
  newest.covariance = covariance_kf_;
  newest.travelled_m = travelled_kf_m_;
  newest.turned_rad = turned_kf_rad_;
}

void KeyframeOdometer::join_segment(const MapKeyframe& e, const RobustMotionEstimate& motion, OdometryResult& result) {
  // The segment moves whole into the recognised keyframe's: nothing of it
  // relates to the other but this measurement, so the graph would put it
  // exactly there. The measurement is kept as an edge of the graph, which
  // joins the two for every closure after.
  MapKeyframe& cur = map_.back();
  const Pose T_joined = e.kf.T_origin_kf * motion.T_ref_cur * cur.kf.T_origin_kf.inverse(Eigen::Isometry);
  const int joined_from = cur.segment;
  const int joined_to = e.segment;
  move_segment(joined_from, joined_to, T_joined);
  // The window holds this segment's keyframes only (it starts again after a loss).
  for (WindowEntry& w : window_) w.T_origin_kf = T_joined * w.T_origin_kf;
  closures_.push_back({e.id, cur.id, motion.T_ref_cur, motion.covariance});
  last_closure_ = cur.id;
  keyframe_.T_origin_kf = cur.kf.T_origin_kf;
  T_origin_cam_ = keyframe_.T_origin_kf * T_kf_last_;
  T_held_ = T_joined * T_held_;
  take_recognised(e, motion, cur);
  joined_from_ = joined_from;
  T_joined_ = T_joined;
  proposed_join_.reset();
  segment_ = joined_to;
  // A segment other than the first can still be joined to an earlier one.
  seeking_ = segment_ != 0;
  result.loop_keyframe = e.id;
  result.T_loop = motion.T_ref_cur;
}

void KeyframeOdometer::add_row_sample(const RowSample& sample) {
  if (row_samples_.size() < kRowSamples) {
    row_samples_.push_back(sample);
  } else {
    row_samples_[row_next_] = sample;
  }
  row_next_ = (row_next_ + 1) % kRowSamples;
  rows_sampled_ = true;
}

OdometryResult KeyframeOdometer::process(const StereoFrame& frame) {
  OdometryResult result = track(frame);
  if (std::optional<OdometryResult> finished = finish()) return std::move(*finished);
  return result;
}

void KeyframeOdometer::fill_result(OdometryResult& r) const {
  r.T_origin_cam = T_origin_cam_;
  r.covariance = reported_covariance();
  r.noise_sigma = noise_sigma_;
  r.cells_covered = cells_covered_;
  r.rows = rows_;
  r.segment = segment_;
  // Tracked, or the first frame (the first keyframe itself).
  if (have_keyframe_ && (r.state == TrackingState::tracking ||
                         (r.state == TrackingState::initializing && !r.segment_start))) {
    r.keyframe_id = keyframe_.id;
    r.T_kf_cam = T_kf_last_;
    r.covariance_kf_cam = covariance_step_;
  }
  r.features = static_cast<int>(keyframe_.tracks.size());
  r.feature_views.reserve(keyframe_.tracks.size());
  const Pose T_last_kf = T_kf_last_.inverse(Eigen::Isometry);
  for (const Track& t : keyframe_.tracks) {
    r.feature_views.push_back({cv::Point2f(static_cast<float>(t.last.x()), static_cast<float>(t.last.y())),
                               (T_last_kf * t.point).z()});
  }
}

void KeyframeOdometer::report_relocalized(OdometryResult& r, const Pose& T_before) const {
  // The jump as reported: after the window's adjustment, if this frame
  // became a keyframe.
  r.relocalized = true;
  r.T_jump = T_before.inverse(Eigen::Isometry) * T_origin_cam_;
  r.T_prev_cur = r.T_jump;
  if (joined_from_) {
    r.joined_segment = joined_from_;
    r.T_join = T_joined_;
  }
}

std::optional<OdometryResult> KeyframeOdometer::finish() {
  if (!pending_) return std::nullopt;
  PendingKeyframe p = std::move(*pending_);
  pending_.reset();
  OdometryResult result = std::move(p.result);
  // A relocalized frame was measured from a kept keyframe across the blind
  // walk, often a metre or more away, by tracks that crossed that whole
  // change of view: the keyframe it makes starts from its own stereo
  // matches alone, and the window from it, so that the relocalization
  // stays one measured step (the map's edge from the recognised keyframe,
  // with its uncertainty) and no landmark or adjustment carries its error
  // on (docs/architecture.md, "Relocalization").
  make_keyframe(std::move(p.left), std::move(p.right), p.brightness, p.seen, true, p.relocalized);
  result.keyframe = true;
  // A frame just relocalized was placed against the map already: it closes
  // no loop of its own (and reports one jump, not two).
  // A join of its segment to the places of before is reported as a
  // relocalization that joins (the pose continues from the true place).
  const bool joined = !p.relocalized && close_loop(result);
  // The step from the last frame includes the closure's jump.
  if (result.loop_closed) result.T_prev_cur = p.T_before.inverse(Eigen::Isometry) * T_origin_cam_;
  if (p.relocalized || joined) report_relocalized(result, p.T_before);
  fill_result(result);
  return result;
}

OdometryResult KeyframeOdometer::track(const StereoFrame& frame) {
  finish();  // work left from the frame before, if any
  // Standing still up to the last frame; this one counts on once it is measured.
  const int still_before = std::exchange(still_frames_, 0);
  OdometryResult result = result_for(frame, T_origin_cam_);
  frame_t_ns_ = frame.t_ns;
  cv::Mat grey[2];
  if (!grey_pair(frame, grey)) {
    result.state = started_ ? TrackingState::lost : TrackingState::initializing;
    result.covariance = reported_covariance();
    result.segment = segment_;
    return result;
  }
  ensure_maps(grey[0].size());
  if (frame.discontinuity && started_) {
    // Frames from before the gap are no reference: start again where we
    // are, unless a kept place is recognised.
    result.segment_start = true;
    forget_reference();
    T_last_cur_ = Pose::Identity();
    start_seeking();
  }
  // Each image into a buffer with the margin the tracking pyramids need, so
  // that the pyramids use it in place.
  cv::Mat rectified[2];
  for (int i = 0; i < 2; ++i) rectified[i] = pools_[i].acquire(grey[0].size(), image_margin());
  result.rectified_left = rectified[0];
  ++frames_;

  // Per camera, side by side: rectification, brightness matched to the
  // keyframe's (Lucas-Kanade assumes constant brightness, and an exposure
  // change of a few per cent otherwise shifts every track by a fraction of a
  // pixel), then the pyramid, while the image is still in the cache.
  // The mean over the whole image is the precise measure of a change of the
  // light that is the same everywhere (exposure, flicker); where it
  // disagrees with the keyframe's features' own (their patches where the
  // prediction puts them) by more than `local_light`, something in the view
  // changed locally — a dark coat or a lamp filling part of it, the rig
  // turned from a window to a wall — and the features' gain holds (the
  // mean's would change the contrast of every patch: a black fifth of the
  // view lost the frame).
  std::vector<cv::Point2d> kept_at[2], now_at[2];
  if (have_keyframe_ && params_.local_light) {
    // A median over a few hundred features spread over the view judges a
    // gain to well under a per cent; every one of them would cost more.
    const std::size_t tracks = keyframe_.tracks.size(), sampled = std::min<std::size_t>(tracks, 256);
    const Pose T_predicted_kf = (T_kf_last_ * T_last_cur_).inverse(Eigen::Isometry);
    for (std::size_t i = 0; i < sampled; ++i) {
      const Track& t = keyframe_.tracks[i * tracks / sampled];
      const Eigen::Vector3d q = T_predicted_kf * t.point;
      if (q.z() <= 0.05) continue;
      const StereoObservation p = rig_.project(q);
      kept_at[0].emplace_back(t.ref.x(), t.ref.y());
      kept_at[1].emplace_back(t.ref.z(), t.ref.y());
      now_at[0].emplace_back(p.x(), p.y());
      now_at[1].emplace_back(p.z(), p.y());
    }
  }
  Pyramid pyramids[2];
  double brightness[2] = {0, 0};
  const cv::Mat* masks[2] = {&valid_left_, &valid_right_};
  const Pyramid* kf_pyramid[2] = {&keyframe_.left, &keyframe_.right};
  cv::parallel_for_(cv::Range(0, 2), [&](const cv::Range& range) {
    for (int i = range.start; i < range.end; ++i) {
      cv::Mat& image = rectified[i];
      rectify_into(maps_, i == 1, grey[i], image);
      brightness[i] = mean_brightness(image, *masks[i]);
      if (have_keyframe_ && brightness[i] > 1.0) {
        double gain = keyframe_.brightness[i] / brightness[i];
        double matched = keyframe_.brightness[i];
        if (const auto local = median_patch_ratio(kf_pyramid[i]->image(0), kept_at[i], image, now_at[i]);
            local && std::abs(*local / gain - 1.0) > *params_.local_light) {
          gain = *local;
          matched = brightness[i] * gain;
        }
        if (std::abs(gain - 1.0) > 1e-3) {
          image.convertTo(image, CV_8U, gain);
          brightness[i] = matched;
        }
      }
      pyramids[i] = std::move(spare_[i]);
      // Its derivatives where the tracks' way back needs them; all of them
      // only if it becomes a keyframe (make_keyframe, after its pose).
      build_pyramid_images(image, pyramid_params(), pyramids[i]);
    }
  });
  auto filled = [&](OdometryResult& r) -> OdometryResult& {
    fill_result(r);
    return r;
  };
  const double since_lost_s = 1e-9 * static_cast<double>(frame.t_ns - lost_at_ns_);
  Measurement m;
  bool relocalized = false;
  if (!have_keyframe_) {
    // Lost (or after a gap): a place kept from before, if this view is one.
    relocalized = started_ && seeking_ &&
                  relocalize(rectified, brightness, false, T_origin_cam_, since_lost_s, pyramids, brightness, m);
    if (!relocalized) {
      make_keyframe(std::move(pyramids[0]), std::move(pyramids[1]), brightness, {}, false);
      // Before the first keyframe the odometer is starting; after, it has lost the scene.
      result.state = started_ && !result.segment_start ? TrackingState::lost : TrackingState::initializing;
      started_ = true;
      // Lost: there was no keyframe to measure this frame against (the last
      // one had too few features).
      result.motion = have_keyframe_ && result.state != TrackingState::lost ? MotionStatus::ok
                                                                             : MotionStatus::too_few_points;
      result.keyframe = have_keyframe_;
      return filled(result);
    }
  } else {
    // Keyframe to current frame, from the constant-velocity prediction.
    m = measure(keyframe_, pyramids, T_kf_last_ * T_last_cur_, T_kf_last_,
                still_before >= params_.selection.still_frames);
    if (m.motion.status != MotionStatus::ok) {
      result.tracked = static_cast<int>(m.correspondences.size());
      result.motion = m.motion.status;
      result.inliers = m.motion.inliers;
      result.residual_px = m.motion.rms_px;
      result.sigma_m = m.motion.translation_sigma_m;
      // Too little evidence: hold the pose, start a new keyframe here. The next
      // segment continues from the held pose, so nothing jumps.
      result.state = TrackingState::lost;
      T_last_cur_ = Pose::Identity();
      start_seeking();
      make_keyframe(std::move(pyramids[0]), std::move(pyramids[1]), brightness, {}, false);
      result.keyframe = have_keyframe_;
      return filled(result);
    }
    // A segment begun after a loss looks for the places of before now and then.
    const RelocalizationParams& rp = params_.relocalization;
    if (seeking_ && !new_segment_pending_ && frames_ % static_cast<std::uint64_t>(std::max(1, rp.retry_every)) == 0) {
      Measurement rejoin;
      Pyramid rejoined[2];
      double rejoined_brightness[2];
      const double blind_s = 1e-9 * static_cast<double>(segment_start_ns_ - lost_at_ns_);
      const Pose T_origin_now = keyframe_.T_origin_kf * m.motion.T_ref_cur;
      // The frame measured from its own segment's keyframe: with its
      // measurement from the recognised one, the join's edge in the graph.
      const std::uint64_t segment_kf = keyframe_.id;
      const Pose T_segment_kf_cur = m.motion.T_ref_cur;
      const Matrix6 segment_covariance = m.motion.covariance;
      if (relocalize(rectified, brightness, true, T_origin_now, blind_s, rejoined, rejoined_brightness, rejoin)) {
        if (joined_from_ && kept(segment_kf) != nullptr) {
          const Pose T_cur_segment_kf = T_segment_kf_cur.inverse(Eigen::Isometry);
          closures_.push_back({keyframe_.id, segment_kf, rejoin.motion.T_ref_cur * T_cur_segment_kf,
                               covariance_carried(T_cur_segment_kf, rejoin.motion.covariance + segment_covariance)});
        }
        relocalized = true;
        m = std::move(rejoin);
        for (int i = 0; i < 2; ++i) {
          pyramids[i] = std::move(rejoined[i]);
          brightness[i] = rejoined_brightness[i];
        }
      }
    }
  }
  const RobustMotionEstimate& motion = m.motion;
  result.tracked = static_cast<int>(m.correspondences.size());
  result.motion = motion.status;
  result.inliers = motion.inliers;
  result.residual_px = motion.rms_px;
  result.sigma_m = motion.translation_sigma_m;
  Keyframe& kf = keyframe_;
  const Pose T_before = T_origin_cam_;
  const Pose T_kf_cur = motion.T_ref_cur;
  if (relocalized) {
    keep_pending_ = false;  // the keyframe is a kept one
  } else if (keep_pending_) {
    keep_keyframe();
  }
  T_last_cur_ = relocalized ? Pose::Identity() : T_kf_last_.inverse(Eigen::Isometry) * T_kf_cur;
  T_kf_last_ = T_kf_cur;
  T_origin_cam_ = kf.T_origin_kf * T_kf_cur;
  last_tracked_ns_ = frame.t_ns;
  // First order: the keyframe's uncertainty carried to here, plus this motion's.
  covariance_step_ = motion.covariance;
  covariance_cam_ = covariance_carried(T_kf_cur, covariance_kf_) + motion.covariance;
  travelled_m_ = travelled_kf_m_ + T_kf_cur.translation().norm();
  turned_rad_ = turned_kf_rad_ + Eigen::AngleAxisd(T_kf_cur.rotation()).angle();
  result.T_prev_cur = T_last_cur_;
  result.state = TrackingState::tracking;
  result.quality = keyframe_quality(motion, result.tracked);

  // Only the inliers stay with the keyframe.
  std::vector<Track> kept;
  std::vector<Sighting> seen;
  for (std::size_t k = 0; k < m.correspondences.size(); ++k) {
    if (!motion.inlier[k]) continue;
    Track t = kf.tracks[m.track_of[k]];
    t.last = m.correspondences[k].cur;
    kept.push_back(t);
    seen.push_back({t.landmark, t.last, t.weight});
  }
  kf.tracks = std::move(kept);

  const KeyframeSelection& kp = params_.selection;
  const double angle_deg = Eigen::AngleAxisd(T_kf_cur.rotation()).angle() * 180.0 / M_PI;
  const double median_depth = motion.median_depth_m;
  // Standing still: the step from the last frame within the noise of the estimate.
  const bool still = !relocalized && frames_ > 1 &&
                     T_last_cur_.translation().norm() < kp.still_sigmas * motion.translation_sigma_m &&
                     Eigen::AngleAxisd(T_last_cur_.rotation()).angle() * 180.0 / M_PI <
                         kp.still_sigmas * motion.rotation_sigma_deg;
  still_frames_ = still ? still_before + 1 : 0;
  const bool view_changed = motion.inliers < kp.min_tracked_ratio * static_cast<double>(kf.initial_tracks) ||
                            motion.inliers < kp.min_tracked || angle_deg > kp.max_rotation_deg ||
                            T_kf_cur.translation().norm() > kp.max_translation_ratio * median_depth;
  if (view_changed) {
    // The keyframe's own work is left to finish(); the result as tracked
    // goes out now, from the keyframe it was measured against.
    PendingKeyframe p;
    p.left = std::move(pyramids[0]);
    p.right = std::move(pyramids[1]);
    p.brightness[0] = brightness[0];
    p.brightness[1] = brightness[1];
    p.seen = std::move(seen);
    p.relocalized = relocalized;
    p.T_before = T_before;
    if (relocalized) report_relocalized(result, T_before);
    // As measured; finish() fills in the rest as the keyframe leaves it.
    p.result = result;
    pending_ = std::move(p);
    return filled(result);
  }
  spare_[0] = std::move(pyramids[0]);
  spare_[1] = std::move(pyramids[1]);
  if (relocalized) report_relocalized(result, T_before);
  return filled(result);
}

}  // namespace vodom
