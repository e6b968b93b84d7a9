// The sequence tests' judgement of a trajectory.
#include "tests/support/accuracy.h"

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <cmath>
#include <iomanip>
#include <sstream>

#include "core/metrics.h"

namespace vodom::test {
namespace {

std::vector<Pose> relative_to_first(const std::vector<Pose>& poses) {
  std::vector<Pose> out;
  if (poses.empty()) return out;
  const Pose first_inverse = poses.front().inverse(Eigen::Isometry);
  out.reserve(poses.size());
  for (const Pose& T : poses) out.push_back(first_inverse * T);
  return out;
}

// Signed angle of the steps' rotations about `axis` (in the first frame), summed.
double turned_deg(const std::vector<Pose>& relative, const Eigen::Vector3d& axis) {
  double sum = 0.0;
  for (std::size_t i = 1; i < relative.size(); ++i) {
    const Eigen::AngleAxisd step(relative[i].rotation() * relative[i - 1].rotation().transpose());
    sum += step.angle() * step.axis().dot(axis);
  }
  return sum * 180.0 / M_PI;
}

}  // namespace

PathErrors path_errors(const std::vector<Pose>& truth, const std::vector<Pose>& estimate,
                       const Eigen::Vector3d& vertical) {
  PathErrors e;
  if (truth.size() != estimate.size() || truth.size() < 2) return e;
  const std::vector<Pose> gt = relative_to_first(truth), est = relative_to_first(estimate);
  const Evaluation evaluation = evaluate(truth, estimate);
  e.path_length_m = evaluation.path_length_m;
  e.ate_m = evaluation.ate_rmse_m;
  for (std::size_t i = 0; i < gt.size(); ++i) {
    e.max_position_m = std::max(e.max_position_m, (est[i].translation() - gt[i].translation()).norm());
    e.max_rotation_deg =
        std::max(e.max_rotation_deg, rotation_angle_deg(gt[i].rotation().transpose() * est[i].rotation()));
  }
  {
    Eigen::Matrix3Xd from(3, static_cast<Eigen::Index>(est.size())), to(3, static_cast<Eigen::Index>(gt.size()));
    for (std::size_t i = 0; i < est.size(); ++i) {
      from.col(static_cast<Eigen::Index>(i)) = est[i].translation();
      to.col(static_cast<Eigen::Index>(i)) = gt[i].translation();
    }
    const Eigen::Matrix4d S = Eigen::umeyama(from, to, true);
    // Umeyama divides by the spread of `from`: a frozen estimate has none.
    e.scale = S.allFinite() ? S.block<3, 1>(0, 0).norm() : 0.0;
    const double spread = (from.colwise() - from.rowwise().mean()).squaredNorm();
    if (!(spread > 1e-18)) e.scale = 0.0;
  }
  e.end_position_m = (est.back().translation() - gt.back().translation()).norm();
  e.end_rotation_deg = rotation_angle_deg(gt.back().rotation().transpose() * est.back().rotation());
  const Eigen::Vector3d axis = vertical.normalized();
  e.turned_truth_deg = turned_deg(gt, axis);
  e.turned_estimate_deg = turned_deg(est, axis);

  // Stations: [first, last] runs where the truth does not move, as the
  // evaluation found them (a rendered truth's stillness).
  const std::vector<StationError>& stations = evaluation.stations;
  e.stations = static_cast<int>(stations.size());
  for (std::size_t k = 0; k < stations.size(); ++k) {
    const std::size_t first = stations[k].first, last = stations[k].last;
    for (std::size_t i = first; i <= last; ++i) {
      const Pose moved = est[first].inverse(Eigen::Isometry) * est[i];
      e.hold_position_m = std::max(e.hold_position_m, moved.translation().norm());
      e.hold_rotation_deg = std::max(e.hold_rotation_deg, rotation_angle_deg(moved.rotation()));
    }
    if (k == 0) continue;
    const std::size_t a = stations[k - 1].last, c = last;
    const Pose est_step = est[a].inverse(Eigen::Isometry) * est[c];
    const Pose gt_step = gt[a].inverse(Eigen::Isometry) * gt[c];
    e.station_position_m = std::max(e.station_position_m, (est_step.translation() - gt_step.translation()).norm());
    e.station_rotation_deg =
        std::max(e.station_rotation_deg, rotation_angle_deg(gt_step.rotation().transpose() * est_step.rotation()));
  }
  return e;
}

std::vector<std::string> violations(const PathErrors& e, const Bounds& b) {
  std::vector<std::string> out;
  auto judge = [&](const char* name, double value, const std::optional<double>& bound) {
    if (!bound) return;
    std::ostringstream line;
    line << std::setprecision(4) << name << " " << value;
    if (!(value <= *bound)) {
      line << " exceeds its bound " << *bound;
      out.push_back(line.str());
    } else if (value < b.floor_share * *bound) {
      line << " is below " << b.floor_share << " of its bound " << *bound
           << " (the reference method changed?)";
      out.push_back(line.str());
    }
  };
  judge("largest position error (m)", e.max_position_m, b.max_position_m);
  judge("largest rotation error (deg)", e.max_rotation_deg, b.max_rotation_deg);
  judge("ATE (m)", e.ate_m, b.ate_m);
  judge("end position error (m)", e.end_position_m, b.end_position_m);
  judge("end rotation error (deg)", e.end_rotation_deg, b.end_rotation_deg);
  judge("error of the angle turned (deg)", std::abs(e.turned_estimate_deg - e.turned_truth_deg), b.turned_deg);
  if (b.scale_tolerance) {
    const double off = std::abs(e.scale - b.scale_centre);
    if (!(off <= *b.scale_tolerance)) {
      std::ostringstream line;
      line << std::setprecision(6) << "scale " << e.scale << " is more than " << *b.scale_tolerance << " off "
           << b.scale_centre;
      out.push_back(line.str());
    }
  }
  judge("largest station-to-station position error (m)", e.station_position_m, b.station_position_m);
  judge("largest station-to-station rotation error (deg)", e.station_rotation_deg, b.station_rotation_deg);
  judge("largest movement while standing (m)", e.hold_position_m, b.hold_position_m);
  judge("largest turn while standing (deg)", e.hold_rotation_deg, b.hold_rotation_deg);
  return out;
}

std::vector<Pose> frozen(const std::vector<Pose>& truth) {
  return std::vector<Pose>(truth.size(), truth.empty() ? Pose::Identity() : truth.front());
}

std::vector<Pose> drifting(const std::vector<Pose>& truth, const Eigen::Vector3d& vertical) {
  std::vector<Pose> out;
  if (truth.empty()) return out;
  const std::vector<Pose> gt = relative_to_first(truth);
  const Eigen::Vector3d axis = vertical.normalized();
  out.push_back(truth.front());
  Pose T = Pose::Identity();
  for (std::size_t i = 1; i < gt.size(); ++i) {
    Pose step = gt[i - 1].inverse(Eigen::Isometry) * gt[i];
    const double length = step.translation().norm();
    // About the vertical as this odometer sees it.
    const Eigen::Vector3d axis_here = T.rotation().transpose() * axis;
    step.translation() *= 1.01;
    step.linear() = Eigen::AngleAxisd(0.1 * M_PI / 180.0 * length, axis_here).toRotationMatrix() * step.linear();
    T = T * step;
    out.push_back(truth.front() * T);
  }
  return out;
}

std::string describe(const PathErrors& e) {
  std::ostringstream out;
  out << std::fixed << std::setprecision(4) << "path " << e.path_length_m << " m, largest error "
      << 1e3 * e.max_position_m << " mm / " << e.max_rotation_deg << " deg, ATE " << 1e3 * e.ate_m
      << " mm, end " << 1e3 * e.end_position_m << " mm / " << e.end_rotation_deg << " deg, scale "
      << std::setprecision(5) << e.scale << std::setprecision(4) << ", turned "
      << e.turned_estimate_deg << " deg (truth " << e.turned_truth_deg << ")";
  if (e.stations > 0) {
    out << ", " << e.stations << " stations: between them " << 1e3 * e.station_position_m << " mm / "
        << e.station_rotation_deg << " deg, standing " << 1e3 * e.hold_position_m << " mm / "
        << e.hold_rotation_deg << " deg";
  }
  return out.str();
}

}  // namespace vodom::test
