// Evaluation metrics, following the KITTI odometry devkit for segment errors
// and Umeyama (Eigen::umeyama) for the ATE alignment.
#include "core/metrics.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <optional>

namespace vodom {

double rotation_angle_deg(const Eigen::Matrix3d& R) {
  const double c = std::clamp((R.trace() - 1.0) / 2.0, -1.0, 1.0);
  // acos loses precision near 0; atan2 of the skew part keeps it.
  const Eigen::Vector3d axis(R(2, 1) - R(1, 2), R(0, 2) - R(2, 0), R(1, 0) - R(0, 1));
  return std::atan2(0.5 * axis.norm(), c) * 180.0 / M_PI;
}

Pose interpolate(const Pose& a, const Pose& b, double s) {
  Pose T = Pose::Identity();
  const Eigen::Quaterniond qa(a.linear()), qb(b.linear());
  T.linear() = qa.slerp(s, qb).toRotationMatrix();
  T.translation() = (1.0 - s) * a.translation() + s * b.translation();
  return T;
}

Association associate_by_time(const Trajectory& groundtruth, const Trajectory& estimate,
                              std::int64_t max_gap_ns) {
  Association out;
  Trajectory gt = groundtruth;
  std::sort(gt.begin(), gt.end(), [](const auto& a, const auto& b) { return a.t_ns < b.t_ns; });
  for (const StampedPose& e : estimate) {
    auto upper = std::lower_bound(gt.begin(), gt.end(), e.t_ns,
                                  [](const StampedPose& p, std::int64_t t) { return p.t_ns < t; });
    std::optional<Pose> match;
    if (upper != gt.end() && upper->t_ns == e.t_ns) {
      match = upper->T;
    } else if (upper != gt.end() && upper != gt.begin()) {
      const auto lower = std::prev(upper);
      if (e.t_ns - lower->t_ns <= max_gap_ns && upper->t_ns - e.t_ns <= max_gap_ns) {
        const double s =
            static_cast<double>(e.t_ns - lower->t_ns) / static_cast<double>(upper->t_ns - lower->t_ns);
        match = interpolate(lower->T, upper->T, s);
      }
    }
    if (!match) {
      ++out.dropped;
      continue;
    }
    out.groundtruth.push_back(*match);
    out.estimate.push_back(e.T);
    out.t_ns.push_back(e.t_ns);
  }
  return out;
}

Association associate_by_index(const Trajectory& groundtruth, const Trajectory& estimate) {
  Association out;
  const std::size_t n = std::min(groundtruth.size(), estimate.size());
  for (std::size_t i = 0; i < n; ++i) {
    out.groundtruth.push_back(groundtruth[i].T);
    out.estimate.push_back(estimate[i].T);
    out.t_ns.push_back(estimate[i].t_ns);
  }
  out.dropped = static_cast<int>(estimate.size() - n);
  return out;
}

std::vector<double> default_segment_lengths(double path_length_m) {
  if (path_length_m >= 800.0) return {100, 200, 300, 400, 500, 600, 700, 800};
  if (path_length_m < 1.0) return {};
  // Step on a 1-2-5 ladder so that eight steps reach at most 80 % of the path.
  const double target = path_length_m / 10.0;
  double step = std::pow(10.0, std::floor(std::log10(target)));
  if (2 * step <= target) step *= 2;
  if (2.5 * step <= target) step *= 2.5;  // 2 -> 5
  std::vector<double> lengths;
  for (int k = 1; k <= 8; ++k) lengths.push_back(k * step);
  return lengths;
}

Stillness stillness_at(double fps) {
  Stillness s;
  s.step_m = 1e-3;
  s.step_deg = 0.1;
  s.min_frames = static_cast<std::size_t>(std::max(2.0, std::round(fps))) + 1;
  return s;
}

std::vector<StationSpan> find_stations(const std::vector<Pose>& groundtruth, const Stillness& still) {
  std::vector<StationSpan> stations;
  for (std::size_t i = 1; i < groundtruth.size(); ++i) {
    const Pose step = groundtruth[i - 1].inverse(Eigen::Isometry) * groundtruth[i];
    if (step.translation().norm() > still.step_m || rotation_angle_deg(step.rotation()) > still.step_deg) continue;
    if (!stations.empty() && stations.back().last == i - 1) {
      stations.back().last = i;
    } else {
      stations.push_back({i - 1, i});
    }
  }
  std::erase_if(stations, [&](const StationSpan& s) { return s.last - s.first + 1 < still.min_frames; });
  return stations;
}

Evaluation evaluate(const std::vector<Pose>& groundtruth_in, const std::vector<Pose>& estimate_in,
                    std::vector<double> lengths, const Stillness& still) {
  Evaluation ev;
  const std::size_t n = std::min(groundtruth_in.size(), estimate_in.size());
  ev.poses = static_cast<int>(n);
  if (n == 0) return ev;

  // Both relative to their first pose: the odometer starts at identity.
  std::vector<Pose> gt(n), est(n);
  for (std::size_t i = 0; i < n; ++i) {
    gt[i] = groundtruth_in[0].inverse() * groundtruth_in[i];
    est[i] = estimate_in[0].inverse() * estimate_in[i];
  }

  std::vector<double> distance(n, 0.0);
  for (std::size_t i = 1; i < n; ++i) {
    distance[i] = distance[i - 1] + (gt[i].translation() - gt[i - 1].translation()).norm();
  }
  ev.path_length_m = distance.back();

  // ATE after SE(3) alignment.
  Eigen::Matrix3Xd P_est(3, n), P_gt(3, n);
  for (std::size_t i = 0; i < n; ++i) {
    P_est.col(static_cast<Eigen::Index>(i)) = est[i].translation();
    P_gt.col(static_cast<Eigen::Index>(i)) = gt[i].translation();
  }
  Eigen::Matrix4d align = Eigen::Matrix4d::Identity();
  if (n >= 3) align = Eigen::umeyama(P_est, P_gt, false);
  if (!align.allFinite()) align = Eigen::Matrix4d::Identity();
  double ate = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d aligned =
        align.topLeftCorner<3, 3>() * est[i].translation() + align.topRightCorner<3, 1>();
    ate += (aligned - gt[i].translation()).squaredNorm();
    ev.max_drift_m = std::max(ev.max_drift_m, (est[i].translation() - gt[i].translation()).norm());
  }
  ev.ate_rmse_m = std::sqrt(ate / static_cast<double>(n));

  for (const StationSpan& s : find_stations(gt, still)) {
    StationError e;
    e.first = s.first;
    e.last = s.last;
    for (std::size_t i = s.first; i <= s.last; ++i) {
      e.position_m = std::max(e.position_m, (est[i].translation() - gt[i].translation()).norm());
      e.rotation_deg = std::max(e.rotation_deg, rotation_angle_deg(gt[i].rotation().transpose() * est[i].rotation()));
    }
    if (!ev.stations.empty()) {
      const std::size_t a = ev.stations.back().last;
      e.walk_m = (gt[s.last].translation() - gt[a].translation()).norm();
      const double walked = (est[s.last].translation() - est[a].translation()).norm();
      if (e.walk_m >= 1e-3) e.walk_error_pct = 100.0 * (walked / e.walk_m - 1.0);
    }
    ev.stations.push_back(e);
  }

  // RPE, one frame apart.
  if (n >= 2) {
    double t2 = 0.0, r2 = 0.0;
    for (std::size_t i = 1; i < n; ++i) {
      const Pose err = (est[i - 1].inverse() * est[i]).inverse() * (gt[i - 1].inverse() * gt[i]);
      t2 += err.translation().squaredNorm();
      const double a = rotation_angle_deg(err.linear());
      r2 += a * a;
    }
    ev.rpe_translation_rmse_m = std::sqrt(t2 / static_cast<double>(n - 1));
    ev.rpe_rotation_rmse_deg = std::sqrt(r2 / static_cast<double>(n - 1));
  }

  // KITTI segment errors.
  if (lengths.empty()) lengths = default_segment_lengths(ev.path_length_m);
  const std::size_t step = std::max<std::size_t>(1, n / 200);
  double t_sum = 0.0, r_sum = 0.0;
  int total = 0;
  for (double length : lengths) {
    SegmentError seg;
    seg.length_m = length;
    for (std::size_t first = 0; first < n; first += step) {
      // The first pose at least `length` further along (rounding forgiven).
      const auto it = std::lower_bound(distance.begin() + static_cast<std::ptrdiff_t>(first), distance.end(),
                                       distance[first] + length - 1e-9);
      if (it == distance.end()) break;
      const std::size_t last = static_cast<std::size_t>(it - distance.begin());
      const Pose delta_gt = gt[first].inverse() * gt[last];
      const Pose delta_est = est[first].inverse() * est[last];
      const Pose err = delta_est.inverse() * delta_gt;
      seg.translation_pct += 100.0 * err.translation().norm() / length;
      seg.rotation_deg_per_m += rotation_angle_deg(err.linear()) / length;
      ++seg.count;
    }
    if (seg.count == 0) continue;
    t_sum += seg.translation_pct;
    r_sum += seg.rotation_deg_per_m;
    total += seg.count;
    seg.translation_pct /= seg.count;
    seg.rotation_deg_per_m /= seg.count;
    ev.segments.push_back(seg);
  }
  if (total > 0) {
    ev.translation_error_pct = t_sum / total;
    ev.rotation_error_deg_per_m = r_sum / total;
  }

  ev.end_error_m = (est.back().translation() - gt.back().translation()).norm();
  ev.end_error_pct = ev.path_length_m > 1e-3 ? 100.0 * ev.end_error_m / ev.path_length_m : 0.0;
  ev.end_rotation_deg = rotation_angle_deg(gt.back().linear().transpose() * est.back().linear());
  return ev;
}

double percentile(std::vector<double> values, double q) {
  if (values.empty()) return 0.0;
  const double rank = std::ceil(std::clamp(q, 0.0, 1.0) * static_cast<double>(values.size()));
  const auto i = static_cast<std::size_t>(std::max(1.0, rank)) - 1;
  std::nth_element(values.begin(), values.begin() + static_cast<std::ptrdiff_t>(i), values.end());
  return values[i];
}

}  // namespace vodom
