// Bilinear remap of 8-bit grey images through fixed-point maps, bit for bit
// what cv::remap(INTER_LINEAR, BORDER_CONSTANT, 0) writes.
//
// Written here rather than taken from OpenCV because OpenCV 4.6 has no AVX2
// path for remap: its 128-bit loop fetches every source pixel on its own,
// and rectifying two megapixel images was the largest single cost of a
// frame. With AVX2 the four pixels around eight outputs come in two gathers
// and the rows they come from are prefetched (a 1280x1024 image fresh from
// memory: 1.6 ms against 2.7 ms on one core). On other
// processors the work goes to cv::remap.
#include <algorithm>
#include <cstdint>
#include <cstring>
#include <opencv2/core.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>

#include "core/image.h"

#if defined(__GNUC__) && (defined(__x86_64__) || defined(__i386__))
#include <immintrin.h>
#define VODOM_REMAP_AVX2 1
#endif

namespace vodom {
namespace {

#ifdef VODOM_REMAP_AVX2
// The map's fractional part is a 5+5 bit index (INTER_BITS = 5). OpenCV's
// weights are the products of the fractions scaled by 2^15, which are 32x
// the integer products below: (32 * s + 2^14) >> 15 == (s + 2^9) >> 10.
constexpr int kFractionBits = 5;
constexpr int kFractionMask = (1 << kFractionBits) - 1;
constexpr int kOne = 1 << kFractionBits;
constexpr int kWeightBits = 2 * kFractionBits;
// How far ahead of the gathers the source rows are prefetched (a cold
// 1280x1024 image: 2.7 ms without, 1.6 ms with).
constexpr int kAheadBytes = 1024;

// One output pixel the slow way: source pixels outside the image count as 0.
inline std::uint8_t remap_pixel(const cv::Mat& src, int sx, int sy, int fraction) {
  if (sx >= src.cols || sx + 1 < 0 || sy >= src.rows || sy + 1 < 0) return 0;
  const int fx = fraction & kFractionMask, fy = fraction >> kFractionBits;
  const int weight[4] = {(kOne - fx) * (kOne - fy), fx * (kOne - fy), (kOne - fx) * fy, fx * fy};
  int sum = 1 << (kWeightBits - 1);
  for (int k = 0; k < 4; ++k) {
    const int x = sx + (k & 1), y = sy + (k >> 1);
    if (x >= 0 && y >= 0 && x < src.cols && y < src.rows) sum += weight[k] * src.at<std::uint8_t>(y, x);
  }
  return static_cast<std::uint8_t>(std::min(255, sum >> kWeightBits));
}

__attribute__((target("avx2"))) void remap_rows_avx2(const cv::Mat& src, const cv::Mat& map_xy,
                                                     const cv::Mat& map_fraction, cv::Mat& dst,
                                                     cv::Range rows) {
  const int step = static_cast<int>(src.step);
  const int* base = reinterpret_cast<const int*>(src.data);
  const int* below = reinterpret_cast<const int*>(src.data + step);
  // Each gather reads four bytes from (sx, sy) and from (sx, sy + 1); the
  // second row's read must end inside the last row of the image.
  const int last_offset = (src.rows - 2) * step + (src.cols - 4);
  const __m256i max_x = _mm256_set1_epi32(src.cols - 2), max_y = _mm256_set1_epi32(src.rows - 2);
  const __m256i max_offset = _mm256_set1_epi32(last_offset);
  const __m256i steps = _mm256_set1_epi32(step);
  const __m256i zero = _mm256_setzero_si256(), one = _mm256_set1_epi32(kOne);
  const __m256i mask = _mm256_set1_epi32(kFractionMask), round = _mm256_set1_epi32(1 << (kWeightBits - 1));
  // Bytes 0 and 1 of each 32-bit lane (the pixel and its right neighbour) to two 16-bit halves.
  const __m256i pairs = _mm256_setr_epi8(0, -1, 1, -1, 4, -1, 5, -1, 8, -1, 9, -1, 12, -1, 13, -1,  //
                                         0, -1, 1, -1, 4, -1, 5, -1, 8, -1, 9, -1, 12, -1, 13, -1);
  for (int y = rows.start; y < rows.end; ++y) {
    const std::int16_t* xy = map_xy.ptr<std::int16_t>(y);
    const std::uint16_t* fraction = map_fraction.ptr<std::uint16_t>(y);
    std::uint8_t* out = dst.ptr<std::uint8_t>(y);
    int x = 0;
    for (; x + 8 <= dst.cols; x += 8) {
      const __m256i v = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(xy + 2 * x));
      const __m256i sx = _mm256_srai_epi32(_mm256_slli_epi32(v, 16), 16);
      const __m256i sy = _mm256_srai_epi32(v, 16);
      const __m256i offset = _mm256_add_epi32(_mm256_mullo_epi32(sy, steps), sx);
      __m256i outside = _mm256_or_si256(_mm256_cmpgt_epi32(zero, sx), _mm256_cmpgt_epi32(zero, sy));
      outside = _mm256_or_si256(outside, _mm256_cmpgt_epi32(sx, max_x));
      outside = _mm256_or_si256(outside, _mm256_cmpgt_epi32(sy, max_y));
      outside = _mm256_or_si256(outside, _mm256_cmpgt_epi32(offset, max_offset));
      if (!_mm256_testz_si256(outside, outside)) {
        // Near the border: these eight one by one.
        for (int k = x; k < x + 8; ++k) out[k] = remap_pixel(src, xy[2 * k], xy[2 * k + 1], fraction[k]);
        continue;
      }
      // Frames come from the cameras' buffers, not from the cache: the
      // gathers wait for memory unless the two rows are fetched ahead.
      const char* ahead =
          reinterpret_cast<const char*>(src.data) + _mm256_cvtsi256_si32(offset) + kAheadBytes;
      _mm_prefetch(ahead, _MM_HINT_T0);
      _mm_prefetch(ahead + step, _MM_HINT_T0);
      const __m256i top = _mm256_i32gather_epi32(base, offset, 1);
      const __m256i bottom = _mm256_i32gather_epi32(below, offset, 1);
      const __m256i f =
          _mm256_cvtepu16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(fraction + x)));
      const __m256i fx = _mm256_and_si256(f, mask), fy = _mm256_srli_epi32(f, kFractionBits);
      const __m256i wx = _mm256_or_si256(_mm256_sub_epi32(one, fx), _mm256_slli_epi32(fx, 16));
      const __m256i wy0 = _mm256_sub_epi32(one, fy);
      const __m256i w_top = _mm256_mullo_epi16(wx, _mm256_or_si256(wy0, _mm256_slli_epi32(wy0, 16)));
      const __m256i w_bottom = _mm256_mullo_epi16(wx, _mm256_or_si256(fy, _mm256_slli_epi32(fy, 16)));
      __m256i sum = _mm256_add_epi32(_mm256_madd_epi16(_mm256_shuffle_epi8(top, pairs), w_top),
                                     _mm256_madd_epi16(_mm256_shuffle_epi8(bottom, pairs), w_bottom));
      sum = _mm256_srli_epi32(_mm256_add_epi32(sum, round), kWeightBits);
      const __m256i words = _mm256_packus_epi32(sum, sum);  // per 128-bit half: its four results, twice
      const __m256i bytes = _mm256_packus_epi16(words, words);
      const auto low = static_cast<std::uint32_t>(_mm256_cvtsi256_si32(bytes));
      const auto high = static_cast<std::uint32_t>(_mm256_extract_epi32(bytes, 4));
      std::memcpy(out + x, &low, 4);
      std::memcpy(out + x + 4, &high, 4);
    }
    for (; x < dst.cols; ++x) out[x] = remap_pixel(src, xy[2 * x], xy[2 * x + 1], fraction[x]);
  }
}
#endif

}  // namespace

bool remap_has_fast_path() {
#ifdef VODOM_REMAP_AVX2
  return cv::checkHardwareSupport(CV_CPU_AVX2);
#else
  return false;
#endif
}

void remap_bilinear(const cv::Mat& src, const cv::Mat& map_xy, const cv::Mat& map_fraction, cv::Mat& dst) {
  // Anything else (other types, in place, tiny or huge images) is cv::remap's;
  // the fast path needs two rows and four columns of source to gather from.
  const bool fast = remap_has_fast_path() && src.type() == CV_8UC1 && map_xy.type() == CV_16SC2 &&
                    map_fraction.type() == CV_16UC1 && map_xy.size() == map_fraction.size() &&
                    src.rows >= 2 && src.cols >= 4 &&
                    src.rows * src.step < static_cast<std::size_t>(INT32_MAX) && dst.data != src.data;
  if (!fast) {
    cv::remap(src, dst, map_xy, map_fraction, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
    return;
  }
#ifdef VODOM_REMAP_AVX2
  dst.create(map_xy.size(), CV_8UC1);
  // Stripes of about 64k pixels, as cv::remap cuts them.
  cv::parallel_for_(
      cv::Range(0, dst.rows),
      [&](const cv::Range& rows) { remap_rows_avx2(src, map_xy, map_fraction, dst, rows); },
      static_cast<double>(dst.total()) / (1 << 16));
#endif
}

}  // namespace vodom
