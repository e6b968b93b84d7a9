// The stereo odometer: one call per stereo pair, returning a result that
// carries its status. Two methods stand behind this one interface: the
// thesis' frame-to-frame odometer (core/frame_to_frame.h) and the keyframe
// odometer (core/keyframe_odometer.h); a profile picks one (core/profile.h).
//
// Frame convention (docs/conventions.md): the pose T_origin_cam is the left
// rectified camera (x right, y down, z forward) expressed in the frame of the
// same camera at the first processed frame (or at the last reset):
// p_origin = T_origin_cam * p_cam. Each step's motion T_prev_cur maps points
// of the current frame into the previous one, and
// T_origin_cam(k) = T_origin_cam(k-1) * T_prev_cur(k).
#pragma once

#include <cstdint>
#include <optional>
#include <opencv2/core.hpp>
#include <vector>

#include "core/calibration.h"
#include "core/motion.h"
#include "core/rows.h"
#include "core/types.h"

namespace vodom {

enum class TrackingState { initializing, tracking, lost };

const char* to_string(TrackingState state);

// A feature as the operator would see it: position in the rectified left image and depth.
struct FeatureView {
  cv::Point2f pixel;
  double depth_m;
};

struct OdometryResult {
  std::int64_t index = 0;
  std::int64_t t_ns = 0;
  TrackingState state = TrackingState::initializing;
  // Outcome of this frame's motion estimate; on anything but ok the pose is held.
  MotionStatus motion = MotionStatus::too_few_points;
  Pose T_origin_cam = Pose::Identity();
  Pose T_prev_cur = Pose::Identity();
  int tracked = 0;              // features carried over from the reference with a new 3D point
  int inliers = 0;              // of those, used by the final motion estimate
  int features = 0;             // features with a 3D point, the reference of the next frame
  double residual_rms_m = 0.0;  // frame-to-frame method: 3D residual of the inliers
  double residual_px = 0.0;     // keyframe method: reprojection error of the inliers
  double sigma_m = 0.0;         // keyframe method: estimated 1-sigma of the position, this frame
  // Keyframe method: the covariance of T_origin_cam, propagated along the
  // keyframe chain from the origin: of an increment xi in the camera's own
  // frame, T_origin_cam = estimate * exp(xi), xi = (translation m, rotation
  // rad). Absent for a method that does not estimate it.
  std::optional<Matrix6> covariance;
  bool keyframe = false;        // keyframe method: this frame became the reference
  // Keyframe method, of the reference keyframe: the sensor noise measured in
  // its left image (grey levels, 1-sigma) and the share of the detection
  // grid's cells that hold one of its features (0..1).
  double noise_sigma = 0.0;
  double cells_covered = 0.0;
  // Keyframe method: how the two cameras' rows agree, from the newest
  // keyframes' fresh stereo matches (core/rows.h); absent until enough
  // matches spread over the image.
  std::optional<RowAgreement> rows;
  bool segment_start = false;   // after a gap in the stream: a new start from the held pose
  // Keyframe method: the segment this pose belongs to, counted from 0 (the
  // first since the odometer started): a loss or a gap that relocalization
  // does not repair starts the next one from the held pose, whose relation
  // to the first is then unknown.
  int segment = 0;
  // This frame recognised a place kept from before the loss or gap and the
  // pose continues from there (segment: that place's); the pose jumped by
  // T_jump = T_before^-1 * T_origin_cam.
  bool relocalized = false;
  Pose T_jump = Pose::Identity();
  // This frame, a new keyframe, recognised a kept keyframe of its segment
  // that it had walked away from (loop_keyframe, seen from here as
  // T_loop: p_kept = T_loop * p_here): the segment's keyframes were
  // adjusted to agree with it, and the pose jumped by T_jump.
  bool loop_closed = false;
  std::uint64_t loop_keyframe = 0;
  Pose T_loop = Pose::Identity();
  // Keyframe method, a frame tracked: the keyframe it was measured from (its
  // number, from 1) and its pose there, T_origin_cam = T_origin_kf * T_kf_cam
  // (the first frame: the first keyframe). 0 when lost.
  std::uint64_t keyframe_id = 0;
  Pose T_kf_cam = Pose::Identity();
  // Its covariance (of an increment in the camera's own frame, as
  // `covariance`): what the frame adds to its keyframe's. Absent when
  // keyframe_id is 0 or the method does not estimate it.
  std::optional<Matrix6> covariance_kf_cam;
  // When the relocalization joined a segment begun after a loss to the one
  // recognised: that segment's number, and the transform its poses take
  // into `segment`'s frame (p_joined = T_join * p_as_reported).
  std::optional<int> joined_segment;
  Pose T_join = Pose::Identity();
  // 0 (no usable estimate) .. 1 (many well-agreeing points).
  double quality = 0.0;
  std::vector<FeatureView> feature_views;
  cv::Mat rectified_left;  // the image the features refer to (shared, do not modify)
};

// A frame's result before any work: its stamps and the held pose.
inline OdometryResult result_for(const StereoFrame& frame, const Pose& T_origin_cam) {
  OdometryResult result;
  result.index = frame.index;
  result.t_ns = frame.t_ns;
  result.T_origin_cam = T_origin_cam;
  return result;
}

// The poses of a run as the odometer finally holds them: each frame kept
// relative to the keyframe it was measured from, so that whatever moved the
// keyframe later (the window's adjustment, a loop closure, a joined segment)
// moves the frame too. A frame without a keyframe kept (lost and held, or
// its keyframe given way in the map) follows the frame before it by the
// motion reported between them, or the frame after it where only that one
// is of its segment: the frames of a segment begun after a loss go with
// the segment when it is joined, not with the held pose before it.
class Odometer;
class MappedPoses {
 public:
  void add(const OdometryResult& result);
  std::vector<Pose> poses(const Odometer& odometer) const;

 private:
  struct Frame {
    std::uint64_t keyframe;
    Pose T_kf_cam, reported;
    int segment;  // as reported at the time
  };
  std::vector<Frame> frames_;
};

class Odometer {
 public:
  virtual ~Odometer() = default;

  // Processes one stereo pair (raw images unless the calibration says they are
  // already rectified). Never throws on image content: degenerate input is
  // reported in the result and the pose is held. A frame marked
  // `discontinuity` starts a new segment from the held pose.
  virtual OdometryResult process(const StereoFrame& frame) = 0;

  // The same in two steps, for a caller that answers with the pose as soon
  // as it is measured (vodomd): `track` measures the frame and returns its
  // result as tracked; where the frame makes a keyframe, the keyframe's own
  // work (its new features, the window's adjustment, the place kept, a loop
  // looked for and closed) is left to `finish`, which does it and returns
  // the frame's result as `process` would have (its pose as adjusted, a
  // closure's jump), or nothing when no work was left. `process` is the
  // two in a row, and the odometer's state after them is the same either
  // way. Work left pending is done before the next frame or a reset of the
  // origin, without a result; a new start (start_from) drops it.
  virtual OdometryResult track(const StereoFrame& frame) { return process(frame); }
  virtual std::optional<OdometryResult> finish() { return std::nullopt; }
  // Whether `finish` has work left (the last frame tracked makes a keyframe).
  virtual bool work_pending() const { return false; }

  // The current pose becomes the new origin; tracking continues.
  virtual void reset_origin() = 0;

  // The next frame starts a new segment at this pose, as after a gap: what
  // the rig moved in between is not seen (vodomd resuming after a restart).
  virtual void start_from(const Pose& T_origin_cam) = 0;

  virtual const Pose& pose() const = 0;
  virtual const StereoCalibration& calibration() const = 0;
  // A kept keyframe (OdometryResult::keyframe_id) as the odometer holds it
  // now: its pose and the segment it belongs to (a segment joined to an
  // earlier one takes that one's number); none for a method without
  // keyframes, or one no longer kept.
  struct KeptKeyframe {
    Pose T_origin_kf = Pose::Identity();
    int segment = 0;
    // Of T_origin_kf (an increment in the keyframe's own frame, as
    // OdometryResult::covariance, the drift model's included) as the last
    // loop closure's pose graph holds it; none until a closure covers it.
    std::optional<Matrix6> covariance;
  };
  virtual std::optional<KeptKeyframe> kept_keyframe(std::uint64_t /*id*/) const { return std::nullopt; }
  // The map of kept keyframes: how many, its memory in bytes and how many
  // it keeps at most (0 for a method that keeps none).
  virtual std::size_t map_keyframes() const { return 0; }
  virtual std::size_t map_bytes() const { return 0; }
  virtual std::size_t map_capacity() const { return 0; }
};

}  // namespace vodom
