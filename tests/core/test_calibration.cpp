// stereoCalibration.yml / stereoAlign.yml: round trips, units, and a clear
// error for each kind of broken file.
#include <gtest/gtest.h>

#include <fstream>
#include <functional>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

#include "core/calibration.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

StereoCalibration example() {
  cv::Matx33d R;
  cv::Rodrigues(cv::Vec3d(0.01, -0.02, 0.005), R);
  StereoCalibration c = calibration_from_raw(
      cv::Matx33d(780, 0, 642, 0, 781, 510, 0, 0, 1), (cv::Mat_<double>(1, 5) << -0.1, 0.05, 0.001, -0.001, 0.01),
      cv::Matx33d(782, 0, 636, 0, 783, 515, 0, 0, 1), (cv::Mat_<double>(1, 5) << -0.11, 0.04, 0.0, 0.001, 0.0), R,
      cv::Vec3d(-0.12, 0.001, 0.002), {1280, 1024});
  c.rms_px = 0.21;
  return c;
}

void expect_same(const StereoCalibration& a, const StereoCalibration& b) {
  const double tol = 1e-12;
  EXPECT_LT(cv::norm(a.K_left, b.K_left, cv::NORM_INF), tol * 1000);
  EXPECT_LT(cv::norm(a.dist_left, b.dist_left, cv::NORM_INF), tol);
  EXPECT_LT(cv::norm(a.R_right, b.R_right, cv::NORM_INF), tol);
  EXPECT_LT(cv::norm(a.P_left, b.P_left, cv::NORM_INF), tol * 1000);
  EXPECT_LT(cv::norm(a.P_right, b.P_right, cv::NORM_INF), tol * 1000);
  EXPECT_LT(cv::norm(a.Q, b.Q, cv::NORM_INF), 1e-9);
  EXPECT_EQ(a.image_size, b.image_size);
  ASSERT_TRUE(b.T.has_value());
  EXPECT_LT(cv::norm(*a.T - *b.T), tol);
  EXPECT_NEAR(a.baseline_m(), b.baseline_m(), tol);
}

TEST(Calibration, RoundTripsInMillimetresAndMetres) {
  test::TempDir dir;
  const StereoCalibration c = example();
  for (LengthUnit unit : {LengthUnit::mm, LengthUnit::m}) {
    const std::string path = (dir.path() / "stereoCalibration.yml").string();
    save_stereo_calibration(path, c, unit);
    const StereoCalibration back = load_stereo_calibration(path);
    expect_same(c, back);
    ASSERT_TRUE(back.rms_px.has_value());
    EXPECT_DOUBLE_EQ(*back.rms_px, 0.21);
  }
  EXPECT_NEAR(c.baseline_m(), 0.12, 1e-3);
}

TEST(Calibration, MillimetreFilesAreScaledToMetres) {
  test::TempDir dir;
  const std::string path = (dir.path() / "c.yml").string();
  save_stereo_calibration(path, example(), LengthUnit::mm);
  cv::FileStorage fs(path, cv::FileStorage::READ);
  cv::Mat PR;
  fs["PR"] >> PR;
  EXPECT_EQ(fs["units"].string(), "mm");
  // PR[0][3] = -f * baseline, in mm in the file.
  EXPECT_NEAR(PR.at<double>(0, 3), -example().P_right(0, 0) * example().baseline_m() * 1000.0, 1e-6);
}

// Writes a calibration file, then lets `edit` change its text.
std::string broken_file(const test::TempDir& dir, const std::function<void(cv::FileStorage&)>& write) {
  const std::string path = (dir.path() / "broken.yml").string();
  cv::FileStorage fs(path, cv::FileStorage::WRITE);
  write(fs);
  fs.release();
  return path;
}

void write_all_but(cv::FileStorage& fs, const std::string& skip) {
  const StereoCalibration c = example();
  auto put = [&](const std::string& key, const cv::Mat& m) {
    if (key != skip) fs << key << m;
  };
  put("CameraMatrixL", cv::Mat(c.K_left));
  put("DistCoeffsL", c.dist_left);
  put("RL", cv::Mat(c.R_left));
  put("PL", cv::Mat(c.P_left));
  put("CameraMatrixR", cv::Mat(c.K_right));
  put("DistCoeffsR", c.dist_right);
  put("RR", cv::Mat(c.R_right));
  put("PR", cv::Mat(c.P_right));
  put("Q", cv::Mat(c.Q));
}

void expect_error(const std::string& path, const std::string& fragment) {
  ASSERT_FALSE(fragment.empty()) << "an empty fragment is found in any message";
  try {
    load_stereo_calibration(path);
    ADD_FAILURE() << "no error for " << fragment;
  } catch (const CalibrationError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find(path), std::string::npos) << what;
    EXPECT_NE(what.find(fragment), std::string::npos) << what;
  }
}

TEST(Calibration, EachThesisKeyIsRequired) {
  test::TempDir dir;
  for (const char* key : {"CameraMatrixL", "DistCoeffsL", "RL", "PL", "CameraMatrixR", "DistCoeffsR", "RR", "PR", "Q"}) {
    const std::string path = broken_file(dir, [&](cv::FileStorage& fs) { write_all_but(fs, key); });
    expect_error(path, std::string("missing key '") + key + "'");
  }
}

TEST(Calibration, BrokenFilesGiveClearErrors) {
  test::TempDir dir;
  expect_error((dir.path() / "absent.yml").string(), "cannot open");

  const std::string garbage = (dir.path() / "garbage.yml").string();
  std::ofstream(garbage) << "%YAML:1.0\nCameraMatrixL: [1, 2\n  ::: {\n";
  expect_error(garbage, "not a readable OpenCV YAML/XML file");

  std::string path = broken_file(dir, [](cv::FileStorage& fs) {
    write_all_but(fs, "PL");
    fs << "PL" << cv::Mat::eye(3, 3, CV_64F);
  });
  expect_error(path, "key 'PL' should be 3x4, is 3x3");

  path = broken_file(dir, [](cv::FileStorage& fs) {
    write_all_but(fs, "Q");
    cv::Mat Q = cv::Mat(example().Q).clone();
    Q.at<double>(2, 3) = std::numeric_limits<double>::quiet_NaN();
    fs << "Q" << Q;
  });
  expect_error(path, "key 'Q' holds a value that is not finite");

  path = broken_file(dir, [](cv::FileStorage& fs) {
    write_all_but(fs, "RL");
    fs << "RL" << (cv::Mat_<double>(3, 3) << 1, 0, 0, 0, 2, 0, 0, 0, 1);
  });
  expect_error(path, "key 'RL' is not a rotation matrix");

  path = broken_file(dir, [](cv::FileStorage& fs) {
    write_all_but(fs, "");
    fs << "units" << "inch";
  });
  expect_error(path, "key 'units' should be \"mm\" or \"m\"");

  path = broken_file(dir, [](cv::FileStorage& fs) {
    write_all_but(fs, "DistCoeffsR");
    fs << "DistCoeffsR" << cv::Mat::zeros(1, 3, CV_64F);
  });
  expect_error(path, "key 'DistCoeffsR' should have 5 coefficients");

  path = broken_file(dir, [](cv::FileStorage& fs) {
    write_all_but(fs, "CameraMatrixL");
    fs << "CameraMatrixL" << "not a matrix";
  });
  expect_error(path, "key 'CameraMatrixL' is not a matrix");

  path = broken_file(dir, [](cv::FileStorage& fs) {
    write_all_but(fs, "");
    fs << "imageWidth" << 1280;
  });
  expect_error(path, "'imageWidth' and 'imageHeight' come together");
}

TEST(Calibration, ThesisFileWithoutOptionalKeysLoadsInMillimetres) {
  test::TempDir dir;
  const std::string path = broken_file(dir, [](cv::FileStorage& fs) {
    const StereoCalibration c = example();
    cv::Mat PR = cv::Mat(c.P_right).clone();
    PR.at<double>(0, 3) *= 1000.0;  // the thesis wrote millimetres
    cv::Mat Q = cv::Mat(c.Q).clone();
    Q.at<double>(3, 2) /= 1000.0;
    Q.at<double>(3, 3) /= 1000.0;
    fs << "CameraMatrixL" << cv::Mat(c.K_left) << "DistCoeffsL" << c.dist_left << "RL" << cv::Mat(c.R_left)
       << "PL" << cv::Mat(c.P_left) << "CameraMatrixR" << cv::Mat(c.K_right) << "DistCoeffsR" << c.dist_right
       << "RR" << cv::Mat(c.R_right) << "PR" << PR << "Q" << Q;
  });
  const StereoCalibration c = load_stereo_calibration(path);
  EXPECT_NEAR(c.baseline_m(), example().baseline_m(), 1e-12);
  EXPECT_EQ(c.image_size, cv::Size());
  EXPECT_FALSE(c.rms_px.has_value());
}

TEST(Alignment, RoundTripsAndChecksInverse) {
  test::TempDir dir;
  const std::string path = (dir.path() / "stereoAlign.yml").string();
  StereoAlignment a;
  a.T_odometer_scanner = test::make_pose({0.1, -0.2, 0.3}, {0.05, -0.3, 0.12});
  a.T_scanner_odometer = a.T_odometer_scanner.inverse();
  for (LengthUnit unit : {LengthUnit::mm, LengthUnit::m}) {
    save_stereo_alignment(path, a, unit);
    const StereoAlignment b = load_stereo_alignment(path);
    EXPECT_LT((a.T_odometer_scanner.matrix() - b.T_odometer_scanner.matrix()).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_LT((a.T_scanner_odometer.matrix() - b.T_scanner_odometer.matrix()).cwiseAbs().maxCoeff(), 1e-12);
  }
  StereoAlignment bad = a;
  bad.T_scanner_odometer = a.T_odometer_scanner;
  save_stereo_alignment(path, bad, LengthUnit::m);
  try {
    load_stereo_alignment(path);
    ADD_FAILURE() << "mismatched Tvl/Tlv accepted";
  } catch (const CalibrationError& e) {
    EXPECT_NE(std::string(e.what()).find("not inverse"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace vodom
