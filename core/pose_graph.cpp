// Pose graph optimisation (core/pose_graph.h). Eigen's sparse LDLT solves
// the normal equations; the Jacobians are numeric (central differences of
// right increments), which for six-by-six blocks costs less code than the
// analytic ones and little in time (a day-like graph of 5 000 keyframes
// takes 200 ms, docs/architecture.md "Loop closure"). The poses'
// covariances are blocks of the inverse's entries on the factor's pattern
// (SparseInverse), which Eigen does not offer. Ceres would do the solve but
// would bring a heavy library into the daemon for one small problem.
#include "core/pose_graph.h"

#include <Eigen/SparseCholesky>
#include <Eigen/SparseCore>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <optional>

#include "core/stereo_motion.h"

namespace vodom {

namespace {

using Vector6 = Eigen::Matrix<double, 6, 1>;
using Matrix66 = Eigen::Matrix<double, 6, 6>;

Pose right_step(const Pose& T, const Vector6& delta) {
  Pose out = T * se3_step(delta);
  out.linear() = Eigen::Quaterniond(out.rotation()).normalized().toRotationMatrix();
  return out;
}

double cost_of(const PoseGraph& g) {
  double cost = 0;
  for (const PoseGraphEdge& e : g.edges) {
    const Vector6 r = edge_error(e, g.T_origin_node[static_cast<std::size_t>(e.from)],
                                 g.T_origin_node[static_cast<std::size_t>(e.to)]);
    cost += 0.5 * r.dot(e.information * r);
  }
  return cost;
}

}  // namespace

Vector6 edge_error(const PoseGraphEdge& edge, const Pose& T_from, const Pose& T_to) {
  const Pose E = edge.T_from_to.inverse(Eigen::Isometry) * T_from.inverse(Eigen::Isometry) * T_to;
  const Eigen::AngleAxisd aa(E.rotation());
  Vector6 r;
  r << E.translation(), aa.angle() * aa.axis();
  return r;
}

namespace {

// The normal equations of the free poses at the current ones: H delta = b,
// delta the right increments of the free poses, by `column`.
struct Normal {
  std::vector<int> column;  // per node: its first row, -1 where fixed
  int free = 0;
  Eigen::SparseMatrix<double> H;
  Eigen::VectorXd b;
};

Normal columns_of(const PoseGraph& g) {
  Normal out;
  out.column.assign(g.T_origin_node.size(), -1);
  for (std::size_t i = 0; i < g.T_origin_node.size(); ++i) {
    if (i >= g.fixed.size() || !g.fixed[i]) out.column[i] = 6 * out.free++;
  }
  return out;
}

void linearize(const PoseGraph& g, Normal& eq) {
  constexpr double kH = 1e-6;
  std::vector<Eigen::Triplet<double>> triplets;
  triplets.reserve(g.edges.size() * 4 * 36);
  eq.b = Eigen::VectorXd::Zero(6 * eq.free);
  for (const PoseGraphEdge& e : g.edges) {
    const Pose& Ti = g.T_origin_node[static_cast<std::size_t>(e.from)];
    const Pose& Tj = g.T_origin_node[static_cast<std::size_t>(e.to)];
    const Vector6 r = edge_error(e, Ti, Tj);
    Matrix66 J[2];
    for (int k = 0; k < 6; ++k) {
      Vector6 d = Vector6::Zero();
      d(k) = kH;
      J[0].col(k) = (edge_error(e, right_step(Ti, d), Tj) - edge_error(e, right_step(Ti, -d), Tj)) / (2 * kH);
      J[1].col(k) = (edge_error(e, Ti, right_step(Tj, d)) - edge_error(e, Ti, right_step(Tj, -d))) / (2 * kH);
    }
    const int c[2] = {eq.column[static_cast<std::size_t>(e.from)], eq.column[static_cast<std::size_t>(e.to)]};
    for (int a = 0; a < 2; ++a) {
      if (c[a] < 0) continue;
      eq.b.segment<6>(c[a]) -= J[a].transpose() * e.information * r;
      for (int bb = 0; bb < 2; ++bb) {
        if (c[bb] < 0) continue;
        const Matrix66 H = J[a].transpose() * e.information * J[bb];
        for (int row = 0; row < 6; ++row)
          for (int col = 0; col < 6; ++col) triplets.emplace_back(c[a] + row, c[bb] + col, H(row, col));
      }
    }
  }
  eq.H.resize(6 * eq.free, 6 * eq.free);
  eq.H.setFromTriplets(triplets.begin(), triplets.end());
}

}  // namespace

PoseGraphReport optimize_pose_graph(PoseGraph& g, int max_iterations) {
  PoseGraphReport report;
  const std::size_t n = g.T_origin_node.size();
  Normal eq = columns_of(g);
  report.initial_cost = report.final_cost = cost_of(g);
  if (eq.free == 0 || g.edges.empty()) {
    report.solved = true;
    return report;
  }
  for (int it = 0; it < max_iterations; ++it) {
    linearize(g, eq);
    const Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> solver(eq.H);
    if (solver.info() != Eigen::Success) return report;
    const Eigen::VectorXd delta = solver.solve(eq.b);
    if (solver.info() != Eigen::Success || !delta.allFinite()) return report;
    double largest = 0;
    for (std::size_t i = 0; i < n; ++i) {
      if (eq.column[i] < 0) continue;
      const Vector6 d = delta.segment<6>(eq.column[i]);
      g.T_origin_node[i] = right_step(g.T_origin_node[i], d);
      largest = std::max(largest, d.cwiseAbs().maxCoeff());
    }
    report.iterations = it + 1;
    if (largest < 1e-6) break;
  }
  report.final_cost = cost_of(g);
  report.solved = true;
  return report;
}

bool SparseInverse::compute(const Eigen::SparseMatrix<double>& L, const Eigen::VectorXd& D) {
  const int n = static_cast<int>(L.cols());
  start_.assign(static_cast<std::size_t>(n) + 1, 0);
  rows_.clear();
  lvalues_.clear();
  std::vector<std::pair<int, double>> col;
  for (int j = 0; j < n; ++j) {
    col.clear();
    for (Eigen::SparseMatrix<double>::InnerIterator it(L, j); it; ++it)
      if (it.row() > j) col.emplace_back(static_cast<int>(it.row()), it.value());
    std::sort(col.begin(), col.end());
    for (const auto& [r, v] : col) {
      rows_.push_back(r);
      lvalues_.push_back(v);
    }
    start_[static_cast<std::size_t>(j) + 1] = rows_.size();
  }
  z_.assign(rows_.size(), 0.0);
  diagonal_.assign(static_cast<std::size_t>(n), 0.0);
  std::vector<double> column;
  for (int j = n - 1; j >= 0; --j) {
    const std::size_t b = start_[static_cast<std::size_t>(j)], e = start_[static_cast<std::size_t>(j) + 1];
    column.assign(e - b, 0.0);
    for (std::size_t a = b; a < e; ++a) {
      double sum = 0;
      for (std::size_t k = b; k < e; ++k) {
        const std::optional<double> v = at(rows_[a], rows_[k]);
        if (!v) return false;
        sum += lvalues_[k] * *v;
      }
      column[a - b] = -sum;
    }
    double d = 1.0 / D(j);
    for (std::size_t k = b; k < e; ++k) d -= lvalues_[k] * column[k - b];
    std::copy(column.begin(), column.end(), z_.begin() + static_cast<std::ptrdiff_t>(b));
    diagonal_[static_cast<std::size_t>(j)] = d;
  }
  return true;
}

std::optional<double> SparseInverse::at(int r, int c) const {
  if (r == c) return diagonal_[static_cast<std::size_t>(r)];
  if (r < c) std::swap(r, c);
  const auto b = rows_.begin() + static_cast<std::ptrdiff_t>(start_[static_cast<std::size_t>(c)]);
  const auto e = rows_.begin() + static_cast<std::ptrdiff_t>(start_[static_cast<std::size_t>(c) + 1]);
  const auto it = std::lower_bound(b, e, r);
  if (it == e || *it != r) return std::nullopt;
  return z_[static_cast<std::size_t>(it - rows_.begin())];
}

std::optional<std::vector<Matrix6>> pose_graph_covariances(const PoseGraph& g) {
  Normal eq = columns_of(g);
  std::vector<Matrix6> out(g.T_origin_node.size(), Matrix6::Zero());
  if (eq.free == 0) return out;
  linearize(g, eq);
  const Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> solver(eq.H);
  if (solver.info() != Eigen::Success) return std::nullopt;
  // A part of the graph with nothing fixed leaves pivots at rounding level.
  const Eigen::VectorXd pivots = solver.vectorD();
  if (!(pivots.minCoeff() > 1e-12 * pivots.cwiseAbs().maxCoeff())) return std::nullopt;
  // Each free pose's block of H^-1, from the entries of the permuted
  // factor's inverse (P H P^-1 = L D L^T): row a of H is row P(a) there.
  SparseInverse inverse;
  const Eigen::SparseMatrix<double> L = solver.matrixL();
  if (!inverse.compute(L, pivots)) return std::nullopt;
  const auto& p = solver.permutationP().indices();
  for (std::size_t i = 0; i < out.size(); ++i) {
    const int c = eq.column[i];
    if (c < 0) continue;
    Matrix6 block;
    for (int r = 0; r < 6; ++r)
      for (int k = 0; k < 6; ++k) {
        const std::optional<double> v = inverse.at(p(c + r), p(c + k));
        if (!v) return std::nullopt;
        block(r, k) = *v;
      }
    if (!block.allFinite()) return std::nullopt;
    out[i] = 0.5 * (block + block.transpose());
  }
  return out;
}

}  // namespace vodom
