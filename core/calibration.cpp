// Reading and writing the thesis' calibration files through cv::FileStorage,
// with every failure reported as a CalibrationError naming the file and key.
#include "core/calibration.h"

#include <cmath>
#include <opencv2/calib3d.hpp>

namespace vodom {
namespace {

[[noreturn]] void fail(const std::string& path, const std::string& what) {
  throw CalibrationError(path + ": " + what);
}

cv::FileStorage open_for_reading(const std::string& path) {
  cv::FileStorage fs;
  try {
    if (!fs.open(path, cv::FileStorage::READ)) fail(path, "cannot open the file");
  } catch (const cv::Exception& e) {
    fail(path, std::string("not a readable OpenCV YAML/XML file (") + e.msg + ")");
  }
  return fs;
}

// Reads a matrix under `key`, converts it to double and checks its shape and
// that every element is finite. `rows`/`cols` of -1 accept any size.
cv::Mat read_matrix(const cv::FileStorage& fs, const std::string& path, const std::string& key, int rows,
                    int cols) {
  const cv::FileNode node = fs[key];
  if (node.empty()) fail(path, "missing key '" + key + "'");
  cv::Mat m;
  try {
    node >> m;
  } catch (const cv::Exception&) {
    fail(path, "key '" + key + "' is not a matrix");
  }
  if (m.empty()) fail(path, "key '" + key + "' is not a matrix");
  if (m.channels() != 1) fail(path, "key '" + key + "' has more than one channel");
  if ((rows >= 0 && m.rows != rows) || (cols >= 0 && m.cols != cols)) {
    fail(path, "key '" + key + "' should be " + std::to_string(rows) + "x" + std::to_string(cols) + ", is " +
                   std::to_string(m.rows) + "x" + std::to_string(m.cols));
  }
  m.convertTo(m, CV_64F);
  if (!cv::checkRange(m)) fail(path, "key '" + key + "' holds a value that is not finite");
  return m;
}

template <int R, int C>
cv::Matx<double, R, C> read_matx(const cv::FileStorage& fs, const std::string& path, const std::string& key) {
  return cv::Matx<double, R, C>(read_matrix(fs, path, key, R, C));
}

cv::Mat read_distortion(const cv::FileStorage& fs, const std::string& path, const std::string& key) {
  cv::Mat d = read_matrix(fs, path, key, -1, -1);
  if (d.rows != 1 && d.cols != 1) fail(path, "key '" + key + "' should be a vector");
  d = d.reshape(1, 1).clone();
  const int n = d.cols;
  if (n != 4 && n != 5 && n != 8 && n != 12 && n != 14) {
    fail(path, "key '" + key + "' should have 5 coefficients (k1 k2 p1 p2 k3), has " + std::to_string(n));
  }
  return d;
}

std::optional<double> read_optional_number(const cv::FileStorage& fs, const std::string& path,
                                           const std::string& key) {
  const cv::FileNode node = fs[key];
  if (node.empty()) return std::nullopt;
  if (!node.isReal() && !node.isInt()) fail(path, "key '" + key + "' should be a number");
  const double v = node.real();
  if (!std::isfinite(v)) fail(path, "key '" + key + "' is not finite");
  return v;
}

LengthUnit read_units(const cv::FileStorage& fs, const std::string& path) {
  const cv::FileNode node = fs["units"];
  if (node.empty()) return LengthUnit::mm;  // the thesis' unit
  if (!node.isString()) fail(path, "key 'units' should be \"mm\" or \"m\"");
  const std::string u = node.string();
  if (u == "mm") return LengthUnit::mm;
  if (u == "m") return LengthUnit::m;
  fail(path, "key 'units' should be \"mm\" or \"m\", is \"" + u + "\"");
}

void check_rotation(const cv::Matx33d& R, const std::string& path, const std::string& key) {
  const double orthogonality = cv::norm(R * R.t() - cv::Matx33d::eye(), cv::NORM_INF);
  if (orthogonality > 1e-4 || cv::determinant(R) < 0) {
    fail(path, "key '" + key + "' is not a rotation matrix");
  }
}

void check_camera_matrix(const cv::Matx33d& K, const std::string& path, const std::string& key) {
  if (K(0, 0) <= 0 || K(1, 1) <= 0 || std::abs(K(2, 2) - 1.0) > 1e-9) {
    fail(path, "key '" + key + "' is not a camera matrix (positive focal lengths, K[2][2] = 1)");
  }
}

void check_projection(const cv::Matx34d& P, const std::string& path, const std::string& key) {
  if (P(0, 0) <= 0 || P(1, 1) <= 0) fail(path, "key '" + key + "' has a non-positive focal length");
}

// Multiplies every length in the calibration by `factor` (0.001 takes mm to m).
void scale_lengths(StereoCalibration& c, double factor) {
  for (int r = 0; r < 3; ++r) {
    c.P_left(r, 3) *= factor;
    c.P_right(r, 3) *= factor;
  }
  // Q's last row holds 1/Tx terms.
  c.Q(3, 2) /= factor;
  c.Q(3, 3) /= factor;
  if (c.T) *c.T *= factor;
}

cv::Matx44d pose_to_matx(const Pose& T) {
  cv::Matx44d m;
  for (int r = 0; r < 4; ++r)
    for (int col = 0; col < 4; ++col) m(r, col) = T.matrix()(r, col);
  return m;
}

Pose matx_to_pose(const cv::Matx44d& m, const std::string& path, const std::string& key) {
  Eigen::Matrix4d e;
  for (int r = 0; r < 4; ++r)
    for (int col = 0; col < 4; ++col) e(r, col) = m(r, col);
  if (std::abs(e(3, 0)) > 1e-9 || std::abs(e(3, 1)) > 1e-9 || std::abs(e(3, 2)) > 1e-9 ||
      std::abs(e(3, 3) - 1.0) > 1e-9) {
    fail(path, "key '" + key + "' is not a rigid transform (last row must be 0 0 0 1)");
  }
  cv::Matx33d R(m(0, 0), m(0, 1), m(0, 2), m(1, 0), m(1, 1), m(1, 2), m(2, 0), m(2, 1), m(2, 2));
  check_rotation(R, path, key);
  Pose T;
  T.matrix() = e;
  return T;
}

cv::FileStorage open_for_writing(const std::string& path) {
  cv::FileStorage fs;
  try {
    if (!fs.open(path, cv::FileStorage::WRITE)) fail(path, "cannot open the file for writing");
  } catch (const cv::Exception& e) {
    fail(path, std::string("cannot write (") + e.msg + ")");
  }
  return fs;
}

}  // namespace

double StereoCalibration::hfov_deg() const {
  const double f = P_left(0, 0);
  const double cx = P_left(0, 2);
  const double w = image_size.width > 0 ? image_size.width : 2.0 * cx;
  return (std::atan(cx / f) + std::atan((w - cx) / f)) * 180.0 / CV_PI;
}

StereoCalibration calibration_from_raw(const cv::Matx33d& K_left, const cv::Mat& dist_left,
                                       const cv::Matx33d& K_right, const cv::Mat& dist_right,
                                       const cv::Matx33d& R, const cv::Vec3d& T, cv::Size image_size) {
  StereoCalibration c;
  c.image_size = image_size;
  c.K_left = K_left;
  c.K_right = K_right;
  dist_left.convertTo(c.dist_left, CV_64F);
  dist_right.convertTo(c.dist_right, CV_64F);
  c.dist_left = c.dist_left.reshape(1, 1).clone();
  c.dist_right = c.dist_right.reshape(1, 1).clone();
  c.R = R;
  c.T = T;
  cv::Mat R1, R2, P1, P2, Q;
  cv::stereoRectify(cv::Mat(K_left), c.dist_left, cv::Mat(K_right), c.dist_right, image_size, cv::Mat(R),
                    cv::Mat(T), R1, R2, P1, P2, Q, cv::CALIB_ZERO_DISPARITY, 0.0);
  c.R_left = cv::Matx33d(R1);
  c.R_right = cv::Matx33d(R2);
  c.P_left = cv::Matx34d(P1);
  c.P_right = cv::Matx34d(P2);
  c.Q = cv::Matx44d(Q);
  return c;
}

StereoCalibration calibration_from_rectified(const cv::Matx34d& P_left, const cv::Matx34d& P_right,
                                             cv::Size image_size) {
  StereoCalibration c;
  c.image_size = image_size;
  c.rectified_input = true;
  c.K_left = P_left.get_minor<3, 3>(0, 0);
  c.K_right = P_right.get_minor<3, 3>(0, 0);
  c.P_left = P_left;
  c.P_right = P_right;
  const double f = P_left(0, 0);
  const double cx = P_left(0, 2);
  const double cy = P_left(1, 2);
  const double cx_right = P_right(0, 2);
  const double Tx = (P_right(0, 3) - P_left(0, 3)) / f;  // negative: right camera on the right
  c.Q = cv::Matx44d(1, 0, 0, -cx, 0, 1, 0, -cy, 0, 0, 0, f, 0, 0, -1.0 / Tx, (cx - cx_right) / Tx);
  c.T = cv::Vec3d(Tx, 0, 0);
  c.R = cv::Matx33d::eye();
  return c;
}

StereoCalibration load_stereo_calibration(const std::string& path) {
  cv::FileStorage fs = open_for_reading(path);
  StereoCalibration c;
  c.K_left = read_matx<3, 3>(fs, path, "CameraMatrixL");
  c.dist_left = read_distortion(fs, path, "DistCoeffsL");
  c.R_left = read_matx<3, 3>(fs, path, "RL");
  c.P_left = read_matx<3, 4>(fs, path, "PL");
  c.K_right = read_matx<3, 3>(fs, path, "CameraMatrixR");
  c.dist_right = read_distortion(fs, path, "DistCoeffsR");
  c.R_right = read_matx<3, 3>(fs, path, "RR");
  c.P_right = read_matx<3, 4>(fs, path, "PR");
  c.Q = read_matx<4, 4>(fs, path, "Q");
  check_camera_matrix(c.K_left, path, "CameraMatrixL");
  check_camera_matrix(c.K_right, path, "CameraMatrixR");
  check_rotation(c.R_left, path, "RL");
  check_rotation(c.R_right, path, "RR");
  check_projection(c.P_left, path, "PL");
  check_projection(c.P_right, path, "PR");
  if (c.Q(3, 2) == 0.0) fail(path, "key 'Q' has no baseline term (Q[3][2] is 0)");
  if (c.P_right(0, 3) == 0.0) fail(path, "key 'PR' has no baseline term (PR[0][3] is 0)");

  const auto width = read_optional_number(fs, path, "imageWidth");
  const auto height = read_optional_number(fs, path, "imageHeight");
  if (width.has_value() != height.has_value()) {
    fail(path, "keys 'imageWidth' and 'imageHeight' come together");
  }
  if (width) {
    if (*width < 1 || *height < 1 || *width != std::floor(*width) || *height != std::floor(*height)) {
      fail(path, "keys 'imageWidth'/'imageHeight' should be positive whole numbers");
    }
    c.image_size = cv::Size(static_cast<int>(*width), static_cast<int>(*height));
  }
  c.rms_px = read_optional_number(fs, path, "RMS");
  if (!fs["R"].empty()) {
    c.R = read_matx<3, 3>(fs, path, "R");
    check_rotation(*c.R, path, "R");
  }
  if (!fs["T"].empty()) c.T = cv::Vec3d(read_matrix(fs, path, "T", 3, 1));

  const LengthUnit unit = read_units(fs, path);
  if (unit == LengthUnit::mm) scale_lengths(c, 1e-3);
  return c;
}

void save_stereo_calibration(const std::string& path, const StereoCalibration& calibration, LengthUnit unit) {
  StereoCalibration c = calibration;
  if (unit == LengthUnit::mm) scale_lengths(c, 1e3);
  cv::FileStorage fs = open_for_writing(path);
  fs << "CameraMatrixL" << cv::Mat(c.K_left) << "DistCoeffsL" << c.dist_left << "RL" << cv::Mat(c.R_left)
     << "PL" << cv::Mat(c.P_left) << "CameraMatrixR" << cv::Mat(c.K_right) << "DistCoeffsR" << c.dist_right
     << "RR" << cv::Mat(c.R_right) << "PR" << cv::Mat(c.P_right) << "Q" << cv::Mat(c.Q);
  if (c.image_size.area() > 0) {
    fs << "imageWidth" << c.image_size.width << "imageHeight" << c.image_size.height;
  }
  fs << "units" << (unit == LengthUnit::mm ? "mm" : "m");
  if (c.rms_px) fs << "RMS" << *c.rms_px;
  if (c.R) fs << "R" << cv::Mat(*c.R);
  if (c.T) fs << "T" << cv::Mat(*c.T);
  fs.release();
}

StereoAlignment load_stereo_alignment(const std::string& path) {
  cv::FileStorage fs = open_for_reading(path);
  StereoAlignment a;
  a.T_odometer_scanner = matx_to_pose(read_matx<4, 4>(fs, path, "Tvl"), path, "Tvl");
  a.T_scanner_odometer = matx_to_pose(read_matx<4, 4>(fs, path, "Tlv"), path, "Tlv");
  if (read_units(fs, path) == LengthUnit::mm) {
    a.T_odometer_scanner.translation() *= 1e-3;
    a.T_scanner_odometer.translation() *= 1e-3;
  }
  const double mismatch =
      ((a.T_odometer_scanner * a.T_scanner_odometer).matrix() - Eigen::Matrix4d::Identity())
          .cwiseAbs()
          .maxCoeff();
  if (mismatch > 1e-4) fail(path, "keys 'Tvl' and 'Tlv' are not inverse to each other");
  return a;
}

void save_stereo_alignment(const std::string& path, const StereoAlignment& alignment, LengthUnit unit) {
  Pose Tvl = alignment.T_odometer_scanner;
  Pose Tlv = alignment.T_scanner_odometer;
  if (unit == LengthUnit::mm) {
    Tvl.translation() *= 1e3;
    Tlv.translation() *= 1e3;
  }
  cv::FileStorage fs = open_for_writing(path);
  fs << "Tvl" << cv::Mat(pose_to_matx(Tvl)) << "Tlv" << cv::Mat(pose_to_matx(Tlv));
  fs << "units" << (unit == LengthUnit::mm ? "mm" : "m");
  fs.release();
}

}  // namespace vodom
