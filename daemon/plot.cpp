// Trajectory plots drawn with OpenCV: a top view (x right, z forward of the
// first camera) and the height over the path, estimate in red, truth in green.
#include <algorithm>
#include <cmath>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "daemon/report.h"

namespace vodom {
namespace {

struct Panel {
  cv::Rect area;
  double x0, x1, y0, y1;  // data range
  cv::Point map(double x, double y) const {
    const double u = (x - x0) / (x1 - x0), v = (y - y0) / (y1 - y0);
    return {area.x + static_cast<int>(std::lround(u * area.width)),
            area.y + area.height - static_cast<int>(std::lround(v * area.height))};
  }
};

// A step of 1, 2 or 5 times a power of ten giving about `count` ticks over `span`.
double tick_step(double span, int count) {
  const double raw = span / count;
  const double power = std::pow(10.0, std::floor(std::log10(raw)));
  for (const double m : {1.0, 2.0, 5.0})
    if (m * power >= raw) return m * power;
  return 10.0 * power;
}

std::string tick_text(double value, double step) {
  char text[32];
  const int decimals = step >= 1 ? 0 : static_cast<int>(std::ceil(-std::log10(step) - 1e-9));
  std::snprintf(text, sizeof text, "%.*f", decimals, std::abs(value) < 1e-12 ? 0.0 : value);
  return text;
}

// The panel's box, a light grid with labelled ticks on both axes, and the axis names.
void frame_panel(cv::Mat& img, const Panel& p, const std::string& xlabel, const std::string& ylabel) {
  const cv::Scalar grid(225, 225, 225), ink(0, 0, 0);
  const int bottom = p.area.y + p.area.height, right = p.area.x + p.area.width;
  const double xstep = tick_step(p.x1 - p.x0, std::max(2, p.area.width / 100));
  for (double x = std::ceil(p.x0 / xstep) * xstep; x <= p.x1 + 1e-9 * xstep; x += xstep) {
    const int u = p.map(x, p.y0).x;
    cv::line(img, {u, p.area.y}, {u, bottom}, grid, 1);
    cv::line(img, {u, bottom}, {u, bottom + 5}, ink, 1);
    const std::string t = tick_text(x, xstep);
    int base = 0;
    const cv::Size size = cv::getTextSize(t, cv::FONT_HERSHEY_SIMPLEX, 0.4, 1, &base);
    cv::putText(img, t, {u - size.width / 2, bottom + 19}, cv::FONT_HERSHEY_SIMPLEX, 0.4, ink, 1, cv::LINE_AA);
  }
  const double ystep = tick_step(p.y1 - p.y0, std::max(2, p.area.height / 60));
  for (double y = std::ceil(p.y0 / ystep) * ystep; y <= p.y1 + 1e-9 * ystep; y += ystep) {
    const int v = p.map(p.x0, y).y;
    cv::line(img, {p.area.x, v}, {right, v}, grid, 1);
    cv::line(img, {p.area.x - 5, v}, {p.area.x, v}, ink, 1);
    const std::string t = tick_text(y, ystep);
    int base = 0;
    const cv::Size size = cv::getTextSize(t, cv::FONT_HERSHEY_SIMPLEX, 0.4, 1, &base);
    cv::putText(img, t, {p.area.x - 8 - size.width, v + 5}, cv::FONT_HERSHEY_SIMPLEX, 0.4, ink, 1, cv::LINE_AA);
  }
  cv::rectangle(img, p.area, cv::Scalar(80, 80, 80), 1);
  cv::putText(img, xlabel, {p.area.x + p.area.width / 2 - 20, bottom + 38}, cv::FONT_HERSHEY_SIMPLEX, 0.5, ink, 1,
              cv::LINE_AA);
  cv::putText(img, ylabel, {p.area.x, p.area.y - 8}, cv::FONT_HERSHEY_SIMPLEX, 0.5, ink, 1, cv::LINE_AA);
}

void draw_curve(cv::Mat& img, const Panel& p, const std::vector<cv::Point2d>& pts, const cv::Scalar& colour) {
  for (std::size_t i = 1; i < pts.size(); ++i) {
    cv::line(img, p.map(pts[i - 1].x, pts[i - 1].y), p.map(pts[i].x, pts[i].y), colour, 2, cv::LINE_AA);
  }
}

// Equal-aspect range around both curves.
void fit_equal(Panel& p, const std::vector<cv::Point2d>& a, const std::vector<cv::Point2d>& b) {
  double xmin = 1e300, xmax = -1e300, ymin = 1e300, ymax = -1e300;
  for (const auto* v : {&a, &b})
    for (const auto& q : *v) {
      xmin = std::min(xmin, q.x), xmax = std::max(xmax, q.x);
      ymin = std::min(ymin, q.y), ymax = std::max(ymax, q.y);
    }
  const double span = std::max({xmax - xmin, (ymax - ymin) * p.area.width / p.area.height, 0.1}) * 1.1;
  const double cx = 0.5 * (xmin + xmax), cy = 0.5 * (ymin + ymax);
  const double yspan = span * p.area.height / p.area.width;
  p.x0 = cx - span / 2, p.x1 = cx + span / 2, p.y0 = cy - yspan / 2, p.y1 = cy + yspan / 2;
}

}  // namespace

void plot_trajectories(const std::string& png_path, const std::vector<Pose>& groundtruth,
                       const std::vector<Pose>& estimate, const std::string& title, const std::vector<bool>& lost,
                       const std::vector<StationError>& stations) {
  const std::size_t n = std::min(groundtruth.size(), estimate.size());
  cv::Mat img(760, 1000, CV_8UC3, cv::Scalar(255, 255, 255));
  std::vector<cv::Point2d> top_gt, top_est, h_gt, h_est;
  double distance = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d g = (groundtruth[0].inverse() * groundtruth[i]).translation();
    const Eigen::Vector3d e = (estimate[0].inverse() * estimate[i]).translation();
    if (i > 0) {
      distance += (g - (groundtruth[0].inverse() * groundtruth[i - 1]).translation()).norm();
    }
    top_gt.emplace_back(g.x(), g.z());
    top_est.emplace_back(e.x(), e.z());
    h_gt.emplace_back(i, -g.y());  // camera y points down
    h_est.emplace_back(i, -e.y());
  }
  Panel top{cv::Rect(80, 50, 880, 480), 0, 1, 0, 1};
  fit_equal(top, top_gt, top_est);
  Panel height{cv::Rect(80, 590, 880, 120), 0, std::max<double>(1, n - 1), 0, 1};
  double lo = 1e300, hi = -1e300;
  for (const auto* v : {&h_gt, &h_est})
    for (const auto& q : *v) lo = std::min(lo, q.y), hi = std::max(hi, q.y);
  const double pad = std::max(0.05, 0.1 * (hi - lo));
  height.y0 = (n ? lo : 0) - pad;
  height.y1 = (n ? hi : 0) + pad;
  frame_panel(img, top, "x (m)", "top view: z (m) up  -  truth green, estimate red");
  frame_panel(img, height, "frame", "height -y (m)");
  draw_curve(img, top, top_gt, {40, 160, 40});
  draw_curve(img, top, top_est, {40, 40, 220});
  draw_curve(img, height, h_gt, {40, 160, 40});
  draw_curve(img, height, h_est, {40, 40, 220});
  int stations_drawn = 0;
  for (const StationError& s : stations) {
    if (s.last >= n) continue;
    cv::rectangle(img, cv::Rect(top.map(top_gt[s.last].x, top_gt[s.last].y) - cv::Point(6, 6), cv::Size(13, 13)),
                  {200, 90, 20}, 2);
    ++stations_drawn;
  }
  int lost_count = 0;
  for (std::size_t i = 0; i < std::min(n, lost.size()); ++i) {
    if (!lost[i]) continue;
    ++lost_count;
    for (const auto& [panel, point] : {std::pair{&top, top_est[i]}, std::pair{&height, h_est[i]}})
      cv::drawMarker(img, panel->map(point.x, point.y), {0, 0, 0}, cv::MARKER_CROSS, 9, 1);
  }
  char text[160];
  std::snprintf(text, sizeof text, "%s  (%zu poses, %.2f m, %d stations [], %d lost x)",
                title.c_str(), n, distance, stations_drawn, lost_count);
  cv::putText(img, text, {80, 25}, cv::FONT_HERSHEY_SIMPLEX, 0.6, {0, 0, 0}, 1, cv::LINE_AA);
  if (!cv::imwrite(png_path, img)) throw std::runtime_error(png_path + ": cannot write the plot");
}

}  // namespace vodom
