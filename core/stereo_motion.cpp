// RANSAC + Gauss-Newton stereo motion on reprojection error.
#include "core/stereo_motion.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <random>

namespace vodom {

RectifiedRig RectifiedRig::from(const StereoCalibration& c) {
  RectifiedRig rig;
  rig.fx = c.P_left(0, 0);
  rig.fy = c.P_left(1, 1);
  rig.cx = c.P_left(0, 2);
  rig.cy = c.P_left(1, 2);
  rig.cx_right = c.P_right(0, 2);
  rig.baseline_m = c.baseline_m();
  return rig;
}

StereoObservation RectifiedRig::project(const Eigen::Vector3d& p) const {
  const double inv_z = 1.0 / p.z();
  return {fx * p.x() * inv_z + cx, fy * p.y() * inv_z + cy, fx * (p.x() - baseline_m) * inv_z + cx_right};
}

bool RectifiedRig::triangulate(const StereoObservation& o, Eigen::Vector3d& point) const {
  const double d = disparity(o);
  if (!(d > 0.0)) return false;
  const double z = fx * baseline_m / d;
  point = Eigen::Vector3d((o.x() - cx) * z / fx, (o.y() - cy) * z / fy, z);
  return point.allFinite();
}

Eigen::Matrix3d RectifiedRig::project_jacobian(const Eigen::Vector3d& p) const {
  const double iz = 1.0 / p.z(), iz2 = iz * iz;
  Eigen::Matrix3d J;
  J << fx * iz, 0, -fx * p.x() * iz2,  //
      0, fy * iz, -fy * p.y() * iz2,   //
      fx * iz, 0, -fx * (p.x() - baseline_m) * iz2;
  return J;
}

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

Pose se3_step(const Eigen::Matrix<double, 6, 1>& delta) {
  Pose step = Pose::Identity();
  const Eigen::Vector3d w = delta.tail<3>();
  const double angle = w.norm();
  if (angle > 0) step.linear() = Eigen::AngleAxisd(angle, w / angle).toRotationMatrix();
  step.translation() = delta.head<3>();
  return step;
}

Matrix36 pose_jacobian(const RectifiedRig& rig, const Eigen::Vector3d& q) {
  const Eigen::Matrix3d Jp = rig.project_jacobian(q);
  Matrix36 J;
  J << Jp, -Jp * skew(q);
  return J;
}

Matrix36 inverse_pose_jacobian(const RectifiedRig& rig, const Eigen::Matrix3d& R, const Eigen::Vector3d& p,
                               const Eigen::Vector3d& s) {
  const Eigen::Matrix3d Rt = R.transpose();
  Matrix36 ds;  // d s / d delta
  ds << -Rt, Rt * skew(p);
  return rig.project_jacobian(s) * ds;
}

namespace {

using Vector6 = Eigen::Matrix<double, 6, 1>;

// Both residuals of one correspondence under T_cur_ref; false when a point
// falls behind a camera.
struct Residuals {
  Eigen::Vector3d cur, ref;
  Eigen::Vector3d q;  // point_ref in the current frame
  Eigen::Vector3d s;  // point_cur in the reference frame
};

// A motion and its inverse, so that scoring many correspondences inverts once.
struct Motion {
  explicit Motion(const Pose& T) : T_cur_ref(T), T_ref_cur(T.inverse(Eigen::Isometry)) {}
  Pose T_cur_ref, T_ref_cur;
};

bool residuals(const RectifiedRig& rig, const StereoCorrespondence& c, const Motion& m, Residuals& r) {
  r.q = m.T_cur_ref * c.point_ref;
  r.s = m.T_ref_cur * c.point_cur;
  if (!(r.q.z() > 1e-6 && r.s.z() > 1e-6)) return false;
  r.cur = c.cur - rig.project(r.q);
  r.ref = c.ref - rig.project(r.s);
  return true;
}

double error_px(const Residuals& r) { return std::max(r.cur.norm(), r.ref.norm()); }

// T <- step(delta) T, kept orthonormal over many updates.
Pose apply(const Vector6& delta, const Pose& T) {
  Pose out = se3_step(delta) * T;
  out.linear() = Eigen::Quaterniond(out.rotation()).normalized().toRotationMatrix();
  return out;
}

// Marks the correspondences that T_cur_ref reprojects within `inlier_px`; returns their count.
int mark_inliers(const RectifiedRig& rig, const std::vector<StereoCorrespondence>& cs, const Pose& T_cur_ref,
                 double inlier_px, std::vector<unsigned char>& marks) {
  marks.assign(cs.size(), 0);
  int count = 0;
  Residuals r;
  const Motion m(T_cur_ref);
  for (std::size_t i = 0; i < cs.size(); ++i) {
    marks[i] = residuals(rig, cs[i], m, r) && error_px(r) < inlier_px;
    count += marks[i];
  }
  return count;
}

// The inlier threshold for the final estimate (RobustParams::inlier_median_ratio).
double inlier_threshold(const RectifiedRig& rig, const std::vector<StereoCorrespondence>& cs, const Pose& T_cur_ref,
                        const RobustParams& params) {
  if (params.max_inlier_px <= params.inlier_px) return params.inlier_px;
  std::vector<double> errors;
  errors.reserve(cs.size());
  // The second moments of the errors in the image (the rows' and the
  // columns', the two images' columns averaged), of both frames.
  Eigen::Matrix2d moments = Eigen::Matrix2d::Zero();
  Residuals r;
  const Motion m(T_cur_ref);
  for (const StereoCorrespondence& c : cs) {
    if (c.weight < 1.0 || !residuals(rig, c, m, r) || !(error_px(r) < params.max_inlier_px)) continue;
    errors.push_back(error_px(r));
    for (const Eigen::Vector3d* e : {&r.cur, &r.ref}) {
      const Eigen::Vector2d d(0.5 * (e->x() + e->z()), e->y());
      moments += d * d.transpose();
    }
  }
  if (static_cast<int>(errors.size()) < params.min_inliers) return params.inlier_px;
  const Eigen::Vector2d spread = Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(moments).eigenvalues();
  if (!(spread(1) >= params.min_elongation * params.min_elongation * spread(0))) return params.inlier_px;
  const auto middle = errors.begin() + static_cast<std::ptrdiff_t>(errors.size() / 2);
  std::nth_element(errors.begin(), middle, errors.end());
  return std::clamp(params.inlier_median_ratio * *middle, params.inlier_px, params.max_inlier_px);
}

struct Refinement {
  Pose T_cur_ref;
  Matrix6 H = Matrix6::Zero();  // normal matrix of the inliers at the solution (their weights, no Huber)
  bool ok = false;
};

// Gauss-Newton with Huber weights (iteratively reweighted) over the marked correspondences.
Refinement refine(const RectifiedRig& rig, const std::vector<StereoCorrespondence>& cs,
                  const std::vector<unsigned char>& use, Pose T, const RobustParams& params) {
  Refinement out;
  for (int iteration = 0; iteration < params.refine_iterations; ++iteration) {
    Matrix6 H = Matrix6::Zero(), H_plain = Matrix6::Zero();
    Vector6 g = Vector6::Zero();
    const Motion m(T);
    const Eigen::Matrix3d R = T.rotation();
    for (std::size_t i = 0; i < cs.size(); ++i) {
      if (!use[i]) continue;
      Residuals r;
      if (!residuals(rig, cs[i], m, r)) continue;
      const Matrix36 Jc = pose_jacobian(rig, r.q);
      const Matrix36 Jr = inverse_pose_jacobian(rig, R, cs[i].point_cur, r.s);
      // Huber on the residuals in units of the correspondence's own noise.
      const double w = cs[i].weight, root = std::sqrt(w);
      const double ec = root * r.cur.norm(), er = root * r.ref.norm();
      const double wc = w * (ec <= params.huber_px ? 1.0 : params.huber_px / ec);
      const double wr = w * (er <= params.huber_px ? 1.0 : params.huber_px / er);
      H.noalias() += wc * Jc.transpose() * Jc + wr * Jr.transpose() * Jr;
      H_plain.noalias() += w * (Jc.transpose() * Jc + Jr.transpose() * Jr);
      g.noalias() += wc * Jc.transpose() * r.cur + wr * Jr.transpose() * r.ref;
    }
    const Eigen::LDLT<Matrix6> solver(H);
    if (solver.info() != Eigen::Success || !H.allFinite()) return out;
    const Vector6 delta = solver.solve(g);
    if (!delta.allFinite()) return out;
    T = apply(delta, T);
    out.H = H_plain;
    out.ok = true;
    if (delta.head<3>().norm() < 1e-7 && delta.tail<3>().norm() < 1e-8) break;
  }
  out.T_cur_ref = T;
  return out;
}

}  // namespace

RobustMotionEstimate estimate_motion_robust(const RectifiedRig& rig,
                                            const std::vector<StereoCorrespondence>& cs,
                                            const std::vector<Pose>& hypotheses, const RobustParams& params,
                                            std::uint64_t seed) {
  RobustMotionEstimate out;
  out.inlier.assign(cs.size(), 0);
  const int n = static_cast<int>(cs.size());
  if (n < std::max(3, params.min_inliers)) return out;

  const double threshold2 = params.inlier_px * params.inlier_px;
  // MSAC cost of a hypothesis T_cur_ref: truncated squared error.
  auto cost = [&](const Pose& T_cur_ref, int& inliers) {
    double total = 0.0;
    inliers = 0;
    Residuals r;
    const Motion m(T_cur_ref);
    for (const StereoCorrespondence& c : cs) {
      double e2 = threshold2;
      if (residuals(rig, c, m, r)) e2 = std::min(threshold2, std::pow(error_px(r), 2));
      inliers += e2 < threshold2;
      total += e2;
    }
    return total;
  };

  Pose best = Pose::Identity();
  double best_cost = std::numeric_limits<double>::infinity();
  int best_inliers = 0;
  auto consider = [&](const Pose& T_cur_ref) {
    int inliers = 0;
    const double c = cost(T_cur_ref, inliers);
    if (!(c < best_cost)) return false;
    best_cost = c;
    best = T_cur_ref;
    best_inliers = inliers;
    return true;
  };
  // A minimal sample's motion carries the noise of three stereo points
  // (centimetres in depth a few metres away), so that it reprojects many of
  // its own inliers past the threshold. When a sample wins, the motion
  // refined on all the points it explains (reprojection error, as below)
  // averages that noise away and competes too, while it gains: without it,
  // half the correspondences wrong and a quarter pixel of noise defeat the
  // sampling one time in five (RobustMotion tests).
  std::vector<unsigned char> consensus(cs.size(), 0);
  auto improve = [&] {
    for (int round = 0; round < 3; ++round) {
      if (mark_inliers(rig, cs, best, params.inlier_px, consensus) < 6) return;
      const Refinement refined = refine(rig, cs, consensus, best, params);
      if (!refined.ok || !consider(refined.T_cur_ref)) return;
    }
  };
  for (const Pose& T_ref_cur : hypotheses) consider(T_ref_cur.inverse(Eigen::Isometry));
  std::mt19937_64 random(seed);
  std::uniform_int_distribution<int> pick(0, n - 1);
  int needed = params.ransac_iterations;
  std::vector<Eigen::Vector3d> from(3), to(3);
  for (int iteration = 0; iteration < needed; ++iteration) {
    const int a = pick(random);
    int b = pick(random), c = pick(random);
    if (b == a || c == a || c == b) continue;
    from = {cs[a].point_cur, cs[b].point_cur, cs[c].point_cur};
    to = {cs[a].point_ref, cs[b].point_ref, cs[c].point_ref};
    const std::optional<Pose> T_ref_cur = horn(from, to);
    if (!T_ref_cur) continue;
    if (consider(T_ref_cur->inverse(Eigen::Isometry))) improve();
    // Stop early once the best consensus makes a better one improbable (99.9 %).
    const double w = static_cast<double>(best_inliers) / n;
    if (w > 0.0) {
      const double p_fail = 1.0 - w * w * w;
      if (p_fail <= 1e-12) break;
      needed = std::min(params.ransac_iterations,
                        static_cast<int>(std::ceil(std::log(1e-3) / std::log(p_fail))) + 1);
    }
  }

  // A hypothesis near the truth but off by more than the threshold (the
  // prediction at the end of a fast turn, the rig slowing down, a few
  // pixels off everywhere) explains nothing to refine from, and in a wide
  // view of distant points three-point samples may not do better either:
  // refined on what it explains within a threshold four times wider (the
  // Huber weights hold the outliers down), then twice, it is brought in.
  // Only when the sampling found no consensus either: a frame that would
  // otherwise be lost; every other is estimated as before.
  if (best_inliers < params.min_inliers) {
    for (const Pose& T_ref_cur : hypotheses) {
      Pose T = T_ref_cur.inverse(Eigen::Isometry);
      bool refined_ok = true;
      for (const double widen : {4.0, 2.0}) {
        if (mark_inliers(rig, cs, T, widen * params.inlier_px, consensus) < std::max(6, params.min_inliers)) {
          refined_ok = false;
          break;
        }
        const Refinement refined = refine(rig, cs, consensus, T, params);
        if (!refined.ok) {
          refined_ok = false;
          break;
        }
        T = refined.T_cur_ref;
      }
      if (refined_ok && consider(T)) improve();
    }
  }

  // Refine on the consensus, take the inliers again under the refined motion, refine once more.
  Pose T = best;
  Refinement refined;
  std::vector<unsigned char> use(cs.size(), 0);
  for (int round = 0; round < 2; ++round) {
    if (mark_inliers(rig, cs, T, params.inlier_px, use) < std::max(3, params.min_inliers)) {
      out.status = MotionStatus::too_few_inliers;
      return out;
    }
    refined = refine(rig, cs, use, T, params);
    if (!refined.ok) {
      out.status = MotionStatus::degenerate;
      return out;
    }
    T = refined.T_cur_ref;
  }
  // Where the refined motion's errors say that the matches scatter more than
  // the threshold assumes, again at the wider threshold: it takes in what
  // the narrow one left out, a few more with each refinement, until none
  // changes (three rounds at most).
  const double inlier_px = inlier_threshold(rig, cs, T, params);
  if (inlier_px > params.inlier_px) {
    std::vector<unsigned char> wide;
    for (int round = 0; round < 3; ++round) {
      const std::vector<unsigned char> before = wide;
      mark_inliers(rig, cs, T, inlier_px, wide);
      if (wide == before) break;
      const Refinement r = refine(rig, cs, wide, T, params);
      if (!r.ok) break;
      refined = r;
      T = r.T_cur_ref;
    }
  }

  double sum2 = 0.0;
  Residuals r;
  const Motion final_motion(T);
  std::vector<double> depths;
  depths.reserve(cs.size());
  for (std::size_t i = 0; i < cs.size(); ++i) {
    if (residuals(rig, cs[i], final_motion, r) && error_px(r) < inlier_px) {
      out.inlier[i] = 1;
      ++out.inliers;
      sum2 += r.cur.squaredNorm() + r.ref.squaredNorm();
      depths.push_back(cs[i].point_ref.z());
    }
  }
  if (!depths.empty()) {
    const auto middle = depths.begin() + static_cast<std::ptrdiff_t>(depths.size() / 2);
    std::nth_element(depths.begin(), middle, depths.end());
    out.median_depth_m = *middle;
  }
  out.T_ref_cur = T.inverse(Eigen::Isometry);
  out.rms_px = out.inliers > 0 ? std::sqrt(sum2 / (6.0 * out.inliers)) : 0.0;
  if (out.inliers < params.min_inliers || out.inliers < params.min_inlier_ratio * n) {
    out.status = MotionStatus::too_few_inliers;
    return out;
  }
  const Eigen::LDLT<Matrix6> solver(refined.H);
  // Each correspondence enters the normal equations twice (its residual in
  // the current frame and in the reference), and each residual carries the
  // noise of two observations, that of the point's triangulation and that
  // of its sighting: counted once with both noises, its information is a
  // quarter of H's.
  const Matrix6 H_inverse = solver.solve(Matrix6::Identity());
  const Matrix6 covariance = H_inverse * (4.0 * params.pixel_sigma * params.pixel_sigma);
  if (!covariance.allFinite() || covariance.diagonal().minCoeff() < 0.0) {
    out.status = MotionStatus::degenerate;
    return out;
  }
  // H is of T_cur_ref <- se3_step(delta) * T_cur_ref, and then T_ref_cur <-
  // T_ref_cur * se3_step(delta)^-1: to first order the same covariance.
  // Reported with the noise the residuals show (each carries both
  // observations' noise, so their mean square is 2 sigma^2) rather than the
  // assumed one, which only sets the loss limit below: real images match
  // less precisely than renders, and a blurred frame less than a sharp one.
  const double residual2 = std::max(out.rms_px * out.rms_px, 0.5 * params.min_pixel_sigma * params.min_pixel_sigma);
  out.covariance = H_inverse * (2.0 * residual2);
  out.translation_sigma_m = std::sqrt(covariance.topLeftCorner<3, 3>().trace());
  out.rotation_sigma_deg = std::sqrt(covariance.bottomRightCorner<3, 3>().trace()) * 180.0 / M_PI;
  // Stereo's translation uncertainty grows with the square of the depth: the
  // limit is relative to the scene's depth, so that a hall or a tunnel is not
  // "lost" where a small room with the same evidence is not.
  out.status = out.translation_sigma_m <= params.max_sigma_depth_ratio * out.median_depth_m
                   ? MotionStatus::ok
                   : MotionStatus::uncertain;
  return out;
}

}  // namespace vodom
