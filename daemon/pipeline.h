// The daemon's data path: one capture thread reading the source, one
// odometry worker, and the small synchronised "latest pose" slot the server
// reads. The worker never waits on a client; readers copy the slot and go.
#pragma once

#include <array>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "core/calibration.h"
#include "core/odometer.h"
#include "core/profile.h"
#include "daemon/history.h"
#include "daemon/journal.h"
#include "drivers/frame_source.h"

namespace vodom {

// The state a client sees (docs/api.md): the odometer's, or no_camera when
// no frame has come, a camera is missing, or frames stopped.
enum class PublicState { initializing, tracking, lost, no_camera };
const char* to_string(PublicState state);

// The last result of the odometer, as the worker published it.
struct Latest {
  bool has_frame = false;
  std::int64_t frame = -1;
  std::int64_t t_source_ns = 0;     // the source's own stamp
  std::int64_t t_monotonic_ns = 0;  // CLOCK_MONOTONIC at capture
  std::int64_t t_wall_ns = 0;       // CLOCK_REALTIME at capture
  TrackingState tracking = TrackingState::initializing;  // the odometer's own state
  std::int64_t epoch = 0;
  Pose T_origin_cam = Pose::Identity();
  Pose T_scanner = Pose::Identity();
  // Of T_scanner, on the origin frame's axes (covariance_on_fixed_axes);
  // absent for a method that gives none.
  std::optional<Matrix6> covariance;
  // The correction the pose is under (`correct`): T_scanner = T_correction *
  // the odometer's estimate; identity: none.
  Pose T_correction = Pose::Identity();
  int features = 0, tracked = 0, inliers = 0;
  double quality = 0;
  // The odometer's segment (OdometryResult::segment: 0 is the first since
  // vodomd started), and its relocalizations and loop closures so far, each
  // with the newest one's frame and jump.
  int segment = 0;
  struct Jumps {
    std::int64_t count = 0, frame = -1;
    double mm = 0, deg = 0;
    // These after frame `at`, whose pose jumped by T_jump if `jumped`;
    // `again` for the same frame's result once its keyframe work is done
    // (a jump already counted at `at` is not counted twice, only revised).
    Jumps after(bool jumped, std::int64_t at, const Pose& T_jump, bool again = false) const;
  };
  Jumps relocalized, loop_closed;
  // The keyframe the pose was measured from and the pose relative to it,
  // before the correction (OdometryResult::keyframe_id, T_kf_cam; 0: none).
  std::uint64_t keyframe = 0;
  Pose T_kf_cam = Pose::Identity();
  std::optional<Matrix6> covariance_kf_cam;  // OdometryResult's
  double latency_ms = 0;  // capture to result
  // The frame's pose as its keyframe work leaves it: false while that work
  // (Odometer::finish) is still to republish the frame, its pose adjusted.
  bool settled = true;
  std::vector<FeatureView> feature_views;
  cv::Mat image;  // rectified left
};

// Frames per second from the times frames came: the reciprocal of a running
// mean of their intervals (the last ten or so weigh most). A running mean of
// the rates themselves reads high wherever frames come unevenly: a worker
// taking two queued frames 1 ms apart adds 1 000 fps to it.
class FrameRate {
 public:
  void add(std::int64_t t_ns);
  double fps() const { return mean_interval_s_ > 0 ? 1 / mean_interval_s_ : 0; }
  std::int64_t last_ns() const { return last_ns_; }  // 0: no frame yet

 private:
  std::int64_t last_ns_ = 0;
  double mean_interval_s_ = 0;
};

struct PipelineStats {
  double capture_fps = 0, pipeline_fps = 0;  // FrameRate's, when asked
  std::int64_t frames_captured = 0, frames_processed = 0, frames_dropped = 0;
  double last_frame_age_s = -1;  // -1: no frame yet
  double skew_ms = 0;
  double latency_p50_ms = 0, latency_p99_ms = 0;
  bool source_ended = false;
  bool cameras_ok = true;             // a live source with every camera delivering (always true for replays)
  std::vector<CameraStatus> cameras;  // live sources only
  // The odometer's map of kept keyframes (Odometer::map_keyframes, ...).
  std::size_t map_keyframes = 0, map_capacity = 0;
  double map_mb = 0;
  // How the cameras' rows agree (core/rows.h): the newest measure (absent
  // until the odometer has one) and the judgement of it.
  RowsJudgement rows;
};

// What every request is answered from (pose, snapshot, watch, health): the
// last result, the pipeline's accounts and the public state, computed once.
struct PoseReport {
  Latest latest;
  PipelineStats stats;
  PublicState state = PublicState::no_camera;
  std::string reason;  // why the state is not tracking, for people; empty while tracking
};

// The public state of a result under these accounts: no_camera when no frame
// has come, a camera is missing, or no frame came for `stall_timeout_s`
// (unless the source has ended); else the odometer's state.
PublicState public_state(const Latest& latest, const PipelineStats& stats, double stall_timeout_s,
                         std::string* reason = nullptr);

struct PipelineOptions {
  bool loop = false;
  bool realtime = false;
  bool live = false;            // a camera: drop the oldest frame when the worker lags
  double stall_timeout_s = 5;   // no frame this long: no_camera
  double history_s = 600;       // poses kept for `pose` at a time and for snapshots at rest
  // Where the first frame starts (in the epoch given to the pipeline): a
  // restart resuming the held pose; identity otherwise.
  std::optional<Pose> start_pose;
};

class Pipeline {
 public:
  Pipeline(std::unique_ptr<FrameSource> source, const Profile& profile, StereoAlignment alignment,
           PipelineOptions options, std::int64_t first_epoch);
  ~Pipeline();

  void start();
  void stop();

  Latest latest() const;
  PipelineStats stats() const;
  // The latest result with the accounts and its public state.
  PoseReport report() const;
  // The current pose becomes the origin; returns the new epoch. Blocks at
  // most one frame's processing: call it off the network thread.
  std::int64_t reset();
  // From now on every pose is T_correction * the odometer's estimate
  // (scanner poses; `correct` of snapshot `seq`), in `epoch` only, and
  // unless a newer snapshot's correction holds already; the latest pose
  // follows at once.
  enum class Correction { applied, epoch_moved, newer_holds };
  Correction set_correction(std::int64_t epoch, std::int64_t seq, const Pose& T_correction);
  // Stored snapshot `s` follows its keyframe from now on (never waiting for
  // the odometer): when a loop
  // closure or a joined segment moves that keyframe by more than
  // kRevisionMm or kRevisionDeg, the snapshot's new pose waits in
  // take_revisions(). Until a reset, and while the map keeps the keyframe.
  void follow(const Snapshot& s);
  std::vector<Revision> take_revisions();
  static constexpr double kRevisionMm = 0.05, kRevisionDeg = 0.001;
  std::string source_description() const { return description_; }
  // Seconds since each thread last showed it is alive and moving.
  double capture_idle_s() const;
  double worker_idle_s() const;
  std::vector<std::string> recent_errors() const;
  // The pose at a time on one of the three clocks, from the history.
  std::variant<InterpolatedPose, HistoryMiss> pose_at(TimeBase base, std::int64_t t_ns) const;
  // The samples captured within `span_ns` of the newest one (CLOCK_MONOTONIC), oldest first.
  std::vector<PoseSample> newest(std::int64_t span_ns) const;
  // The path of an epoch seen from above (the origin frame's x and z), a
  // point each 2 cm at most, the newest 20 000: for the status page.
  std::vector<std::array<double, 2>> track(std::int64_t epoch) const;

 private:
  struct Captured {
    StereoFrame frame;
    std::int64_t t_monotonic_ns, t_wall_ns;
  };
  void capture_loop();
  void worker_loop();
  struct MapFigures {
    std::size_t keyframes = 0, capacity = 0;
    double mb = 0;
  };
  // A frame's result out to `latest`, the history and the statistics;
  // `again` for the same frame's result once its keyframe work is done.
  void publish(OdometryResult result, const Captured& c, std::int64_t epoch, const MapFigures& map, bool again,
               bool settled);
  // Under stats_mutex_: a frame first out counted, with its latency.
  void count_processed(const Captured& c, std::int64_t done);
  void note_error(const std::string& message);
  // After each result: when it moved kept keyframes, the snapshots on them
  // move too, and those stored since such a move are checked against it.
  // Under odometer_mutex_.
  void revise_followed(const OdometryResult& result, std::int64_t epoch);

  std::unique_ptr<FrameSource> source_;
  std::string description_;
  StereoAlignment alignment_;
  PipelineOptions options_;
  std::unique_ptr<Odometer> odometer_;
  std::mutex odometer_mutex_;  // track() and finish() vs reset() and the revisions' lookups

  mutable std::mutex slot_mutex_;
  Latest latest_;
  // Under slot_mutex_: the correction as it acts on T_origin_cam, and the
  // snapshot it came from.
  Pose correction_cam_ = Pose::Identity();
  std::int64_t correction_seq_ = 0;
  std::int64_t epoch_;
  mutable std::mutex history_mutex_;
  PoseHistory history_;
  struct TrackPoint {
    std::int64_t epoch;
    double x, z;
  };
  std::deque<TrackPoint> track_;  // under history_mutex_

  // Snapshots following their keyframe, and revisions not yet taken.
  struct Followed {
    std::int64_t seq, epoch;
    std::uint64_t keyframe;
    Pose T_kf_cam, T_correction_cam;  // T_origin_cam = T_correction_cam * keyframe pose * T_kf_cam
    Pose T_origin_cam;                // as last stored
    int segment;
    bool check;  // stored after a closure that may have moved it
    std::optional<Matrix6> covariance_kf_cam;
  };
  // A covariance of T_origin_cam (an increment in the camera's own frame) as
  // that of the scanner pose T_scanner, on the origin frame's axes.
  Matrix6 scanner_covariance(const Pose& T_scanner, const Matrix6& own) const;
  // Queues f's revision if its keyframe, of `segment`, moved; false when
  // the keyframe is no longer kept. Under odometer_mutex_ and followed_mutex_.
  bool revise(Followed& f, int segment, const char* reason, std::int64_t frame);
  std::mutex followed_mutex_;
  std::vector<Followed> followed_;
  std::vector<Revision> revisions_;
  // The newest frame that moved kept keyframes, and whether a snapshot
  // stored since waits to be checked against it.
  std::int64_t moved_at_ = -1, moved_epoch_ = -1;
  int moved_segment_ = 0;
  const char* moved_reason_ = "";
  bool to_check_ = false;

  std::mutex queue_mutex_;
  std::condition_variable queue_cv_;
  std::deque<Captured> queue_;
  static constexpr std::size_t kQueueCapacity = 2;

  mutable std::mutex stats_mutex_;
  PipelineStats stats_;
  std::vector<double> latencies_ms_;  // ring of recent values
  std::size_t latency_next_ = 0;
  std::deque<std::string> errors_;
  FrameRate captured_, processed_;

  std::atomic<std::int64_t> capture_heartbeat_ns_{0}, worker_heartbeat_ns_{0};
  std::atomic<bool> running_{false};
  std::atomic<bool> capture_done_{false};
  std::thread capture_thread_, worker_thread_;
};

std::int64_t monotonic_ns();
std::int64_t wall_ns();

}  // namespace vodom
