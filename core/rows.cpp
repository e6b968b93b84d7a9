#include "core/rows.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

namespace vodom {

std::optional<RowAgreement> fit_row_agreement(const std::vector<RowSample>& samples, cv::Size size, double cx,
                                              double cy, int min_samples) {
  if (static_cast<int>(samples.size()) < std::max(min_samples, 3)) return std::nullopt;
  std::size_t left = 0, above = 0;
  for (const RowSample& s : samples) {
    left += s.x < cx;
    above += s.y < cy;
  }
  const std::size_t tenth = samples.size() / 10;
  if (left < tenth || samples.size() - left < tenth || above < tenth || samples.size() - above < tenth)
    return std::nullopt;
  std::vector<char> kept(samples.size(), 1);
  Eigen::Vector3d plane = Eigen::Vector3d::Zero();
  double spread = 0;
  int n = 0;
  for (int round = 0; round < 3; ++round) {
    Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    n = 0;
    for (std::size_t i = 0; i < samples.size(); ++i) {
      if (!kept[i]) continue;
      const Eigen::Vector3d a(1.0, samples[i].x - cx, samples[i].y - cy);
      A += a * a.transpose();
      b += a * samples[i].dy;
      ++n;
    }
    if (n < std::max(min_samples, 3)) return std::nullopt;
    plane = A.ldlt().solve(b);
    std::vector<double> residual(samples.size());
    for (std::size_t i = 0; i < samples.size(); ++i)
      residual[i] = std::abs(samples[i].dy - (plane(0) + plane(1) * (samples[i].x - cx) + plane(2) * (samples[i].y - cy)));
    std::vector<double> sorted = residual;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(sorted.size() / 2), sorted.end());
    spread = 1.4826 * sorted[sorted.size() / 2];
    const double limit = std::max(3.0 * spread, 0.05);
    for (std::size_t i = 0; i < samples.size(); ++i) kept[i] = residual[i] <= limit;
  }
  RowAgreement r;
  r.matches = n;
  r.offset_px = plane(0);
  r.per_px_x = plane(1);
  r.per_px_y = plane(2);
  r.spread_px = spread;
  for (const double x : {0.0, size.width - 1.0})
    for (const double y : {0.0, size.height - 1.0})
      r.worst_px = std::max(r.worst_px, std::abs(plane(0) + plane(1) * (x - cx) + plane(2) * (y - cy)));
  return r;
}

}  // namespace vodom
