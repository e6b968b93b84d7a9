// Horn's quaternion method with Eigen's symmetric eigensolver.
#include "core/motion.h"

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <cmath>

namespace vodom {

const char* to_string(MotionStatus status) {
  switch (status) {
    case MotionStatus::ok:
      return "ok";
    case MotionStatus::too_few_points:
      return "too_few_points";
    case MotionStatus::too_few_inliers:
      return "too_few_inliers";
    case MotionStatus::uncertain:
      return "uncertain";
    case MotionStatus::degenerate:
      return "degenerate";
  }
  return "unknown";
}

namespace {

Eigen::Vector3d centroid(const std::vector<Eigen::Vector3d>& points) {
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (const auto& p : points) c += p;
  return c / static_cast<double>(points.size());
}

// True when the centred cloud spans at most a line: a rotation about that line
// is then unobservable.
bool collinear(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& c) {
  Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
  for (const auto& p : points) scatter += (p - c) * (p - c).transpose();
  const Eigen::Vector3d ev = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(scatter).eigenvalues();
  // Eigenvalues ascending; the middle one measures the spread off the main axis.
  return !(ev(1) > 1e-12 * std::max(1.0, ev(2)));
}

}  // namespace

std::optional<Pose> horn(const std::vector<Eigen::Vector3d>& from, const std::vector<Eigen::Vector3d>& to) {
  if (from.size() != to.size() || from.size() < 3) return std::nullopt;
  const Eigen::Vector3d cf = centroid(from);
  const Eigen::Vector3d ct = centroid(to);
  if (collinear(from, cf) || collinear(to, ct)) return std::nullopt;

  Eigen::Matrix3d M = Eigen::Matrix3d::Zero();  // sum (from - cf)(to - ct)^T
  for (std::size_t i = 0; i < from.size(); ++i) M += (from[i] - cf) * (to[i] - ct).transpose();
  if (!M.allFinite()) return std::nullopt;
  const double Sxx = M(0, 0), Sxy = M(0, 1), Sxz = M(0, 2);
  const double Syx = M(1, 0), Syy = M(1, 1), Syz = M(1, 2);
  const double Szx = M(2, 0), Szy = M(2, 1), Szz = M(2, 2);
  Eigen::Matrix4d N;
  N << Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx,  //
      Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz,   //
      Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy,  //
      Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d> solver(N);
  if (solver.info() != Eigen::Success) return std::nullopt;
  const Eigen::Vector4d q = solver.eigenvectors().col(3);  // largest eigenvalue
  const Eigen::Quaterniond rotation(q(0), q(1), q(2), q(3));
  Pose T = Pose::Identity();
  T.linear() = rotation.normalized().toRotationMatrix();
  T.translation() = ct - T.linear() * cf;
  return T;
}

Eigen::Vector3d weighted_translation(const Eigen::Matrix3d& R, const std::vector<Eigen::Vector3d>& from,
                                     const std::vector<Eigen::Vector3d>& to,
                                     const std::vector<double>& weights) {
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  double total = 0.0;
  for (std::size_t i = 0; i < from.size(); ++i) {
    const double w = weights.empty() ? 1.0 : weights[i];
    sum += w * (to[i] - R * from[i]);
    total += w;
  }
  return total > 0.0 ? Eigen::Vector3d(sum / total) : Eigen::Vector3d::Zero();
}

namespace {

// One solve on the selected points: Horn for the rotation, then the
// (optionally depth-weighted) translation.
std::optional<Pose> solve(const std::vector<Eigen::Vector3d>& prev, const std::vector<Eigen::Vector3d>& cur,
                          const std::vector<unsigned char>& use, const MotionParams& params) {
  std::vector<Eigen::Vector3d> from, to;
  std::vector<double> weights;
  for (std::size_t i = 0; i < prev.size(); ++i) {
    if (!use[i]) continue;
    from.push_back(cur[i]);
    to.push_back(prev[i]);
    if (params.depth_weighted_translation) weights.push_back(1.0 / (prev[i].z() * cur[i].z()));
  }
  std::optional<Pose> T = horn(from, to);
  if (!T) return std::nullopt;
  T->translation() = weighted_translation(T->linear(), from, to, weights);
  return T;
}

}  // namespace

MotionEstimate estimate_motion(const std::vector<Eigen::Vector3d>& points_prev,
                               const std::vector<Eigen::Vector3d>& points_cur, const MotionParams& params) {
  MotionEstimate estimate;
  const std::size_t n = std::min(points_prev.size(), points_cur.size());
  estimate.inlier.assign(n, 1);
  if (n < static_cast<std::size_t>(std::max(3, params.min_points))) {
    estimate.status = MotionStatus::too_few_points;
    estimate.inlier.assign(n, 0);
    return estimate;
  }
  std::optional<Pose> first = solve(points_prev, points_cur, estimate.inlier, params);
  if (!first) {
    estimate.status = MotionStatus::degenerate;
    estimate.inlier.assign(n, 0);
    return estimate;
  }

  std::vector<double> squared(n);
  double mean = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    squared[i] = (points_prev[i] - *first * points_cur[i]).squaredNorm();
    mean += squared[i];
  }
  mean /= static_cast<double>(n);
  int kept = 0;
  for (std::size_t i = 0; i < n; ++i) {
    estimate.inlier[i] = squared[i] <= params.outlier_factor * mean;
    kept += estimate.inlier[i];
  }

  Pose T = *first;
  if (kept < static_cast<int>(n)) {
    std::optional<Pose> second = kept >= std::max(3, params.min_points)
                                     ? solve(points_prev, points_cur, estimate.inlier, params)
                                     : std::nullopt;
    if (!second) {
      // The rejection left too little: keep the first estimate on all points.
      estimate.inlier.assign(n, 1);
      kept = static_cast<int>(n);
    } else {
      T = *second;
    }
  }

  double sum = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    if (estimate.inlier[i]) sum += (points_prev[i] - T * points_cur[i]).squaredNorm();
  }
  estimate.status = MotionStatus::ok;
  estimate.T_prev_cur = T;
  estimate.inliers = kept;
  estimate.residual_rms_m = std::sqrt(sum / std::max(1, kept));
  return estimate;
}

}  // namespace vodom
