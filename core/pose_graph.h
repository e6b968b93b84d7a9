// A pose graph (docs/architecture.md, "Loop closure"): keyframe poses joined
// by measured relative poses with their information, solved by
// Gauss-Newton on Eigen's sparse Cholesky factorisation.
#pragma once

#include <Eigen/SparseCore>
#include <cstddef>
#include <optional>
#include <vector>

#include "core/types.h"

namespace vodom {

struct PoseGraphEdge {
  int from = 0, to = 0;
  Pose T_from_to = Pose::Identity();        // measured: T_from^-1 * T_to
  Matrix6 information = Matrix6::Identity();  // of the error (translation, rotation) in `to`'s frame
};

struct PoseGraph {
  std::vector<Pose> T_origin_node;
  std::vector<bool> fixed;  // held where they are; at least one per connected part
  std::vector<PoseGraphEdge> edges;
};

struct PoseGraphReport {
  int iterations = 0;
  double initial_cost = 0, final_cost = 0;  // sum of squared Mahalanobis errors, halved
  bool solved = false;  // false: the normal equations were singular (a part with nothing fixed)
};

// The entries of the inverse of a sparse symmetric matrix A = L D L^T on
// the pattern of its factor L (lower, unit diagonal, column-major) and the
// diagonal, without the rest of the inverse: the Takahashi recursion, from
// the last column to the first; for column j with the rows S below its
// diagonal,
//   Z(i,j) = -sum_{k in S} L(k,j) Z(i,k)   for i in S,
//   Z(j,j) = 1/D(j) - sum_{k in S} L(k,j) Z(k,j).
// Every Z(i,k) it needs is on the pattern already (a factor's pattern is
// closed under elimination: two rows of one column meet in the later
// column), so the work is the sum over the columns of |S|^2 — linear in
// the poses of a chain with a few loops, where one solve per pose (six
// right-hand sides each) is quadratic: seconds for a day's 5 000
// keyframes. The pattern includes A's own, so every block of A is there.
class SparseInverse {
 public:
  // False if an entry the recursion needs is not on the pattern (not a
  // factor's pattern).
  bool compute(const Eigen::SparseMatrix<double>& L, const Eigen::VectorXd& D);
  // Z(r, c) = Z(c, r), where it lies on the pattern or the diagonal.
  std::optional<double> at(int r, int c) const;

 private:
  std::vector<std::size_t> start_;  // per column: its first entry in rows_
  std::vector<int> rows_;           // below the diagonal, sorted per column
  std::vector<double> lvalues_, z_, diagonal_;
};

// The error of an edge at the given poses: translation and rotation vector
// of T_from_to^-1 * T_from^-1 * T_to.
Eigen::Matrix<double, 6, 1> edge_error(const PoseGraphEdge& edge, const Pose& T_from, const Pose& T_to);

// Moves the free poses to minimise the summed squared errors; stops when a
// step moves no pose by more than a micrometre and a microradian.
PoseGraphReport optimize_pose_graph(PoseGraph& graph, int max_iterations = 10);

// The covariance of each pose (of its right increment, translation then
// rotation, as the edges' errors) at the graph's current poses, relative
// to the fixed ones (zero for those): the blocks of the inverse of the
// normal equations' matrix, to first order. Empty where they are singular.
std::optional<std::vector<Matrix6>> pose_graph_covariances(const PoseGraph& graph);

}  // namespace vodom
