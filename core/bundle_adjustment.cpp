// Levenberg-Marquardt over keyframe poses and points with the Schur complement.
#include "core/bundle_adjustment.h"

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <cmath>

namespace vodom {
namespace {

using Matrix63 = Eigen::Matrix<double, 6, 3>;
using Vector6 = Eigen::Matrix<double, 6, 1>;

double huber_cost(double e, double k) { return e <= k ? e * e : 2.0 * k * e - k * k; }

struct State {
  std::vector<Pose> T_kf_origin;
  std::vector<Eigen::Vector3d> points;
};

// Which points couple poses (seen from at least two keyframes), and their observations.
struct Structure {
  std::vector<std::vector<int>> by_point;
  std::vector<unsigned char> used;
  std::size_t used_observations = 0;
};

Structure structure_of(const BundleProblem& problem) {
  Structure s;
  s.by_point.resize(problem.points.size());
  for (std::size_t n = 0; n < problem.observations.size(); ++n) {
    s.by_point[static_cast<std::size_t>(problem.observations[n].point)].push_back(static_cast<int>(n));
  }
  s.used.assign(problem.points.size(), 0);
  for (std::size_t j = 0; j < problem.points.size(); ++j) {
    s.used[j] = s.by_point[j].size() >= 2;
    if (s.used[j]) s.used_observations += s.by_point[j].size();
  }
  return s;
}

// Total robust cost and squared error; observations behind the camera count as at the Huber limit.
double total_cost(const RectifiedRig& rig, const State& s, const std::vector<BundleObservation>& obs,
                  const std::vector<unsigned char>& used, double k, double& sum2) {
  double cost = 0.0;
  sum2 = 0.0;
  for (std::size_t n = 0; n < obs.size(); ++n) {
    if (!used[static_cast<std::size_t>(obs[n].point)]) continue;
    const Eigen::Vector3d q = s.T_kf_origin[static_cast<std::size_t>(obs[n].keyframe)] *
                              s.points[static_cast<std::size_t>(obs[n].point)];
    if (!(q.z() > 1e-6)) {
      cost += huber_cost(10 * k, k);
      continue;
    }
    const double e2 = (obs[n].observation - rig.project(q)).squaredNorm();
    sum2 += e2;
    cost += huber_cost(std::sqrt(obs[n].weight * e2), k);
  }
  return cost;
}

// The normal equations at a state, the points eliminated: S dp = b over the
// free poses (damped by lambda), and what is needed to back-substitute the points.
struct Reduced {
  Eigen::MatrixXd S;
  Eigen::VectorXd b;
  std::vector<Eigen::Matrix3d> Vinv;
  std::vector<Eigen::Vector3d> gx;
  std::vector<Matrix63> W;
};

Reduced reduce(const RectifiedRig& rig, const State& state, const BundleProblem& problem, const Structure& st,
               double huber_px, double lambda) {
  const int poses = static_cast<int>(problem.T_origin_kf.size());
  const int free = poses - problem.fixed;
  const std::size_t n_points = problem.points.size();
  const auto dim = static_cast<Eigen::Index>(6 * free);
  Reduced red;
  red.W.assign(problem.observations.size(), Matrix63::Zero());
  std::vector<Matrix6> U(static_cast<std::size_t>(poses), Matrix6::Zero());
  std::vector<Vector6> gp(static_cast<std::size_t>(poses), Vector6::Zero());
  std::vector<Eigen::Matrix3d> V(n_points, Eigen::Matrix3d::Zero());
  red.gx.assign(n_points, Eigen::Vector3d::Zero());
  for (std::size_t n = 0; n < problem.observations.size(); ++n) {
    const BundleObservation& o = problem.observations[n];
    const auto i = static_cast<std::size_t>(o.keyframe);
    const auto j = static_cast<std::size_t>(o.point);
    if (!st.used[j]) continue;
    const Pose& T = state.T_kf_origin[i];
    const Eigen::Vector3d q = T * state.points[j];
    if (!(q.z() > 1e-6)) continue;
    const Eigen::Vector3d r = o.observation - rig.project(q);
    const double e = std::sqrt(o.weight) * r.norm();
    const double w = o.weight * (e <= huber_px ? 1.0 : huber_px / e);
    const Matrix36 Jpose = pose_jacobian(rig, q);
    const Eigen::Matrix3d Jx = rig.project_jacobian(q) * T.rotation();
    V[j].noalias() += w * Jx.transpose() * Jx;
    red.gx[j].noalias() += w * Jx.transpose() * r;
    if (o.keyframe >= problem.fixed) {
      U[i].noalias() += w * Jpose.transpose() * Jpose;
      gp[i].noalias() += w * Jpose.transpose() * r;
      red.W[n].noalias() = w * Jpose.transpose() * Jx;
    }
  }

  // Reduced camera system over the free poses.
  red.S = Eigen::MatrixXd::Zero(dim, dim);
  red.b = Eigen::VectorXd::Zero(dim);
  for (int i = problem.fixed; i < poses; ++i) {
    const auto a = static_cast<Eigen::Index>(6 * (i - problem.fixed));
    Matrix6 Ui = U[static_cast<std::size_t>(i)];
    Ui.diagonal() *= 1.0 + lambda;
    Ui.diagonal().array() += 1e-9;
    red.S.block<6, 6>(a, a) += Ui;
    red.b.segment<6>(a) += gp[static_cast<std::size_t>(i)];
  }
  red.Vinv.assign(n_points, Eigen::Matrix3d::Zero());
  for (std::size_t j = 0; j < n_points; ++j) {
    if (!st.used[j]) continue;
    Eigen::Matrix3d Vj = V[j];
    Vj.diagonal() *= 1.0 + lambda;
    Vj.diagonal().array() += 1e-9;
    red.Vinv[j] = Vj.inverse();
    for (const int na : st.by_point[j]) {
      const BundleObservation& oa = problem.observations[static_cast<std::size_t>(na)];
      if (oa.keyframe < problem.fixed) continue;
      const auto a = static_cast<Eigen::Index>(6 * (oa.keyframe - problem.fixed));
      const Matrix63 WaVinv = red.W[static_cast<std::size_t>(na)] * red.Vinv[j];
      red.b.segment<6>(a) -= WaVinv * red.gx[j];
      for (const int nb : st.by_point[j]) {
        const BundleObservation& ob = problem.observations[static_cast<std::size_t>(nb)];
        if (ob.keyframe < problem.fixed) continue;
        const auto c = static_cast<Eigen::Index>(6 * (ob.keyframe - problem.fixed));
        red.S.block<6, 6>(a, c) -= WaVinv * red.W[static_cast<std::size_t>(nb)].transpose();
      }
    }
  }
  return red;
}

State state_of(const BundleProblem& problem) {
  State state;
  for (const Pose& T : problem.T_origin_kf) state.T_kf_origin.push_back(T.inverse(Eigen::Isometry));
  state.points = problem.points;
  return state;
}

}  // namespace

BundleReport bundle_adjust(const RectifiedRig& rig, BundleProblem& problem, int iterations, double huber_px) {
  BundleReport report;
  const int poses = static_cast<int>(problem.T_origin_kf.size());
  const int free = poses - problem.fixed;
  const std::size_t n_points = problem.points.size();
  if (free <= 0 || n_points == 0) return report;
  const Structure st = structure_of(problem);
  if (st.used_observations == 0) return report;

  State state = state_of(problem);
  double sum2 = 0.0;
  double cost = total_cost(rig, state, problem.observations, st.used, huber_px, sum2);
  report.initial_rms_px = std::sqrt(sum2 / (3.0 * static_cast<double>(st.used_observations)));
  report.final_rms_px = report.initial_rms_px;

  double lambda = 1e-4;
  for (int it = 0; it < iterations; ++it) {
    ++report.iterations;
    const Reduced red = reduce(rig, state, problem, st, huber_px, lambda);
    const Eigen::LDLT<Eigen::MatrixXd> solver(red.S);
    if (solver.info() != Eigen::Success) break;
    const Eigen::VectorXd dp = solver.solve(red.b);
    if (!dp.allFinite()) break;

    State trial = state;
    for (int i = problem.fixed; i < poses; ++i) {
      const Vector6 d = dp.segment<6>(6 * (i - problem.fixed));
      Pose& T = trial.T_kf_origin[static_cast<std::size_t>(i)];
      T = se3_step(d) * T;
      T.linear() = Eigen::Quaterniond(T.rotation()).normalized().toRotationMatrix();
    }
    for (std::size_t j = 0; j < n_points; ++j) {
      if (!st.used[j]) continue;
      Eigen::Vector3d rhs = red.gx[j];
      for (const int na : st.by_point[j]) {
        const BundleObservation& oa = problem.observations[static_cast<std::size_t>(na)];
        if (oa.keyframe < problem.fixed) continue;
        rhs -= red.W[static_cast<std::size_t>(na)].transpose() * dp.segment<6>(6 * (oa.keyframe - problem.fixed));
      }
      trial.points[j] += red.Vinv[j] * rhs;
    }
    double trial_sum2 = 0.0;
    const double trial_cost = total_cost(rig, trial, problem.observations, st.used, huber_px, trial_sum2);
    if (trial_cost < cost) {
      const bool converged = cost - trial_cost < 1e-6 * cost;
      state = std::move(trial);
      cost = trial_cost;
      sum2 = trial_sum2;
      report.improved = true;
      lambda = std::max(1e-7, lambda / 3.0);
      if (converged) break;
    } else {
      lambda *= 4.0;
      if (lambda > 1e3) break;
    }
  }
  report.final_rms_px = std::sqrt(sum2 / (3.0 * static_cast<double>(st.used_observations)));
  if (report.improved) {
    for (int i = problem.fixed; i < poses; ++i) {
      problem.T_origin_kf[static_cast<std::size_t>(i)] =
          state.T_kf_origin[static_cast<std::size_t>(i)].inverse(Eigen::Isometry);
    }
    for (std::size_t j = 0; j < n_points; ++j) {
      if (st.used[j]) problem.points[j] = state.points[j];
    }
  }
  return report;
}

Eigen::MatrixXd bundle_information(const RectifiedRig& rig, const BundleProblem& problem, double huber_px) {
  const int free = static_cast<int>(problem.T_origin_kf.size()) - problem.fixed;
  if (free <= 0 || problem.points.empty()) return {};
  const Structure st = structure_of(problem);
  return reduce(rig, state_of(problem), problem, st, huber_px, 0.0).S;
}

}  // namespace vodom
