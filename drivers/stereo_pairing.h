// Pairing of left and right camera frames by time stamp. Each camera's
// stream arrives in time order; a left and a right frame form a pair when
// their stamps differ by at most the tolerance (by default half a frame
// period). Frames that can no longer find a partner are dropped and counted.
#pragma once

#include <cstdint>
#include <deque>
#include <opencv2/core.hpp>
#include <vector>

namespace vodom {

struct TimedImage {
  std::int64_t t_ns = 0;
  std::int64_t sequence = 0;  // the camera's own frame counter
  cv::Mat image;
};

struct StereoPair {
  TimedImage left, right;
  std::int64_t skew_ns() const { return right.t_ns - left.t_ns; }
};

struct PairingStats {
  std::int64_t pairs = 0;
  std::int64_t dropped_left = 0, dropped_right = 0;  // no partner within tolerance
  std::int64_t last_skew_ns = 0;
  double mean_abs_skew_ns = 0;
};

class StereoPairer {
 public:
  // `max_waiting`: frames kept for a partner that has not arrived (one camera
  // stalled); older ones are dropped.
  explicit StereoPairer(std::int64_t tolerance_ns, std::size_t max_waiting = 8);

  std::vector<StereoPair> push_left(TimedImage frame);
  std::vector<StereoPair> push_right(TimedImage frame);
  // Drops what waits (at the end of a stream, or after an unplug).
  void flush();

  const PairingStats& stats() const { return stats_; }
  std::int64_t tolerance_ns() const { return tolerance_ns_; }

 private:
  std::vector<StereoPair> match();

  std::int64_t tolerance_ns_;
  std::size_t max_waiting_;
  std::deque<TimedImage> left_, right_;
  PairingStats stats_;
  double skew_sum_ = 0;
};

}  // namespace vodom
