#include "register/registration.h"

#include <Eigen/Eigenvalues>
#include <Eigen/QR>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <open3d/geometry/KDTreeFlann.h>
#include <open3d/geometry/PointCloud.h>
#include <open3d/pipelines/registration/GlobalOptimization.h>
#include <open3d/pipelines/registration/PoseGraph.h>
#include <open3d/pipelines/registration/Registration.h>
#include <open3d/pipelines/registration/RobustKernel.h>
#include <open3d/pipelines/registration/TransformationEstimation.h>
#include <open3d/utility/Logging.h>
#include <stdexcept>

namespace vodom::reg {

namespace o3 = open3d::geometry;
namespace o3r = open3d::pipelines::registration;

constexpr int kLevels = 3;
constexpr double kPi = 3.14159265358979323846;

struct PreparedScan::Levels {
  std::array<std::shared_ptr<o3::PointCloud>, kLevels> cloud;  // 0 the finest
  std::array<double, kLevels> voxel{};
  std::shared_ptr<o3::KDTreeFlann> finest_tree, coarsest_tree;
  std::vector<bool> patch;  // finest level: the point's neighbourhood is a patch of surface
  double mean_range_m = 1.0;
};

namespace {

double level_voxel(const Options& o, int level) { return o.voxel_m * std::pow(2.5, level); }

// How far a correspondence may reach at a level: the coarsest takes the
// prior's error, the finer ones two of their voxels.
double level_distance(const Options& o, int level) {
  return level == kLevels - 1 ? std::max(o.start_distance_m, 2.0 * level_voxel(o, level)) : 2.0 * level_voxel(o, level);
}

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

// Adjoint of T for twists ordered (rotation, translation).
Matrix6d adjoint(const Pose& T) {
  Matrix6d A = Matrix6d::Zero();
  A.topLeftCorner<3, 3>() = T.linear();
  A.bottomRightCorner<3, 3>() = T.linear();
  A.bottomLeftCorner<3, 3>() = skew(T.translation()) * T.linear();
  return A;
}

// The eigen-directions of an information matrix (normalised per
// correspondence, rotations scaled by the lever arm) that carry less than
// the share: returned, and removed from `information`.
// `free_basis`, when given, gets the removed eigen-directions as twists
// (rotation, translation), one per column.
std::vector<Direction> unconstrained_directions(Matrix6d& information, double count, double lever_m, double share,
                                                Eigen::Matrix<double, 6, Eigen::Dynamic>* free_basis = nullptr) {
  std::vector<Direction> out;
  if (free_basis) free_basis->resize(6, 0);
  if (count <= 0) {
    information.setZero();
    return out;
  }
  Matrix6d D = Matrix6d::Identity();
  D.topLeftCorner<3, 3>() *= 1.0 / lever_m;  // rotation in metres at the lever arm
  const Matrix6d scaled = D * information * D / count;
  Eigen::SelfAdjointEigenSolver<Matrix6d> eigen(0.5 * (scaled + scaled.transpose()));
  Eigen::Matrix<double, 6, 1> kept = eigen.eigenvalues();
  for (int i = 0; i < 6; ++i) {
    if (kept(i) >= share) continue;
    kept(i) = 0;
    const Eigen::Matrix<double, 6, 1> v = eigen.eigenvectors().col(i);
    Direction d;
    d.rotation = v.head<3>().squaredNorm() > v.tail<3>().squaredNorm();
    d.axis = (d.rotation ? v.head<3>() : v.tail<3>()).normalized();
    // One sign for a direction: its largest component positive.
    int largest = 0;
    d.axis.cwiseAbs().maxCoeff(&largest);
    if (d.axis(largest) < 0) d.axis = -d.axis;
    if (free_basis) {
      // As a pure turn or a pure shift: over a long slide, the small part of
      // the other kind in the eigenvector would turn or shift the scan too.
      Eigen::Matrix<double, 6, 1> pure = Eigen::Matrix<double, 6, 1>::Zero();
      (d.rotation ? pure.head<3>() : pure.tail<3>()) = d.axis;
      free_basis->conservativeResize(6, free_basis->cols() + 1);
      free_basis->col(free_basis->cols() - 1) = pure;
    }
    out.push_back(d);
  }
  if (free_basis && free_basis->cols() > 1) {
    // Orthonormal columns, for the projections.
    const Eigen::HouseholderQR<Eigen::Matrix<double, 6, Eigen::Dynamic>> qr(*free_basis);
    const Eigen::Index k = free_basis->cols();
    *free_basis = qr.householderQ() * Eigen::Matrix<double, 6, Eigen::Dynamic>::Identity(6, k);
  }
  const Matrix6d projected = eigen.eigenvectors() * kept.asDiagonal() * eigen.eigenvectors().transpose();
  const Matrix6d D_inverse = D.inverse();
  information = D_inverse * projected * D_inverse * count;
  return out;
}

// Whether each point's neighbourhood is a patch of surface. Far from the
// scanner its rings are further apart than the neighbourhood is wide: there
// a point's neighbours lie along one ring and its normal turns freely about
// it. Such normals would make up constraints the surfaces do not give.
std::vector<bool> surface_patches(const o3::PointCloud& cloud, const o3::KDTreeFlann& tree, double radius) {
  std::vector<bool> patch(cloud.points_.size(), false);
  std::vector<int> index;
  std::vector<double> distance2;
  for (std::size_t k = 0; k < cloud.points_.size(); ++k) {
    if (tree.SearchHybrid(cloud.points_[k], radius, 30, index, distance2) < 6) continue;
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (const int i : index) mean += cloud.points_[static_cast<std::size_t>(i)];
    mean /= static_cast<double>(index.size());
    Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
    for (const int i : index) {
      const Eigen::Vector3d d = cloud.points_[static_cast<std::size_t>(i)] - mean;
      covariance += d * d.transpose();
    }
    const Eigen::Vector3d l = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(covariance, Eigen::EigenvaluesOnly).eigenvalues();
    // Spread in two directions (not a line), flat in the third.
    patch[k] = l(1) > 0.1 * l(2) && l(0) < 0.1 * l(1);
  }
  return patch;
}

Pose pose_of(const Eigen::Matrix4d& m) {
  Pose T = Pose::Identity();
  T.matrix() = m;
  // Re-orthonormalise: the graph's poses come back with rounding.
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(m.topLeftCorner<3, 3>(), Eigen::ComputeFullU | Eigen::ComputeFullV);
  T.linear() = svd.matrixU() * svd.matrixV().transpose();
  return T;
}

// A pose difference as a twist (rotation vector, translation), the
// rotation scaled to metres at the lever arm, and back.
using Twist = Eigen::Matrix<double, 6, 1>;

Twist twist_of(const Pose& D, double lever_m) {
  const Eigen::AngleAxisd aa(D.linear());
  Twist xi;
  xi << aa.angle() * aa.axis() * lever_m, D.translation();
  return xi;
}

Pose pose_of(const Twist& xi, double lever_m) {
  Pose D = Pose::Identity();
  const Eigen::Vector3d w = xi.head<3>() / lever_m;
  if (w.norm() > 0) D.linear() = Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix();
  D.translation() = xi.tail<3>();
  return D;
}

double rotation_deg(const Eigen::Matrix3d& R) {
  return Eigen::AngleAxisd(R).angle() * 180.0 / kPi;
}

}  // namespace

std::string Direction::text() const {
  char s[96];
  std::snprintf(s, sizeof s, "%s (%.2f, %.2f, %.2f)", rotation ? "about" : "along", axis.x(), axis.y(), axis.z());
  return s;
}

PreparedScan::PreparedScan(const std::vector<Eigen::Vector3d>& points, const Options& options) {
  if (!(options.voxel_m > 0)) throw std::invalid_argument("the voxel size must be positive");
  auto l = std::make_shared<Levels>();
  o3::PointCloud full;
  full.points_ = points;
  double sum = 0;
  for (const Eigen::Vector3d& p : points) sum += p.squaredNorm();
  l->mean_range_m = points.empty() ? 1.0 : std::max(0.5, std::sqrt(sum / static_cast<double>(points.size())));
  for (int level = 0; level < kLevels; ++level) {
    l->voxel[static_cast<std::size_t>(level)] = level_voxel(options, level);
    auto cloud = full.VoxelDownSample(level_voxel(options, level));
    cloud->EstimateNormals(o3::KDTreeSearchParamHybrid(2.5 * level_voxel(options, level), 30));
    l->cloud[static_cast<std::size_t>(level)] = cloud;
  }
  l->finest_tree = std::make_shared<o3::KDTreeFlann>(*l->cloud[0]);
  l->patch = surface_patches(*l->cloud[0], *l->finest_tree, 2.5 * level_voxel(options, 0));
  l->coarsest_tree = std::make_shared<o3::KDTreeFlann>(*l->cloud[kLevels - 1]);
  levels = l;
}

std::size_t PreparedScan::size(int level) const { return levels->cloud[static_cast<std::size_t>(level)]->points_.size(); }

double overlap(const PreparedScan& a, const PreparedScan& b, const Pose& T_a_b, const Options& options) {
  const auto& source = *b.levels->cloud[kLevels - 1];
  if (source.points_.empty()) return 0.0;
  const double reach = 2.0 * level_voxel(options, kLevels - 1);
  std::vector<int> index(1);
  std::vector<double> distance2(1);
  std::size_t near = 0;
  for (const Eigen::Vector3d& p : source.points_) {
    if (a.levels->coarsest_tree->SearchKNN(Eigen::Vector3d(T_a_b * p), 1, index, distance2) == 1 &&
        distance2[0] <= reach * reach)
      ++near;
  }
  return static_cast<double>(near) / static_cast<double>(source.points_.size());
}

PairResult register_pair(const PreparedScan& a, const PreparedScan& b, const Pose& T_a_b_start,
                         const Options& options) {
  PairResult r;
  r.T_a_b_start = T_a_b_start;
  if (a.size(0) < 100 || b.size(0) < 100) {
    r.problem = "too few points";
    return r;
  }
  Eigen::Matrix4d T = T_a_b_start.matrix();
  o3r::RegistrationResult icp;
  for (int level = kLevels - 1; level >= 0; --level) {
    const double reach = level_distance(options, level);
    const auto& target = *a.levels->cloud[static_cast<std::size_t>(level)];
    const auto& source = *b.levels->cloud[static_cast<std::size_t>(level)];
    // Tukey's weight ends at the reach: a far pair of points is no evidence.
    icp = o3r::RegistrationICP(source, target, reach, T,
                               o3r::TransformationEstimationPointToPlane(std::make_shared<o3r::TukeyLoss>(reach)),
                               o3r::ICPConvergenceCriteria(1e-8, 1e-8, level == 0 ? 60 : 40));
    T = icp.transformation_;
  }
  r.T_a_b = pose_of(T);
  r.fitness = icp.fitness_;
  r.rmse_m = icp.inlier_rmse_;
  if (icp.fitness_ < options.min_fitness) {
    char text[128];
    std::snprintf(text, sizeof text, "ICP fitness %.2f, below %.2f", icp.fitness_, options.min_fitness);
    r.problem = text;
    return r;
  }
  // The point-to-plane information at the finest level, in b's frame:
  // residual n_a . (T p - q) moved by a perturbation T exp(xi) of b.
  const auto& source = *b.levels->cloud[0];
  const auto& target = *a.levels->cloud[0];
  const double reach = level_distance(options, 0);
  Matrix6d information = Matrix6d::Zero();
  double count = 0, squares = 0;
  std::vector<int> index(1);
  std::vector<double> distance2(1);
  const Eigen::Matrix3d R_t = r.T_a_b.linear().transpose();
  for (const Eigen::Vector3d& p : source.points_) {
    if (a.levels->finest_tree->SearchKNN(Eigen::Vector3d(r.T_a_b * p), 1, index, distance2) != 1 ||
        distance2[0] > reach * reach || !a.levels->patch[static_cast<std::size_t>(index[0])])
      continue;
    const Eigen::Vector3d& n_a = target.normals_[static_cast<std::size_t>(index[0])];
    const double residual = n_a.dot(r.T_a_b * p - target.points_[static_cast<std::size_t>(index[0])]);
    squares += residual * residual;
    const Eigen::Vector3d n = R_t * n_a;
    Eigen::Matrix<double, 6, 1> J;
    J << p.cross(n), n;
    information += J * J.transpose();
    count += 1;
  }
  // Open3D's RMSE is of point-to-point distances (half a voxel's spacing):
  // the residuals ICP minimised are these, along the normals.
  r.rmse_m = count > 0 ? std::sqrt(squares / count) : 0.0;
  Eigen::Matrix<double, 6, Eigen::Dynamic> basis;
  const double lever = b.levels->mean_range_m;
  std::vector<Direction> free =
      unconstrained_directions(information, count, lever, options.unconstrained_share, &basis);
  if (basis.cols() > 0) {
    // Where the geometry fixes nothing, ICP slid wherever it ended: the pair
    // takes the start's pose along those directions instead, so that the
    // graph sees no difference there (with one, the frames' rotation would
    // carry part of it into the directions that are fixed).
    const Twist xi = twist_of(r.T_a_b.inverse() * T_a_b_start, lever);  // the start, seen from the result
    r.T_a_b = r.T_a_b * pose_of(Twist(basis * (basis.transpose() * xi)), lever);
  }
  // Report them in a's frame.
  for (Direction& d : free) d.axis = r.T_a_b.linear() * d.axis;
  r.unconstrained = free;
  // Weight: the residuals' own spread, and at most a thousand independent
  // correspondences (neighbouring points' errors are not independent).
  const double sigma = std::max(r.rmse_m, 1e-3);
  r.information = information * (std::min(count, 1000.0) / std::max(count, 1.0)) / (sigma * sigma);
  r.registered = true;
  return r;
}

Result register_scans(const std::vector<ScanInput>& scans, const Options& options) {
  open3d::utility::SetVerbosityLevel(open3d::utility::VerbosityLevel::Error);
  Result result;
  const int n = static_cast<int>(scans.size());
  result.scans.resize(scans.size());
  if (options.fix < 0 || options.fix >= n) throw std::invalid_argument("the fixed scan is not one of the scans");
  if (!scans[static_cast<std::size_t>(options.fix)].prior)
    throw std::invalid_argument("the fixed scan " + scans[static_cast<std::size_t>(options.fix)].name + " has no pose");
  std::vector<std::shared_ptr<const PreparedScan>> prepared(scans.size());
  for (int i = 0; i < n; ++i) {
    const ScanInput& s = scans[static_cast<std::size_t>(i)];
    ScanResult& out = result.scans[static_cast<std::size_t>(i)];
    if (!s.prior) {
      out.problem = "no pose for it";
      continue;
    }
    out.prior = out.refined = *s.prior;
    if (s.points.size() < 100) {
      out.problem = "too few points (" + std::to_string(s.points.size()) + ")";
      continue;
    }
    prepared[static_cast<std::size_t>(i)] = std::make_shared<const PreparedScan>(s.points, options);
  }
  auto T_between = [&](int a, int b) { return scans[static_cast<std::size_t>(a)].prior->inverse() * *scans[static_cast<std::size_t>(b)].prior; };

  // The pairs: those that overlap from the priors, each scan with those it
  // overlaps most.
  struct Candidate {
    int a, b;
    double overlap;
  };
  std::vector<Candidate> candidates;
  for (int a = 0; a < n; ++a) {
    for (int b = a + 1; b < n; ++b) {
      if (!prepared[static_cast<std::size_t>(a)] || !prepared[static_cast<std::size_t>(b)]) continue;
      const Pose T = T_between(a, b);
      const double o = std::min(overlap(*prepared[static_cast<std::size_t>(a)], *prepared[static_cast<std::size_t>(b)], T, options),
                                overlap(*prepared[static_cast<std::size_t>(b)], *prepared[static_cast<std::size_t>(a)], T.inverse(), options));
      if (o >= options.min_overlap) candidates.push_back({a, b, o});
    }
  }
  std::sort(candidates.begin(), candidates.end(), [](const Candidate& x, const Candidate& y) { return x.overlap > y.overlap; });
  std::vector<int> pairs_of(scans.size(), 0);
  for (const Candidate& c : candidates) {
    // A pair is taken while either scan still wants partners.
    if (pairs_of[static_cast<std::size_t>(c.a)] >= options.max_pairs_per_scan &&
        pairs_of[static_cast<std::size_t>(c.b)] >= options.max_pairs_per_scan)
      continue;
    PairResult p = register_pair(*prepared[static_cast<std::size_t>(c.a)], *prepared[static_cast<std::size_t>(c.b)],
                                 T_between(c.a, c.b), options);
    p.a = c.a;
    p.b = c.b;
    p.overlap = c.overlap;
    if (p.registered) {
      ++pairs_of[static_cast<std::size_t>(c.a)];
      ++pairs_of[static_cast<std::size_t>(c.b)];
    }
    result.pairs.push_back(std::move(p));
  }

  // The pose graph: one node per scan with a pose, ICP edges, and the
  // odometer's steps between consecutive scans.
  o3r::PoseGraph graph;
  std::map<int, int> node_of;
  for (int i = 0; i < n; ++i) {
    if (!scans[static_cast<std::size_t>(i)].prior) continue;
    node_of[i] = static_cast<int>(graph.nodes_.size());
    graph.nodes_.emplace_back(scans[static_cast<std::size_t>(i)].prior->matrix());
  }
  for (const PairResult& p : result.pairs) {
    if (!p.registered) continue;
    graph.edges_.emplace_back(node_of.at(p.b), node_of.at(p.a), p.T_a_b.matrix(), p.information, false);
  }
  int previous = -1;
  for (int i = 0; i < n; ++i) {
    if (!scans[static_cast<std::size_t>(i)].prior) continue;
    if (previous >= 0) {
      const Pose T = T_between(previous, i);
      const double step = T.translation().norm();
      const double st = options.prior_sigma_m + options.prior_sigma_per_m * step;
      const double sr = (options.prior_sigma_deg + options.prior_sigma_deg_per_m * step) * kPi / 180.0;
      Matrix6d information = Matrix6d::Zero();
      information.diagonal() << 1 / (sr * sr), 1 / (sr * sr), 1 / (sr * sr), 1 / (st * st), 1 / (st * st), 1 / (st * st);
      graph.edges_.emplace_back(node_of.at(i), node_of.at(previous), T.matrix(), information, false);
    }
    previous = i;
  }
  if (graph.nodes_.size() > 1) {
    o3r::GlobalOptimizationOption option(0.05, 0.25, 1.0, node_of.at(options.fix));
    o3r::GlobalOptimizationConvergenceCriteria criteria;
    // The edges' information runs to 1e10: the defaults' absolute limits
    // (a right-hand side below 1e-6) would stop it far from the minimum.
    criteria.max_iteration_ = 200;
    criteria.min_right_term_ = 0;
    criteria.min_relative_increment_ = 1e-12;
    criteria.min_relative_residual_increment_ = 1e-12;
    criteria.min_residual_ = 0;
    o3r::GlobalOptimization(graph, o3r::GlobalOptimizationLevenbergMarquardt(), criteria, option);
  }

  for (int i = 0; i < n; ++i) {
    ScanResult& out = result.scans[static_cast<std::size_t>(i)];
    if (!scans[static_cast<std::size_t>(i)].prior) continue;
    out.refined = pose_of(graph.nodes_[static_cast<std::size_t>(node_of.at(i))].pose_);
    if (i == options.fix) out.refined = out.prior;  // exactly, not to rounding
    out.correction_mm = 1e3 * (out.refined.translation() - out.prior.translation()).norm();
    out.correction_deg = rotation_deg(out.prior.linear().transpose() * out.refined.linear());
    // What its pairs leave free, in its own frame, then in the poses' frame.
    Matrix6d information = Matrix6d::Zero();
    double pairs = 0;
    for (const PairResult& p : result.pairs) {
      if (!p.registered || (p.a != i && p.b != i)) continue;
      pairs += 1;
      if (out.fitness < p.fitness) {
        out.fitness = p.fitness;
        out.rmse_m = p.rmse_m;
        out.overlap = p.overlap;
      }
      if (p.b == i) {
        information += p.information;
      } else {
        const Matrix6d A = adjoint(p.T_a_b.inverse());
        information += A.transpose() * p.information * A;
      }
    }
    if (pairs == 0) {
      if (out.problem.empty())
        out.problem = "no registered pair: placed by the odometer's steps from the scans before and after it";
      continue;
    }
    out.registered = true;
    // The share is judged per unit of weight, as for a pair.
    const double weight = information.bottomRightCorner<3, 3>().trace();
    Eigen::Matrix<double, 6, Eigen::Dynamic> basis;
    std::vector<Direction> free =
        unconstrained_directions(information, weight, prepared[static_cast<std::size_t>(i)]->levels->mean_range_m,
                                 options.unconstrained_share, &basis);
    if (basis.cols() > 0) {
      // Along what the geometry leaves free, the odometer's pose stands:
      // the part of the correction along it is taken back.
      const double lever = prepared[static_cast<std::size_t>(i)]->levels->mean_range_m;
      const Twist xi = twist_of(out.prior.inverse() * out.refined, lever);  // the correction, in the scan's frame
      out.refined = out.prior * pose_of(Twist(xi - basis * (basis.transpose() * xi)), lever);
      out.correction_mm = 1e3 * (out.refined.translation() - out.prior.translation()).norm();
      out.correction_deg = rotation_deg(out.prior.linear().transpose() * out.refined.linear());
    }
    for (Direction& d : free) d.axis = out.refined.linear() * d.axis;
    out.unconstrained = free;
  }
  result.prepared = std::move(prepared);
  return result;
}

}  // namespace vodom::reg
