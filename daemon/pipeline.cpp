// Capture and odometry threads of vodomd.
#include "daemon/pipeline.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <ctime>
#include <iomanip>
#include <sstream>
#include <utility>

#include "core/metrics.h"
#include "daemon/log.h"
#include "daemon/report.h"

namespace vodom {

Latest::Jumps Latest::Jumps::after(bool jumped, std::int64_t at, const Pose& T_jump, bool again) const {
  if (!jumped) return *this;
  const bool counted = again && count > 0 && frame == at;
  return {counted ? count : count + 1, at, 1e3 * T_jump.translation().norm(), rotation_angle_deg(T_jump.linear())};
}

std::int64_t monotonic_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

std::int64_t wall_ns() {
  timespec ts{};
  clock_gettime(CLOCK_REALTIME, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

void FrameRate::add(std::int64_t t_ns) {
  if (last_ns_ > 0 && t_ns > last_ns_) {
    const double interval = 1e-9 * static_cast<double>(t_ns - last_ns_);
    mean_interval_s_ = mean_interval_s_ == 0 ? interval : 0.9 * mean_interval_s_ + 0.1 * interval;
  }
  last_ns_ = t_ns;
}

const char* to_string(PublicState state) {
  switch (state) {
    case PublicState::initializing:
      return "initializing";
    case PublicState::tracking:
      return "tracking";
    case PublicState::lost:
      return "lost";
    case PublicState::no_camera:
      return "no_camera";
  }
  return "unknown";
}

PublicState public_state(const Latest& l, const PipelineStats& st, double stall_timeout_s, std::string* reason) {
  std::string why;
  PublicState state = PublicState::no_camera;
  if (!st.cameras_ok) {
    why = "no camera:";
    for (const CameraStatus& c : st.cameras) {
      if (c.state == CameraState::streaming) continue;
      why += " the " + c.name + " camera is " + to_string(c.state);
      if (!c.last_error.empty()) why += " (" + c.last_error + ")";
      why += ";";
    }
    if (why.back() == ';') why.pop_back();
  } else if (st.last_frame_age_s > stall_timeout_s && !st.source_ended) {
    std::ostringstream text;
    text << "no camera: no frame for " << std::fixed << std::setprecision(1) << st.last_frame_age_s << " s";
    why = text.str();
  } else if (!l.has_frame) {
    why = "no camera: no frame has been processed yet";
  } else if (l.tracking == TrackingState::tracking) {
    state = PublicState::tracking;
  } else if (l.tracking == TrackingState::lost) {
    state = PublicState::lost;
    why = "the odometer has lost the scene";
  } else {
    state = PublicState::initializing;
    why = "the odometer is starting";
  }
  if (reason) *reason = why;
  return state;
}

Pipeline::Pipeline(std::unique_ptr<FrameSource> source, const Profile& profile, StereoAlignment alignment,
                   PipelineOptions options, std::int64_t first_epoch)
    : source_(std::move(source)),
      description_(source_->describe()),
      alignment_(alignment),
      options_(options),
      odometer_(make_odometer(source_->calibration(), profile)),
      epoch_(first_epoch),
      history_(options.history_s) {
  latest_.epoch = epoch_;
  if (options_.start_pose) {
    odometer_->start_from(*options_.start_pose);
    latest_.T_origin_cam = *options_.start_pose;
  }
  latest_.T_scanner = alignment_.T_scanner_odometer * latest_.T_origin_cam * alignment_.T_odometer_scanner;
  latencies_ms_.reserve(256);
}

Pipeline::~Pipeline() { stop(); }

void Pipeline::start() {
  if (running_.exchange(true)) return;
  capture_heartbeat_ns_ = worker_heartbeat_ns_ = monotonic_ns();
  capture_thread_ = std::thread([this] { capture_loop(); });
  worker_thread_ = std::thread([this] { worker_loop(); });
}

void Pipeline::stop() {
  if (!running_.exchange(false)) return;
  queue_cv_.notify_all();
  if (worker_thread_.joinable()) worker_thread_.join();
  // A capture blocked inside the source (a hung device) cannot be
  // interrupted from here; after a grace period the process exits around it.
  for (int i = 0; i < 200 && !capture_done_; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  if (capture_thread_.joinable()) {
    if (capture_done_) {
      capture_thread_.join();
    } else {
      log::warning("the capture thread is blocked in the source; leaving it behind");
      capture_thread_.detach();
    }
  }
}

void Pipeline::note_error(const std::string& message) {
  log::warning(message);
  std::lock_guard lock(stats_mutex_);
  errors_.push_back(message);
  while (errors_.size() > 20) errors_.pop_front();
}

void Pipeline::capture_loop() {
  std::int64_t pace_source0 = 0, pace_clock0 = 0;
  bool pacing = false;
  while (running_) {
    capture_heartbeat_ns_ = monotonic_ns();
    std::optional<StereoFrame> frame;
    try {
      frame = source_->next();
    } catch (const std::exception& e) {
      note_error(std::string("source: ") + e.what());
      frame.reset();
    }
    for (const std::string& w : source_->take_warnings()) note_error("source: " + w);
    if (source_->live()) {
      // The camera accounts, copied here: only this thread touches the source.
      const bool ok = source_->cameras_ok();
      std::vector<CameraStatus> cameras = source_->camera_status();
      std::lock_guard lock(stats_mutex_);
      stats_.cameras_ok = ok;
      stats_.cameras = std::move(cameras);
    }
    if (!frame && source_->live()) continue;  // no frame now (a camera is missing); next() has waited
    if (!frame) {
      if (options_.loop && source_->rewind()) {
        pacing = false;
        continue;
      }
      {
        std::lock_guard lock(stats_mutex_);
        stats_.source_ended = true;
      }
      // Alive, with nothing more to read.
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      continue;
    }
    if (options_.realtime) {
      if (!pacing) {
        pace_source0 = frame->t_ns;
        pace_clock0 = monotonic_ns();
        pacing = true;
      }
      const std::int64_t due = pace_clock0 + (frame->t_ns - pace_source0);
      while (running_ && monotonic_ns() < due) {
        capture_heartbeat_ns_ = monotonic_ns();
        std::this_thread::sleep_for(
            std::chrono::nanoseconds(std::min<std::int64_t>(due - monotonic_ns(), 50'000'000)));
      }
    }
    Captured c{std::move(*frame), monotonic_ns(), wall_ns()};
    {
      std::lock_guard lock(stats_mutex_);
      ++stats_.frames_captured;
      stats_.skew_ms = 1e-6 * static_cast<double>(c.frame.t_ns_right - c.frame.t_ns);
      captured_.add(c.t_monotonic_ns);
    }
    std::unique_lock lock(queue_mutex_);
    if (options_.live) {
      while (queue_.size() >= kQueueCapacity) {
        queue_.pop_front();
        std::lock_guard s(stats_mutex_);
        ++stats_.frames_dropped;
      }
    } else {
      while (running_ && queue_.size() >= kQueueCapacity) {
        queue_cv_.wait_for(lock, std::chrono::milliseconds(100));
        capture_heartbeat_ns_ = monotonic_ns();
      }
    }
    queue_.push_back(std::move(c));
    lock.unlock();
    queue_cv_.notify_all();
  }
  capture_done_ = true;
}

void Pipeline::worker_loop() {
  while (running_) {
    worker_heartbeat_ns_ = monotonic_ns();
    std::optional<Captured> c;
    {
      std::unique_lock lock(queue_mutex_);
      queue_cv_.wait_for(lock, std::chrono::milliseconds(100),
                         [this] { return !queue_.empty() || !running_; });
      if (!queue_.empty()) {
        c = std::move(queue_.front());
        queue_.pop_front();
      }
    }
    queue_cv_.notify_all();
    if (!c) continue;
    // The frame's pose goes out as soon as it is tracked; where it makes a
    // keyframe, the keyframe's work follows (Odometer::track, finish) and
    // the frame is published again as that leaves it (its pose adjusted, a
    // loop closed). The next frame waits for that work, not this one's pose.
    // Whether there was a result to publish.
    auto step = [&](bool again) {
      std::optional<OdometryResult> result;
      std::int64_t epoch = 0;
      MapFigures map;
      bool pending = false;
      {
        std::lock_guard lock(odometer_mutex_);
        try {
          result = again ? odometer_->finish() : std::optional<OdometryResult>(odometer_->track(c->frame));
        } catch (const std::exception& e) {
          note_error(std::string("odometer: ") + e.what());
          return false;
        }
        if (!result) return false;
        epoch = epoch_;
        pending = !again && odometer_->work_pending();
        revise_followed(*result, epoch);
        map = {odometer_->map_keyframes(), odometer_->map_capacity(),
               static_cast<double>(odometer_->map_bytes()) / (1024.0 * 1024.0)};
      }
      publish(std::move(*result), *c, epoch, map, again, !pending);
      return true;
    };
    if (step(false)) step(true);
  }
}

void Pipeline::publish(OdometryResult result, const Captured& c, std::int64_t epoch, const MapFigures& map,
                       bool again, bool settled) {
  const std::int64_t done = monotonic_ns();
  // The correction is read and the result published under one lock, so
  // that a `correct` between the two cannot be undone by this frame.
  std::unique_lock slot(slot_mutex_);
  const Pose correction = correction_cam_;
  Latest l;
  l.has_frame = true;
  l.frame = result.index;
  l.t_source_ns = result.t_ns;
  l.t_monotonic_ns = c.t_monotonic_ns;
  l.t_wall_ns = c.t_wall_ns;
  l.tracking = result.state;
  l.epoch = epoch;
  l.T_origin_cam = correction * result.T_origin_cam;
  l.T_scanner = alignment_.T_scanner_odometer * l.T_origin_cam * alignment_.T_odometer_scanner;
  l.T_correction = alignment_.T_scanner_odometer * correction * alignment_.T_odometer_scanner;
  if (result.covariance) l.covariance = scanner_covariance(l.T_scanner, *result.covariance);
  l.segment = result.segment;
  l.relocalized = latest_.relocalized.after(result.relocalized, result.index, result.T_jump, again);
  l.loop_closed = latest_.loop_closed.after(result.loop_closed, result.index, result.T_jump, again);
  l.keyframe = result.keyframe_id;
  l.T_kf_cam = result.T_kf_cam;
  l.covariance_kf_cam = result.covariance_kf_cam;
  l.features = result.features;
  l.tracked = result.tracked;
  l.inliers = result.inliers;
  l.quality = result.quality;
  // Camera to pose: when the frame's pose was first out.
  l.latency_ms = again && latest_.frame == result.index ? latest_.latency_ms
                                                         : 1e-6 * static_cast<double>(done - c.t_monotonic_ns);
  l.settled = settled;
  l.feature_views = std::move(result.feature_views);
  l.image = result.rectified_left;
  const PoseSample sample{l.frame,
                          l.t_source_ns,
                          l.t_monotonic_ns,
                          l.t_wall_ns,
                          l.tracking,
                          result.segment_start || result.relocalized || result.loop_closed,
                          l.segment,
                          l.epoch,
                          l.T_origin_cam,
                          l.T_scanner,
                          l.covariance,
                          l.T_correction,
                          l.keyframe,
                          l.T_kf_cam,
                          l.covariance_kf_cam};
  // A result computed before a reset must not overwrite the reset pose.
  if (l.epoch >= latest_.epoch) latest_ = std::move(l);
  slot.unlock();
  {
    std::lock_guard lock(history_mutex_);
    if (again) {
      history_.replace_newest(sample);
    } else {
      history_.add(sample);
    }
    const Eigen::Vector3d p = sample.T_origin_cam.translation();
    if (sample.tracking == TrackingState::tracking &&
        (track_.empty() || track_.back().epoch != sample.epoch ||
         std::hypot(p.x() - track_.back().x, p.z() - track_.back().z) > 0.02)) {
      track_.push_back({sample.epoch, p.x(), p.z()});
      if (track_.size() > 20000) track_.pop_front();
    }
  }
  std::unique_lock lock(stats_mutex_);
  stats_.map_keyframes = map.keyframes;
  stats_.map_capacity = map.capacity;
  stats_.map_mb = map.mb;
  // Where the rows' judgement changed, it is said once, after the lock.
  const bool rows_changed = result.rows && stats_.rows.take(*result.rows);
  const bool rows_disagree_now = stats_.rows.disagree;
  if (!again) count_processed(c, done);
  lock.unlock();
  if (rows_changed && rows_disagree_now) log::warning(rows_problem(*result.rows));
  if (rows_changed && !rows_disagree_now) log::info(describe_rows(*result.rows) + ": within the calibration's again");
}

void Pipeline::count_processed(const Captured& c, std::int64_t done) {
  // A frame is counted, and its latency taken, when first out.
  ++stats_.frames_processed;
  processed_.add(done);
  const double latency = 1e-6 * static_cast<double>(done - c.t_monotonic_ns);
  if (latencies_ms_.size() < 256) {
    latencies_ms_.push_back(latency);
  } else {
    latencies_ms_[latency_next_] = latency;
    latency_next_ = (latency_next_ + 1) % latencies_ms_.size();
  }
}

Latest Pipeline::latest() const {
  std::lock_guard lock(slot_mutex_);
  return latest_;
}

PipelineStats Pipeline::stats() const {
  std::lock_guard lock(stats_mutex_);
  PipelineStats s = stats_;
  s.capture_fps = captured_.fps();
  s.pipeline_fps = processed_.fps();
  if (captured_.last_ns() > 0)
    s.last_frame_age_s = 1e-9 * static_cast<double>(monotonic_ns() - captured_.last_ns());
  s.latency_p50_ms = percentile(latencies_ms_, 0.50);
  s.latency_p99_ms = percentile(latencies_ms_, 0.99);
  return s;
}

PoseReport Pipeline::report() const {
  PoseReport r;
  r.latest = latest();
  r.stats = stats();
  r.state = public_state(r.latest, r.stats, options_.stall_timeout_s, &r.reason);
  return r;
}

void Pipeline::follow(const Snapshot& s) {
  if (s.keyframe == 0 || !s.T_kf_cam) return;
  const Pose A = alignment_.T_scanner_odometer, B = alignment_.T_odometer_scanner;
  const Pose C = s.T_correction ? B * *s.T_correction * A : Pose::Identity();
  std::lock_guard lock(followed_mutex_);
  // A closure since the snapshot's frame (while it was being stored), or on
  // that frame itself (a snapshot can take a frame's pose as tracked, before
  // its keyframe work closes a loop): the worker checks it on its next frame
  // (one that did not move records no revision).
  const bool check = moved_at_ >= s.frame && s.epoch == moved_epoch_;
  followed_.push_back({s.seq, s.epoch, s.keyframe, *s.T_kf_cam, C, s.T_origin_cam, s.segment, check, s.covariance_kf_cam});
  to_check_ = to_check_ || check;
}

Matrix6 Pipeline::scanner_covariance(const Pose& T_scanner, const Matrix6& own) const {
  // T_scanner = A T B = (A T_estimate B) exp(adjoint(B^-1) xi).
  return covariance_on_fixed_axes(T_scanner, covariance_carried(alignment_.T_odometer_scanner, own));
}

bool Pipeline::revise(Followed& f, int segment, const char* reason, std::int64_t frame) {
  const auto kf = odometer_->kept_keyframe(f.keyframe);
  // Its keyframe no longer kept: it stays as last revised.
  if (!kf) return false;
  if (kf->segment != segment) return true;  // not moved by this
  const Pose T = f.T_correction_cam * kf->T_origin_kf * f.T_kf_cam;
  const Pose step = f.T_origin_cam.inverse(Eigen::Isometry) * T;
  if (1e3 * step.translation().norm() > kRevisionMm || rotation_angle_deg(step.linear()) > kRevisionDeg ||
      kf->segment != f.segment) {
    f.T_origin_cam = T;
    f.segment = kf->segment;
    const Pose T_scanner = alignment_.T_scanner_odometer * T * alignment_.T_odometer_scanner;
    // The keyframe's uncertainty as the closure's graph now holds it,
    // carried to the snapshot, and what the snapshot's own frame added to
    // it; a keyframe no closure has covered keeps the covariance as taken.
    std::optional<Matrix6> covariance;
    if (f.covariance_kf_cam && kf->covariance) {
      covariance = scanner_covariance(T_scanner, covariance_carried(f.T_kf_cam, *kf->covariance) + *f.covariance_kf_cam);
    }
    revisions_.push_back({f.seq, T, T_scanner, f.segment, reason, frame, covariance});
  }
  return true;
}

std::vector<Revision> Pipeline::take_revisions() {
  std::lock_guard lock(followed_mutex_);
  return std::exchange(revisions_, {});
}

void Pipeline::revise_followed(const OdometryResult& result, std::int64_t epoch) {
  const bool moved = result.loop_closed || result.joined_segment;
  std::lock_guard lock(followed_mutex_);
  if (!moved && !to_check_) return;
  if (moved) {
    // A closure moves the keyframes of its segment; a join those of the
    // segment joined, now of this one.
    moved_reason_ = result.loop_closed ? "loop_closed" : "relocalized";
    moved_at_ = result.index;
    moved_segment_ = result.segment;
    moved_epoch_ = epoch;
  }
  std::vector<Followed> still;
  for (Followed& f : followed_) {
    const bool now = moved || f.check;
    f.check = false;
    // Of an earlier origin: it stays as it is.
    if (f.epoch != epoch) continue;
    if (!now || revise(f, moved_segment_, moved_reason_, moved_at_)) still.push_back(f);
  }
  followed_ = std::move(still);
  to_check_ = false;
}

std::int64_t Pipeline::reset() {
  std::lock_guard lock(odometer_mutex_);
  odometer_->reset_origin();
  {
    // The snapshots of the old origin stay as they are.
    std::lock_guard followed(followed_mutex_);
    followed_.clear();
  }
  std::lock_guard slot(slot_mutex_);
  correction_cam_ = Pose::Identity();
  correction_seq_ = 0;
  latest_.T_correction = Pose::Identity();
  ++epoch_;
  latest_.epoch = epoch_;
  latest_.T_origin_cam = Pose::Identity();
  latest_.T_scanner = alignment_.T_scanner_odometer * alignment_.T_odometer_scanner;
  return epoch_;
}

Pipeline::Correction Pipeline::set_correction(std::int64_t epoch, std::int64_t seq, const Pose& T_correction) {
  std::lock_guard lock(odometer_mutex_);
  if (epoch != epoch_) return Correction::epoch_moved;
  // T_scanner = A T B with A = Tlv, B = Tvl = A^-1: C T_scanner = A (B C A) T B.
  const Pose A = alignment_.T_scanner_odometer, B = alignment_.T_odometer_scanner;
  const Pose next = B * T_correction * A;
  std::lock_guard slot(slot_mutex_);
  if (seq < correction_seq_) return Correction::newer_holds;
  const Pose step = next * correction_cam_.inverse(Eigen::Isometry);
  correction_cam_ = next;
  correction_seq_ = seq;
  latest_.T_origin_cam = step * latest_.T_origin_cam;
  latest_.T_scanner = A * latest_.T_origin_cam * B;
  latest_.T_correction = T_correction;
  return Correction::applied;
}

double Pipeline::capture_idle_s() const {
  return 1e-9 * static_cast<double>(monotonic_ns() - capture_heartbeat_ns_);
}
double Pipeline::worker_idle_s() const {
  return 1e-9 * static_cast<double>(monotonic_ns() - worker_heartbeat_ns_);
}

std::variant<InterpolatedPose, HistoryMiss> Pipeline::pose_at(TimeBase base, std::int64_t t_ns) const {
  std::lock_guard lock(history_mutex_);
  return history_.at(base, t_ns);
}

std::vector<PoseSample> Pipeline::newest(std::int64_t span_ns) const {
  std::lock_guard lock(history_mutex_);
  const auto& samples = history_.samples();
  std::vector<PoseSample> out;
  if (samples.empty()) return out;
  const std::int64_t after = samples.back().t_monotonic_ns - span_ns;
  for (auto it = samples.rbegin(); it != samples.rend() && it->t_monotonic_ns > after; ++it) out.push_back(*it);
  std::reverse(out.begin(), out.end());
  return out;
}

std::vector<std::array<double, 2>> Pipeline::track(std::int64_t epoch) const {
  std::lock_guard lock(history_mutex_);
  std::vector<std::array<double, 2>> out;
  for (const TrackPoint& t : track_)
    if (t.epoch == epoch) out.push_back({t.x, t.z});
  return out;
}

std::vector<std::string> Pipeline::recent_errors() const {
  std::lock_guard lock(stats_mutex_);
  return {errors_.begin(), errors_.end()};
}

}  // namespace vodom
