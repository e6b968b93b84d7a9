// Two-pointer matching of two time-ordered streams.
#include "drivers/stereo_pairing.h"

#include <cstdlib>

namespace vodom {

StereoPairer::StereoPairer(std::int64_t tolerance_ns, std::size_t max_waiting)
    : tolerance_ns_(tolerance_ns), max_waiting_(max_waiting) {}

std::vector<StereoPair> StereoPairer::push_left(TimedImage frame) {
  left_.push_back(std::move(frame));
  return match();
}

std::vector<StereoPair> StereoPairer::push_right(TimedImage frame) {
  right_.push_back(std::move(frame));
  return match();
}

void StereoPairer::flush() {
  stats_.dropped_left += static_cast<std::int64_t>(left_.size());
  stats_.dropped_right += static_cast<std::int64_t>(right_.size());
  left_.clear();
  right_.clear();
}

std::vector<StereoPair> StereoPairer::match() {
  std::vector<StereoPair> pairs;
  while (!left_.empty() && !right_.empty()) {
    const std::int64_t dt = right_.front().t_ns - left_.front().t_ns;
    if (std::llabs(dt) <= tolerance_ns_) {
      StereoPair p{std::move(left_.front()), std::move(right_.front())};
      left_.pop_front();
      right_.pop_front();
      ++stats_.pairs;
      stats_.last_skew_ns = dt;
      skew_sum_ += static_cast<double>(std::llabs(dt));
      stats_.mean_abs_skew_ns = skew_sum_ / static_cast<double>(stats_.pairs);
      pairs.push_back(std::move(p));
    } else if (dt > 0) {
      // The left frame is older than anything the right camera will still send.
      left_.pop_front();
      ++stats_.dropped_left;
    } else {
      right_.pop_front();
      ++stats_.dropped_right;
    }
  }
  while (left_.size() > max_waiting_) {
    left_.pop_front();
    ++stats_.dropped_left;
  }
  while (right_.size() > max_waiting_) {
    right_.pop_front();
    ++stats_.dropped_right;
  }
  return pairs;
}

}  // namespace vodom
