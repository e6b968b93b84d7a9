// Evaluation tables for the terminal and for scripts.
#include "daemon/report.h"

#include <cmath>
#include <cstdio>

namespace vodom {

nlohmann::json to_json(const Evaluation& ev) {
  nlohmann::json segments = nlohmann::json::array();
  for (const SegmentError& s : ev.segments) {
    segments.push_back({{"length_m", s.length_m},
                        {"count", s.count},
                        {"translation_pct", s.translation_pct},
                        {"rotation_deg_per_m", s.rotation_deg_per_m}});
  }
  nlohmann::json stations = nlohmann::json::array();
  for (const StationError& s : ev.stations) {
    stations.push_back({{"first", s.first},
                        {"last", s.last},
                        {"position_m", s.position_m},
                        {"rotation_deg", s.rotation_deg},
                        {"walk_m", s.walk_m},
                        {"walk_error_pct", s.walk_error_pct}});
  }
  return {{"poses", ev.poses},
          {"path_length_m", ev.path_length_m},
          {"translation_error_pct", ev.segments.empty() ? nlohmann::json() : nlohmann::json(ev.translation_error_pct)},
          {"rotation_error_deg_per_m", ev.segments.empty() ? nlohmann::json() : nlohmann::json(ev.rotation_error_deg_per_m)},
          {"segments", segments},
          {"ate_rmse_m", ev.ate_rmse_m},
          {"rpe_translation_rmse_m", ev.rpe_translation_rmse_m},
          {"rpe_rotation_rmse_deg", ev.rpe_rotation_rmse_deg},
          {"end_error_m", ev.end_error_m},
          {"end_error_pct", ev.end_error_pct},
          {"end_rotation_deg", ev.end_rotation_deg},
          {"max_drift_m", ev.max_drift_m},
          {"stations", stations}};
}

void print_evaluation(std::ostream& out, const Evaluation& ev) {
  char line[256];
  std::snprintf(line, sizeof line, "poses compared        %d\npath length           %.3f m\n", ev.poses,
                ev.path_length_m);
  out << line;
  if (ev.segments.empty()) {
    out << "segment errors        path too short (under 1 m): none\n";
  } else {
    out << "segment lengths (m)  ";
    for (const SegmentError& s : ev.segments) {
      std::snprintf(line, sizeof line, " %g", s.length_m);
      out << line;
    }
    out << '\n';
    std::snprintf(line, sizeof line,
                  "translational error   %.3f %%   (mean over %zu segment lengths)\n"
                  "rotational error      %.4f deg/m\n",
                  ev.translation_error_pct, ev.segments.size(), ev.rotation_error_deg_per_m);
    out << line;
  }
  std::snprintf(line, sizeof line,
                "ATE RMSE              %.4f m   (after SE(3) alignment)\n"
                "RPE per frame         %.5f m, %.4f deg (RMSE)\n"
                "end-point error       %.4f m = %.3f %% of the path\n"
                "final rotation error  %.4f deg\n"
                "largest drift         %.4f m\n",
                ev.ate_rmse_m, ev.rpe_translation_rmse_m, ev.rpe_rotation_rmse_deg, ev.end_error_m,
                ev.end_error_pct, ev.end_rotation_deg, ev.max_drift_m);
  out << line;
  if (ev.stations.empty()) return;
  // Where the truth stands still: the scans' stations.
  std::snprintf(line, sizeof line,
                "stations              %zu (where the truth stands still)\n"
                "  poses           largest error           walk from the one before\n",
                ev.stations.size());
  out << line;
  for (const StationError& s : ev.stations) {
    char poses[32];
    std::snprintf(poses, sizeof poses, "%zu-%zu", s.first, s.last);
    std::snprintf(line, sizeof line, "  %-14s  %8.2f mm %8.4f deg", poses, 1e3 * s.position_m, s.rotation_deg);
    out << line;
    if (s.walk_m > 0) {
      std::snprintf(line, sizeof line, "   %7.3f m, %+.3f %% long", s.walk_m, s.walk_error_pct);
      out << line;
    }
    out << '\n';
  }
}

std::string describe_rows(const RowAgreement& r) {
  char text[200];
  std::snprintf(text, sizeof text,
                "the cameras' rows differ by %.2f px at the image centre and up to %.2f px at its corners (%d matches)",
                std::abs(r.offset_px), r.worst_px, r.matches);
  return text;
}

std::string rows_problem(const RowAgreement& r) {
  char limit[16];
  std::snprintf(limit, sizeof limit, "%.1f", kRowsAgreePx);
  return describe_rows(r) + ", beyond the " + limit +
         " px a calibrated rig keeps: the cameras have moved since the calibration (a knock, a loose mount), "
         "which biases depths and poses; calibrate again (vodom calibrate)";
}

}  // namespace vodom
