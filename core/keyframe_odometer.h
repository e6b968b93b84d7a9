// The keyframe method (the `default` profile; docs/architecture.md, "The
// keyframe method"): every frame is measured against a keyframe that is
// replaced only when the view has changed enough, by tracks checked both
// ways on shared pyramids, RANSAC and Gauss-Newton on stereo reprojection
// error, and a windowed bundle adjustment at every new keyframe.
#pragma once

#include <algorithm>
#include <cstdint>
#include <deque>
#include <unordered_map>
#include <utility>
#include <vector>

#include "core/bundle_adjustment.h"
#include "core/features.h"
#include "core/image.h"
#include "core/odometer.h"
#include "core/params.h"
#include "core/place.h"
#include "core/stereo_motion.h"

namespace vodom {

// The default profile's values are the defaults.
struct KeyframeParams {
  // Keyframe -> current frame, in each camera, from the predicted position;
  // each patch's own light where the light varies across the image by more
  // than 2.5 % (measured on rendered walks: 1.3-1.9 % in clean light, at a
  // flickering lamp and with visitors, from the patches' grain and the
  // round-off of their places; 4-11 % under a rolling shutter's bands).
  LkParams tracking{.max_level = 3, .window_px = 11, .max_iterations = 10, .epsilon_px = 0.01,
                    .max_error = std::nullopt, .light_variation = 0.025};
  // Refinement of a new keyframe's stereo matches after the disparity
  // search, so a level or two suffice.
  LkParams stereo{.max_level = 1, .window_px = 11, .max_iterations = 15, .epsilon_px = 0.02,
                  .max_error = std::nullopt};
  // Each frame is brought to its keyframe's brightness in each camera by the
  // ratio of the images' means (exposure, flicker: the same everywhere),
  // unless the gain of the keyframe's features themselves (the median ratio
  // of their patches, where the prediction puts them) differs from it by
  // more than this share: something in the view changed locally (a dark
  // coat or a lamp filling part of it), and theirs holds. None: the means.
  // The two differ by up to 6.8 % on `promenade` at 640x512 (the view
  // changes under the rig; the patches sit where the prediction puts them);
  // a band 10 % off the image's mean over a fifth of a static view already
  // left 140 of 665 inliers by the means.
  std::optional<double> local_light = 0.10;
  // The tracking window of a weak feature while the rig stands still
  // (KeyframeSelection::still_frames): its texture is soft blotches found at
  // a coarse pyramid level (GridParams::weak_level), with little gradient in
  // each pixel, so a larger window gathers more of them; where the rig
  // moves, the patch changes across it.
  int weak_window_px = 21;
  // Lucas-Kanade parameters `p` as weak features take them.
  LkParams weak(const LkParams& p) const {
    LkParams w = p;
    w.window_px = std::max(p.window_px, weak_window_px);
    return w;
  }
  GridParams grid;
  CheckParams checks;
  RobustParams robust;
  KeyframeSelection selection;
  WindowParams window;
  UncertaintyParams uncertainty;
  RelocalizationParams relocalization;
  LoopParams loop;
};

class KeyframeOdometer final : public Odometer {
 public:
  static constexpr int kClosurePatch = 9;  // side of a kept feature's patch, pixels

  KeyframeOdometer(StereoCalibration calibration, KeyframeParams params);

  OdometryResult process(const StereoFrame& frame) override;
  OdometryResult track(const StereoFrame& frame) override;
  std::optional<OdometryResult> finish() override;
  bool work_pending() const override { return pending_.has_value(); }
  void reset_origin() override;
  void start_from(const Pose& T_origin_cam) override;
  const Pose& pose() const override { return T_origin_cam_; }
  const StereoCalibration& calibration() const override { return calibration_; }
  const KeyframeParams& params() const { return params_; }
  std::optional<KeptKeyframe> kept_keyframe(std::uint64_t id) const override;
  // What the map of kept keyframes holds: how many, and their memory.
  std::size_t map_keyframes() const override { return map_.size(); }
  std::size_t map_bytes() const override;
  std::size_t map_capacity() const override;
  // The loop closures the map's pose graph holds.
  std::size_t map_closures() const { return closures_.size(); }

 private:
  struct Track {
    std::uint64_t landmark;  // the same scene point across keyframes
    StereoObservation ref;   // in the keyframe
    Eigen::Vector3d point;   // in the keyframe's camera frame
    StereoObservation last;  // where it was last seen
    double weight = 1.0;     // information of its measurements, relative to a clear corner's
    // Weak texture (GridPass::weak) is all that weighs less than a clear corner.
    bool weak() const { return weight < 1.0; }
  };
  // The reference: its rectified pyramids and features.
  struct Keyframe {
    Pyramid left, right;
    double brightness[2] = {0, 0};  // mean grey level of the valid pixels
    std::vector<Track> tracks;
    Pose T_origin_kf = Pose::Identity();
    std::size_t initial_tracks = 0;
    std::uint64_t id = 0;  // counted from 1 as keyframes are made
  };
  struct Sighting {
    std::uint64_t landmark;
    StereoObservation observation;  // where seen
    double weight;                  // as Track::weight
  };
  // The last keyframes with what they saw, for the windowed bundle adjustment.
  struct WindowEntry {
    Pose T_origin_kf;
    std::vector<Sighting> sightings;
    std::uint64_t id = 0;  // of its keyframe
  };
  // A keyframe kept in the map. Every one: its pose, the kept keyframe it
  // was measured from and the uncertainty of that step, and its place
  // descriptors (upright ORB at its features, rows) with their stereo
  // observations and points. The newest (RelocalizationParams::keyframes)
  // also: its tracks and rectified images, which tracking needs to confirm a
  // relocalization (its pyramids are built again when it is tried).
  struct MapKeyframe {
    std::uint64_t id = 0;
    std::uint64_t parent = 0;  // 0: none (the first, or made after a loss)
    int segment = 0;
    Keyframe kf;  // without pyramids; tracks only while it has its images
    cv::Mat left, right;
    Matrix6 covariance = Matrix6::Zero();       // of its pose from the origin
    Matrix6 step_covariance = Matrix6::Zero();  // of its pose relative to the parent
    // Of its pose from the origin as the last closure's pose graph holds it
    // (Odometer::KeptKeyframe::covariance); none until a closure covers it.
    std::optional<Matrix6> graph_covariance;
    Pose T_parent_kf = Pose::Identity();        // that pose, as measured
    // The step's own length and turn as first measured (the drift model's
    // share of its edge in a closure's graph); a merge (merge_place) folds
    // the merged step's share into step_covariance instead.
    double step_m = 0, step_rad = 0;
    // Measured from a kept keyframe other than the newest: its place was
    // recognised (a relocalization), as a closure recognises one.
    bool recognised = false;
    double travelled_m = 0, turned_rad = 0;
    double path_m = 0;  // walked since the start, along the parents
    std::int64_t t_ns = 0;
    cv::Mat descriptors;
    std::vector<Eigen::Vector3f> observations, points;  // per row of the descriptors
    // Per row too: the left image around the feature (kPatch x kPatch grey
    // levels, row by row), for a closure's refinement by tracking.
    cv::Mat patches;
    std::size_t bytes() const;
  };
  // A verified loop: the keyframe `to` measured from `from`.
  struct Closure {
    std::uint64_t from = 0, to = 0;
    Pose T_from_to = Pose::Identity();
    Matrix6 covariance = Matrix6::Zero();
  };
  // The frame measured against a keyframe: its tracked correspondences and the motion.
  struct Measurement {
    std::vector<StereoCorrespondence> correspondences;
    std::vector<std::size_t> track_of;  // the keyframe track of each correspondence
    RobustMotionEstimate motion;
  };
  // `still`: the rig stands still (weak features take their larger window).
  Measurement measure(const Keyframe& kf, Pyramid pyramids[2], const Pose& T_kf_predicted,
                      const Pose& T_kf_last, bool still = false) const;
  // The current frame recognised against the kept keyframes: when lost
  // (`T_origin_now` is the held pose), any of them; in a segment begun
  // after a loss (`T_origin_now` is this frame's pose in it), those of other
  // segments, and that segment is joined on success. The keyframe is then
  // the recognised one, `pyramids` are the current frame's brought to its
  // brightness and `m` the confirming measurement.
  bool relocalize(const cv::Mat rectified[2], const double brightness[2], bool rejoin, const Pose& T_origin_now,
                  double blind_s, Pyramid pyramids[2], double matched_brightness[2], Measurement& m);
  // The newly made keyframe kept in the map.
  void keep_keyframe();
  // The newest kept keyframe recognised against the earlier ones of its
  // segment that it has walked away from: on a verified match, the pose
  // graph over the segment's keyframes is solved and the poses follow.
  // Says the closure in `result`. In a segment begun after a loss and not
  // yet joined, also against the kept keyframes of the segments before
  // (those a relocalization can no longer confirm against, their images
  // given up, too): on a verified match that the blind walk can explain,
  // the segment is joined (join_segment) and it returns true.
  bool close_loop(OdometryResult& result);
  // The newest kept keyframe's segment moved whole into the segment of `e`,
  // which `motion` (the newest keyframe measured from e) places it against;
  // the measurement becomes an edge of the graph.
  void join_segment(const MapKeyframe& e, const RobustMotionEstimate& motion, OdometryResult& result);
  // The kept keyframes of segment `from` into segment `to`, their poses moved by T_to_from.
  void move_segment(int from, int to, const Pose& T_to_from);
  // The newest kept keyframe measured from the kept keyframe `e` by `motion`
  // (a closure or a join): its uncertainty and path become e's, carried.
  void take_recognised(const MapKeyframe& e, const RobustMotionEstimate& motion, MapKeyframe& newest);
  MapKeyframe* kept(std::uint64_t id);
  // What a closure's graph adds to an edge of the odometry's, beyond the
  // step's own covariance: the drift model's share of a step of this length
  // and turn, and the floors (LoopParams), on the diagonal.
  Matrix6 edge_noise(double step_m, double step_rad) const;
  // The kept keyframe at `index`, giving up its images, merged into the
  // map where it adds nothing (RelocalizationParams::merge_places): its
  // one child is measured from its parent instead, its closures reach its
  // child or its parent, and its id stays known (merged_). Says whether.
  bool merge_place(std::size_t index);
  // A keyframe leaving the newest (its images given up) keeps
  // RelocalizationParams::place_features of its place's rows.
  void trim_place(MapKeyframe& m) const;
  // A closure's motion T_e_cur (the newest keyframe in the kept keyframe
  // e's frame) refined by the method's own means: e's features tracked from
  // their kept patches into the newest keyframe's left image, from where
  // the motion puts them, and matched into its right image.
  // `tried`: how many of e's features it tried (those in view).
  RobustMotionEstimate refine_closure(const MapKeyframe& e, const Pose& T_e_cur, int& tried) const;
  // Of the keyframe's tracks that the measured pose puts in view (in both
  // images of this size) near the scale they were kept at, the share `m`
  // holds as inliers (RelocalizationParams::tracked_share); 0 if none.
  double share_held(const Keyframe& kf, const Measurement& m, cv::Size size) const;

  // The current frame becomes the keyframe at T_origin_cam_, keeping the
  // landmarks `seen` in this frame and adding grid detections in the empty
  // cells; `connected` says whether it was measured from the keyframe
  // before (the map's edge from it). `fresh` (a relocalized frame's): it
  // keeps none of them (they still measure the two cameras' gain), and its
  // window begins with it.
  void make_keyframe(Pyramid left, Pyramid right, const double brightness[2],
                     const std::vector<Sighting>& seen, bool connected, bool fresh = false);
  // The bundle adjustment of the window, computed (adjust_window, which
  // changes nothing) and then taken: the window's keyframes and the current
  // keyframe's points are refined, and the current pose moves with the
  // newest keyframe.
  struct WindowAdjustment {
    BundleProblem problem;
    std::unordered_map<std::uint64_t, int> index;  // landmark -> point
    BundleReport report;
  };
  WindowAdjustment adjust_window() const;
  void apply_adjustment(const WindowAdjustment& adjustment);
  // Forgets the keyframe and the window: the next frame starts a new one.
  void forget_reference();
  double grid_coverage(const std::vector<Track>& tracks, cv::Size size) const;

  // Rectification maps, valid masks and the working buffers for images of `size`.
  void ensure_maps(cv::Size size);
  int image_margin() const;  // of the rectified images, on every side
  // The pyramids serve the temporal and the stereo step: as deep as either
  // needs, with a border for the wider of their windows.
  LkParams pyramid_params() const;

  StereoCalibration calibration_;
  KeyframeParams params_;
  RectifiedRig rig_;
  RectificationMaps maps_;
  cv::Mat valid_left_, valid_right_;  // rectified pixels that see the scene, less a border
  Keyframe keyframe_;
  Pyramid spare_[2];    // buffers for the next frame's pyramids
  // A tracked frame that makes a keyframe, its keyframe work not yet done
  // (track, finish).
  struct PendingKeyframe {
    Pyramid left, right;
    double brightness[2] = {0, 0};
    std::vector<Sighting> seen;
    bool relocalized = false;
    Pose T_before = Pose::Identity();  // the pose before the frame
    OdometryResult result;             // as measured, before fill_result
  };
  std::optional<PendingKeyframe> pending_;
  // The result's pose, uncertainty and reference as the odometer holds them now.
  void fill_result(OdometryResult& r) const;
  // A relocalized frame's jump and join, as the pose now stands.
  void report_relocalized(OdometryResult& r, const Pose& T_before) const;
  ImagePool pools_[2];  // rectified images, left and right
  bool have_keyframe_ = false;
  bool started_ = false;
  Pose T_origin_cam_ = Pose::Identity();
  Pose T_kf_last_ = Pose::Identity();   // the last good estimate
  Pose T_last_cur_ = Pose::Identity();  // constant-velocity prediction of the next step
  // Covariances of the keyframe's and the current pose (right increments,
  // OdometryResult::covariance), and of the last keyframe-to-frame motion.
  Matrix6 covariance_kf_ = Matrix6::Zero(), covariance_cam_ = Matrix6::Zero(), covariance_step_ = Matrix6::Zero();
  // The path since the origin, up to the keyframe and up to the current frame.
  double travelled_kf_m_ = 0, travelled_m_ = 0, turned_kf_rad_ = 0, turned_rad_ = 0;
  Matrix6 reported_covariance() const;
  // What the rig can have done between the last frame tracked and
  // `until_ns`: moved and turned anywhere within RelocalizationParams' reach
  // (max_speed_mps, max_turn_dps times the time, a turn at most half a
  // revolution), as a uniform spread over that reach along each axis.
  Matrix6 blind_covariance(std::int64_t until_ns) const;
  std::uint64_t frames_ = 0;            // seeds the RANSAC sampling
  std::uint64_t next_landmark_ = 0;
  double noise_sigma_ = 0.0;    // of the last keyframe's left image, grey levels
  double cells_covered_ = 0.0;  // share of the grid's cells holding a feature of the last keyframe
  // The rows of the newest keyframes' fresh clear stereo matches (the
  // newest kRowSamples, a ring) and how they agree (core/rows.h).
  static constexpr std::size_t kRowSamples = 2000;
  std::vector<RowSample> row_samples_;
  std::size_t row_next_ = 0;
  bool rows_sampled_ = false;  // samples added since the last fit
  std::optional<RowAgreement> rows_;
  void add_row_sample(const RowSample& sample);
  std::deque<WindowEntry> window_;
  // Relocalization: the kept keyframes (oldest first), the keyframes made,
  // the current segment and the next one's number, whether the odometer is
  // looking for a kept place (lost, or in a segment begun after a loss), the
  // last well-tracked frame's time and the pose the current segment began at.
  std::deque<MapKeyframe> map_;
  std::uint64_t keyframes_made_ = 0;
  bool keep_pending_ = false;       // the keyframe is kept once a frame is tracked against it
  std::vector<Track> made_tracks_;  // its tracks as made
  std::uint64_t made_parent_ = 0;   // the keyframe it was measured from, if connected
  Matrix6 made_step_covariance_ = Matrix6::Zero();
  std::vector<Closure> closures_;
  // A keyframe merged into the map (merge_place): where it is from the
  // kept keyframe of its place, `into` (as the map held the two), and
  // the uncertainty of that step, so the snapshots and frames measured
  // from it follow the map still (the newest map_keyframes, by id).
  struct Merged {
    std::uint64_t id = 0, into = 0;
    Pose T_into_id = Pose::Identity();
    Matrix6 step_covariance = Matrix6::Zero();
  };
  std::deque<Merged> merged_;
  std::uint64_t last_closure_ = 0;  // the keyframe that closed the last loop
  int segment_ = 0, next_segment_ = 1;
  bool seeking_ = false, new_segment_pending_ = false;
  int still_frames_ = 0;  // frames in a row whose step was within the noise (KeyframeSelection::still_sigmas)
  std::int64_t frame_t_ns_ = 0, last_tracked_ns_ = 0, lost_at_ns_ = 0, segment_start_ns_ = 0;
  Pose T_held_ = Pose::Identity();  // the pose when the odometer was last lost
  std::uint64_t attempts_ = 0, join_attempts_ = 0;
  int held_segment_ = 0;  // the segment the last loss left
  // A join one keyframe verified, waiting for another to agree (close_loop).
  std::optional<Pose> proposed_join_;
  int proposed_join_age_ = 0;
  // The join the last relocalization made, if it joined a segment.
  std::optional<int> joined_from_;
  Pose T_joined_ = Pose::Identity();
  // A loss or a gap: the held pose is kept, and relocalization sought.
  void start_seeking();
};

}  // namespace vodom
