// Opening a frame source from its spelling on the command line or in the
// config: "v4l2", a sequence folder (vodom, KITTI, EuRoC) or "synthetic:SCENARIO".
#pragma once

#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>

#include "drivers/frame_source.h"

namespace vodom {

// Throws SourceError saying what is wrong (unknown scenario, unreadable
// folder, cameras not available).
std::unique_ptr<FrameSource> open_source_spec(const std::string& spec, cv::Size synthetic_size);

// "WIDTHxHEIGHT", at least 16x16; empty on a malformed text.
std::optional<cv::Size> parse_image_size(const std::string& text);

}  // namespace vodom
