// Human-readable and JSON forms of evaluation results.
#pragma once

#include <ostream>
#include <string>

#include <nlohmann/json.hpp>

#include "core/metrics.h"
#include "core/rows.h"

namespace vodom {

nlohmann::json to_json(const Evaluation& evaluation);
void print_evaluation(std::ostream& out, const Evaluation& evaluation);

// How the cameras' rows agree (core/rows.h), for people: "the cameras' rows
// differ by 0.04 px at the image centre and up to 0.09 px at its corners
// (1830 matches)".
std::string describe_rows(const RowAgreement& r);
// What a user is told where the rows disagree, and what to do.
std::string rows_problem(const RowAgreement& r);

// Top view and height profile of the estimated and true trajectories
// (index-aligned, both relative to their first pose). `lost` (empty, or one
// flag per pose) marks the frames the odometer lost, as black crosses on the
// estimate; `stations` (Evaluation::stations, where the truth stands still)
// are marked as blue squares. Throws std::runtime_error when the file
// cannot be written.
void plot_trajectories(const std::string& png_path, const std::vector<Pose>& groundtruth,
                       const std::vector<Pose>& estimate, const std::string& title,
                       const std::vector<bool>& lost = {}, const std::vector<StationError>& stations = {});

}  // namespace vodom
