// The pose graph on a walk with known truth: odometry that drifts (every
// step 1 % long and turned 0.2 deg) and one loop constraint from the last
// pose back to the first. Closed, the drift is spread along the loop: every
// pose comes nearer the truth, the fixed one does not move, and a graph
// whose edges already agree is left as it is. The poses' covariances: along
// an open chain, each step's uncertainty added to the last one's carried
// along; closed, they shrink, most at the far end of the loop. They come
// from the inverse's entries on the factor's pattern alone, which are the
// dense inverse's.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <Eigen/SparseCholesky>
#include <cmath>
#include <cstdint>
#include <optional>
#include <vector>

#include "core/metrics.h"
#include "core/pose_graph.h"
#include "core/types.h"

namespace vodom {
namespace {

Pose yawed(double x, double z, double yaw) {
  Pose T = Pose::Identity();
  T.linear() = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitY()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(x, 0, z);
  return T;
}

// 24 poses around a circle of 3 m, each looking along the walk.
std::vector<Pose> circle() {
  std::vector<Pose> truth;
  for (int i = 0; i < 24; ++i) {
    const double a = 2 * M_PI * i / 24.0;
    truth.push_back(yawed(3 * std::sin(a), 3 - 3 * std::cos(a), a));
  }
  return truth;
}

Matrix6 information(double sigma_m, double sigma_rad) {
  Matrix6 info = Matrix6::Zero();
  info.diagonal() << Eigen::Vector3d::Constant(1 / (sigma_m * sigma_m)),
      Eigen::Vector3d::Constant(1 / (sigma_rad * sigma_rad));
  return info;
}

// The odometry of `truth` with a bias, chained from the first pose.
PoseGraph drifting_graph(const std::vector<Pose>& truth) {
  PoseGraph g;
  g.T_origin_node.push_back(truth[0]);
  for (std::size_t i = 1; i < truth.size(); ++i) {
    Pose step = truth[i - 1].inverse(Eigen::Isometry) * truth[i];
    step.translation() *= 1.01;
    step.linear() = Eigen::AngleAxisd(0.2 * M_PI / 180, Eigen::Vector3d::UnitY()).toRotationMatrix() * step.linear();
    g.T_origin_node.push_back(g.T_origin_node.back() * step);
    g.edges.push_back({static_cast<int>(i - 1), static_cast<int>(i), step, information(0.01, 0.002)});
  }
  g.fixed.assign(truth.size(), false);
  g.fixed[0] = true;
  return g;
}

double largest_error_m(const std::vector<Pose>& truth, const std::vector<Pose>& poses) {
  double worst = 0;
  for (std::size_t i = 0; i < truth.size(); ++i)
    worst = std::max(worst, (truth[i].translation() - poses[i].translation()).norm());
  return worst;
}

TEST(PoseGraph, ALoopConstraintSpreadsTheDriftAlongTheLoop) {
  const std::vector<Pose> truth = circle();
  PoseGraph g = drifting_graph(truth);
  const double before = largest_error_m(truth, g.T_origin_node);
  const Pose first = g.T_origin_node.front();
  // The last pose seen again from the first, as a closure measures it.
  g.edges.push_back({0, static_cast<int>(truth.size() - 1), truth.front().inverse(Eigen::Isometry) * truth.back(),
                     information(0.001, 0.0002)});
  const PoseGraphReport report = optimize_pose_graph(g);
  ASSERT_TRUE(report.solved);
  const double after = largest_error_m(truth, g.T_origin_node);
  const double end_after = (truth.back().translation() - g.T_origin_node.back().translation()).norm();
  std::printf("[ figures  ] pose graph: largest error %.1f mm before, %.1f mm after (end %.2f mm), cost %.1f -> %.3f "
              "in %d iterations\n",
              1e3 * before, 1e3 * after, 1e3 * end_after, report.initial_cost, report.final_cost, report.iterations);
  // The drift (0.2 deg a step) bends the open chain by 27 cm; closed, what
  // is left is mostly the scale error (1 % of a loop of 18.8 m) spread
  // over it: measured 59.7 mm (bound: plus half).
  EXPECT_GT(before, 0.2);
  EXPECT_LT(after, 0.09);
  EXPECT_LT(end_after, 0.003);
  EXPECT_LT(report.final_cost, 0.05 * report.initial_cost);
  EXPECT_TRUE(g.T_origin_node.front().isApprox(first, 1e-12));
}

TEST(PoseGraph, EdgesThatAgreeMoveNothing) {
  const std::vector<Pose> truth = circle();
  PoseGraph g = drifting_graph(truth);
  const std::vector<Pose> chained = g.T_origin_node;
  const PoseGraphReport report = optimize_pose_graph(g);
  ASSERT_TRUE(report.solved);
  EXPECT_LT(report.initial_cost, 1e-12);
  EXPECT_LT(largest_error_m(chained, g.T_origin_node), 1e-9);
}

// The position part of a covariance: its trace, square metres.
double position_variance(const Matrix6& c) { return c.topLeftCorner<3, 3>().trace(); }

TEST(PoseGraph, CovariancesAreTheChainsOpenAndShrinkWhenTheLoopCloses) {
  const std::vector<Pose> truth = circle();
  PoseGraph g = drifting_graph(truth);
  const auto open = pose_graph_covariances(g);
  ASSERT_TRUE(open);
  ASSERT_EQ(open->size(), truth.size());
  // The first holds the gauge: exactly known. Each later one: the one
  // before carried by the step (first order), plus the step's own.
  EXPECT_EQ((*open)[0], Matrix6::Zero());
  Matrix6 chained = Matrix6::Zero();
  double worst = 0;
  for (std::size_t i = 1; i < truth.size(); ++i) {
    const PoseGraphEdge& e = g.edges[i - 1];
    const Matrix6 carry = adjoint(e.T_from_to.inverse(Eigen::Isometry));
    chained = carry * chained * carry.transpose() + e.information.inverse();
    worst = std::max(worst, ((*open)[i] - chained).cwiseAbs().maxCoeff() / chained.cwiseAbs().maxCoeff());
  }
  EXPECT_LT(worst, 1e-6);

  g.edges.push_back({0, static_cast<int>(truth.size() - 1), truth.front().inverse(Eigen::Isometry) * truth.back(),
                     information(0.001, 0.0002)});
  ASSERT_TRUE(optimize_pose_graph(g).solved);
  const auto closed = pose_graph_covariances(g);
  ASSERT_TRUE(closed);
  std::size_t largest = 0;
  for (std::size_t i = 1; i < truth.size(); ++i) {
    EXPECT_LT(position_variance((*closed)[i]), position_variance((*open)[i])) << i;
    EXPECT_GT((*closed)[i].ldlt().vectorD().minCoeff(), 0.0) << i;  // positive definite
    if (position_variance((*closed)[i]) > position_variance((*closed)[largest])) largest = i;
  }
  const double end_mm = 1e3 * std::sqrt(position_variance(closed->back()));
  std::printf("[ figures  ] pose graph covariances: end %.2f mm open, %.2f mm closed; the largest at pose %zu of %zu, "
              "%.2f mm\n",
              1e3 * std::sqrt(position_variance(open->back())), end_mm, largest, truth.size(),
              1e3 * std::sqrt(position_variance((*closed)[largest])));
  // The end is measured from the first by the closure (1 mm a coordinate):
  // within sqrt(3) mm, whatever the chain says. The least known pose is
  // half-way round.
  EXPECT_LT(end_mm, std::sqrt(3.0) + 1e-9);
  EXPECT_GE(largest, truth.size() / 2 - 3);
  EXPECT_LE(largest, truth.size() / 2 + 3);
  // Nothing to know of a graph without a fixed pose.
  g.fixed.assign(truth.size(), false);
  EXPECT_FALSE(pose_graph_covariances(g));
}


// The inverse's entries on a factor's pattern, against the dense inverse:
// a matrix of the shape a pose graph's normal equations have (a chain of
// 6x6 blocks, and blocks far apart joined by loops), permuted by the
// factorisation's own ordering.
TEST(SparseInverse, IsTheDenseInverseOnTheFactorsPattern) {
  constexpr int kBlocks = 40, kN = 6 * kBlocks;
  std::vector<Eigen::Triplet<double>> triplets;
  std::uint32_t state = 12345;
  auto uniform = [&] {
    state = state * 1664525u + 1013904223u;
    return static_cast<double>(state >> 8) / static_cast<double>(1u << 24) - 0.5;
  };
  // Each coupling adds J^T J for a random J across two blocks: symmetric,
  // positive semi-definite; the diagonal makes it definite.
  auto couple = [&](int a, int b) {
    Eigen::Matrix<double, 6, 12> J;
    for (int r = 0; r < 6; ++r)
      for (int c = 0; c < 12; ++c) J(r, c) = uniform();
    const Eigen::Matrix<double, 12, 12> H = J.transpose() * J;
    const int at[2] = {6 * a, 6 * b};
    for (int i = 0; i < 12; ++i)
      for (int k = 0; k < 12; ++k) triplets.emplace_back(at[i / 6] + i % 6, at[k / 6] + k % 6, H(i, k));
  };
  for (int b = 0; b + 1 < kBlocks; ++b) couple(b, b + 1);
  couple(0, kBlocks - 1);
  couple(5, 30);
  couple(12, 20);
  for (int i = 0; i < kN; ++i) triplets.emplace_back(i, i, 0.5);
  Eigen::SparseMatrix<double> A(kN, kN);
  A.setFromTriplets(triplets.begin(), triplets.end());
  const Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt(A);
  ASSERT_EQ(ldlt.info(), Eigen::Success);
  SparseInverse inverse;
  const Eigen::SparseMatrix<double> L = ldlt.matrixL();
  ASSERT_TRUE(inverse.compute(L, ldlt.vectorD()));
  const Eigen::MatrixXd dense = Eigen::MatrixXd(A).inverse();
  const auto& p = ldlt.permutationP().indices();
  double worst = 0;
  int compared = 0;
  // Every entry of A's pattern (each coupled block whole) and the diagonal.
  for (int c = 0; c < kN; ++c) {
    for (Eigen::SparseMatrix<double>::InnerIterator it(A, c); it; ++it) {
      const std::optional<double> z = inverse.at(p(static_cast<int>(it.row())), p(c));
      ASSERT_TRUE(z) << it.row() << ", " << c;
      worst = std::max(worst, std::abs(*z - dense(it.row(), c)));
      ++compared;
    }
  }
  const double scale = dense.cwiseAbs().maxCoeff();
  EXPECT_GT(compared, 36 * (3 * kBlocks));
  EXPECT_LT(worst, 1e-9 * scale) << worst << " against entries up to " << scale;
  // The factor of a matrix that is not symmetric positive definite would
  // not do; a lower factor whose pattern is not closed cannot be inverted
  // on it, and says so.
  Eigen::SparseMatrix<double> open(3, 3);
  open.insert(1, 0) = 0.5;
  open.insert(2, 0) = 0.5;  // (2, 1) would be filled in by elimination
  for (int i = 0; i < 3; ++i) open.insert(i, i) = 1.0;
  EXPECT_FALSE(inverse.compute(open, Eigen::Vector3d::Ones()));
}

}  // namespace
}  // namespace vodom
