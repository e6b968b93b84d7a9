// Pairing by time stamp: jitter, gaps, a camera at another phase, a stalled camera.
#include <gtest/gtest.h>

#include <random>

#include "drivers/stereo_pairing.h"

namespace vodom {
namespace {

constexpr std::int64_t kPeriod = 16'666'667;  // 60 Hz

// Feeds both streams interleaved by arrival time (as two capture threads would).
std::vector<StereoPair> feed(StereoPairer& pairer, const std::vector<std::int64_t>& left,
                             const std::vector<std::int64_t>& right) {
  std::vector<StereoPair> out;
  std::size_t i = 0, j = 0;
  while (i < left.size() || j < right.size()) {
    const bool take_left = j >= right.size() || (i < left.size() && left[i] <= right[j]);
    auto got = take_left ? pairer.push_left({left[i], static_cast<std::int64_t>(i), {}})
                         : pairer.push_right({right[j], static_cast<std::int64_t>(j), {}});
    take_left ? ++i : ++j;
    for (auto& p : got) out.push_back(std::move(p));
  }
  pairer.flush();
  return out;
}

TEST(StereoPairing, HardwareTriggeredStreamsPairOneToOne) {
  std::vector<std::int64_t> l, r;
  std::mt19937 rng(1);
  std::normal_distribution<double> jitter(0, 50'000);  // 50 us
  for (int k = 0; k < 600; ++k) {
    l.push_back(k * kPeriod + static_cast<std::int64_t>(jitter(rng)));
    r.push_back(k * kPeriod + static_cast<std::int64_t>(jitter(rng)));
  }
  StereoPairer pairer(kPeriod / 2);
  const auto pairs = feed(pairer, l, r);
  EXPECT_EQ(pairs.size(), 600u);
  for (std::size_t k = 0; k < pairs.size(); ++k) EXPECT_EQ(pairs[k].left.sequence, pairs[k].right.sequence);
  EXPECT_LT(pairer.stats().mean_abs_skew_ns, 100'000);
  EXPECT_EQ(pairer.stats().dropped_left + pairer.stats().dropped_right, 0);
}

TEST(StereoPairing, GapsAndPhaseArePairedExactlyWithinTolerance) {
  // Right camera free-running at a 0.3-period phase, with frames missing on both sides.
  std::vector<std::int64_t> l, r;
  for (int k = 0; k < 300; ++k) {
    if (k % 17 != 5) l.push_back(k * kPeriod);
    if (k % 23 != 7) r.push_back(k * kPeriod + 3 * kPeriod / 10);
  }
  for (std::int64_t tolerance : {kPeriod / 4, kPeriod / 2}) {
    StereoPairer pairer(tolerance);
    const auto pairs = feed(pairer, l, r);
    // Expected: a pair for every frame index present on both sides, and only
    // when the phase (0.3 period) is within the tolerance.
    std::int64_t expected = 0;
    for (int k = 0; k < 300; ++k) expected += (k % 17 != 5) && (k % 23 != 7);
    if (3 * kPeriod / 10 > tolerance) expected = 0;
    EXPECT_EQ(static_cast<std::int64_t>(pairs.size()), expected) << tolerance;
    for (const auto& p : pairs) EXPECT_LE(std::llabs(p.skew_ns()), tolerance);
    const PairingStats& s = pairer.stats();
    EXPECT_EQ(s.pairs + s.dropped_left, static_cast<std::int64_t>(l.size()));
    EXPECT_EQ(s.pairs + s.dropped_right, static_cast<std::int64_t>(r.size()));
  }
}

TEST(StereoPairing, AStalledCameraDoesNotHoldFramesForever) {
  StereoPairer pairer(kPeriod / 2, 4);
  for (int k = 0; k < 20; ++k) EXPECT_TRUE(pairer.push_left({k * kPeriod, k, {}}).empty());
  EXPECT_EQ(pairer.stats().dropped_left, 16);
  // The right camera comes back: pairing resumes with the newest left frames.
  const auto pairs = pairer.push_right({19 * kPeriod + 1000, 0, {}});
  ASSERT_EQ(pairs.size(), 1u);
  EXPECT_EQ(pairs[0].left.sequence, 19);
  EXPECT_EQ(pairer.stats().dropped_left, 19);
}

}  // namespace
}  // namespace vodom
