// A pose graph (docs/architecture.md, "Loop closure"): keyframe poses joined
// by measured relative poses with their information, solved by
// Gauss-Newton on Eigen's sparse Cholesky factorisation.
#pragma once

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
