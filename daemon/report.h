// Human-readable and JSON forms of evaluation results.
#pragma once

#include <ostream>
#include <string>

#include <nlohmann/json.hpp>

#include "core/metrics.h"

namespace vodom {

nlohmann::json to_json(const Evaluation& evaluation);
void print_evaluation(std::ostream& out, const Evaluation& evaluation);

// Top view and height profile of the estimated and true trajectories
// (index-aligned, both relative to their first pose). `lost` (empty, or one
// flag per pose) marks the frames the odometer lost, as black crosses on the
// estimate; the stations of the truth (where it stands still for a second
// or more) are marked as blue squares. Throws std::runtime_error when the
// file cannot be written.
void plot_trajectories(const std::string& png_path, const std::vector<Pose>& groundtruth,
                       const std::vector<Pose>& estimate, const std::string& title,
                       const std::vector<bool>& lost = {}, double fps = 20.0);

}  // namespace vodom
