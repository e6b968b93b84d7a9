// Rectification: the fast bilinear remap against cv::remap, bit for bit.
#include <gtest/gtest.h>

#include <opencv2/imgproc.hpp>

#include "core/image.h"
#include "drivers/synthetic.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

cv::Mat noise_image(cv::Size size, std::uint64_t seed) {
  cv::Mat image(size, CV_8U);
  cv::RNG rng(seed);
  rng.fill(image, cv::RNG::UNIFORM, 0, 256);
  // Saturated patches: the rounding at 255 and 0 must agree too.
  image(cv::Rect(0, 0, size.width / 4, size.height / 4)).setTo(255);
  image(cv::Rect(size.width / 2, size.height / 2, size.width / 4, size.height / 4)).setTo(0);
  return image;
}

cv::Mat opencv_remap(const cv::Mat& src, const cv::Mat& map_xy, const cv::Mat& map_fraction) {
  cv::Mat out;
  cv::remap(src, out, map_xy, map_fraction, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
  return out;
}

int differing_pixels(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != b.type()) return -1;
  return cv::countNonZero(a != b);
}

void require_fast_path() {
  if (!remap_has_fast_path()) GTEST_SKIP() << "this processor has no AVX2: remap_bilinear is cv::remap here";
}

TEST(Remap, RectificationOfADistortedRigMatchesOpenCvExactly) {
  require_fast_path();
  // An odd width: the last pixels of each row are not a whole group of eight.
  const cv::Size size(641, 511);
  synth::SyntheticSource source(test::small_options("line", 10, size));
  const RectificationMaps maps = make_rectification_maps(source.calibration(), size);
  ASSERT_FALSE(maps.identity);
  const cv::Mat image = noise_image(size, 7);
  for (const bool right : {false, true}) {
    const cv::Mat& xy = right ? maps.right_x : maps.left_x;
    const cv::Mat& fraction = right ? maps.right_y : maps.left_y;
    cv::Mat fast;
    remap_bilinear(image, xy, fraction, fast);
    EXPECT_EQ(differing_pixels(fast, opencv_remap(image, xy, fraction)), 0) << (right ? "right" : "left");
  }
}

TEST(Remap, SourcesOutsideTheImageAndAtItsBordersMatchOpenCvExactly) {
  require_fast_path();
  // Source points spread over the image and a few pixels beyond it on every
  // side: the border rows and columns, where the fast path hands over.
  const cv::Mat image = noise_image({203, 157}, 3);
  cv::Mat fx(97, 333, CV_32F), fy(97, 333, CV_32F);
  cv::RNG rng(11);
  rng.fill(fx, cv::RNG::UNIFORM, -4.0, image.cols + 4.0);
  rng.fill(fy, cv::RNG::UNIFORM, -4.0, image.rows + 4.0);
  cv::Mat xy, fraction;
  cv::convertMaps(fx, fy, xy, fraction, CV_16SC2);
  cv::Mat fast;
  remap_bilinear(image, xy, fraction, fast);
  EXPECT_EQ(differing_pixels(fast, opencv_remap(image, xy, fraction)), 0);

  // Sources pinned to the last row and column, where a read of four bytes
  // would run past the end of the image.
  fx.setTo(image.cols - 1.5);
  fy.setTo(image.rows - 1.5);
  fx.colRange(0, 100).setTo(image.cols - 2.25);
  fy.rowRange(0, 40).setTo(image.rows - 2.75);
  cv::convertMaps(fx, fy, xy, fraction, CV_16SC2);
  remap_bilinear(image, xy, fraction, fast);
  EXPECT_EQ(differing_pixels(fast, opencv_remap(image, xy, fraction)), 0);
}

TEST(Remap, ReadsAViewAndWritesIntoTheGivenBuffer) {
  require_fast_path();
  // The source a view into a larger image (its rows longer than its width),
  // the output a view with a margin, as the odometer's pooled buffers are.
  const cv::Mat whole = noise_image({420, 300}, 5);
  const cv::Mat view = whole(cv::Rect(13, 9, 320, 256));
  synth::SyntheticSource source(test::small_options("line", 10, view.size()));
  const RectificationMaps maps = make_rectification_maps(source.calibration(), view.size());
  cv::Mat buffer(view.rows + 20, view.cols + 20, CV_8U, cv::Scalar(77));
  cv::Mat out = buffer(cv::Rect(10, 10, view.cols, view.rows));
  const uchar* data = out.data;
  remap_bilinear(view, maps.left_x, maps.left_y, out);
  EXPECT_EQ(out.data, data) << "the output buffer was replaced";
  EXPECT_EQ(differing_pixels(out, opencv_remap(view, maps.left_x, maps.left_y)), 0);
  // The margin around the output is untouched.
  cv::Mat margin = buffer.clone();
  margin(cv::Rect(10, 10, view.cols, view.rows)).setTo(77);
  EXPECT_EQ(cv::countNonZero(margin != 77), 0);
}

TEST(Remap, OtherTypesGoToOpenCv) {
  // Colour images and float maps are not the fast path's: cv::remap's result.
  cv::Mat colour(64, 80, CV_8UC3);
  cv::randu(colour, 0, 256);
  cv::Mat fx(40, 50, CV_32F), fy(40, 50, CV_32F);
  cv::randu(fx, 0.0, 79.0);
  cv::randu(fy, 0.0, 63.0);
  cv::Mat out, expected;
  remap_bilinear(colour, fx, fy, out);
  cv::remap(colour, expected, fx, fy, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
  ASSERT_EQ(out.type(), CV_8UC3);
  EXPECT_EQ(cv::norm(out, expected, cv::NORM_INF), 0.0);
}

}  // namespace
}  // namespace vodom
