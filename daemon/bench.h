// `vodom bench`: the odometry's own speed, profile against profile, on the
// same decoded frames in one run.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/calibration.h"
#include "core/types.h"
#include "drivers/synthetic.h"

namespace vodom {

struct ProfileFigures {
  std::string profile;
  int frames = 0;
  double fps = 0;  // frames / total time in Odometer::track and finish
  double p50_ms = 0, p99_ms = 0, max_ms = 0;
  // The same split by what a frame did: those that made a keyframe (which
  // also describe the place, look for a loop and adjust the window), the
  // others, and those among the first that closed a loop.
  struct Share {
    int frames = 0;
    double p50_ms = 0, p99_ms = 0, max_ms = 0;
  };
  Share keyframe, other, closure;
  // Every frame's time to its pose (Odometer::track, before the keyframe's
  // work that Odometer::finish does): what vodomd's camera-to-pose latency
  // adds up from.
  Share to_pose;
  double first_frame_ms = 0;  // builds the rectification maps and buffers; not in the figures above
  double peak_rss_mb = 0;     // the odometer's peak resident memory, beyond the frames held
  double features = 0;        // mean features tracked into each frame
  int map_keyframes = 0;      // kept at the end (Odometer::map_keyframes)
  double map_mb = 0;          // their memory
  int lost = 0;
  std::vector<double> fps_rounds;  // fps of every round, in order; the figures above are the median round's
};

// Runs each profile in a child process of its own (so that its peak memory is
// its own) over `frames`, already decoded, `rounds` times, the profiles taking
// turns: a machine whose speed drifts (a shared host) then slows every profile
// alike, and the median round of each is reported. Throws std::runtime_error
// when a child fails.
std::vector<ProfileFigures> bench_profiles(const std::vector<StereoFrame>& frames,
                                           const StereoCalibration& calibration,
                                           const std::vector<std::string>& profiles, int rounds = 1);

// Renders the first `frames` frames of `options` into a vodom sequence at
// `out_dir` in a child process.
// OpenCV's thread pool, once started, is not there in a process forked after
// it (its parallel loops run on one thread), so the bench, which forks a child
// per profile, must not start it: the rendering, which does, runs in a child
// of its own. Throws std::runtime_error with the child's message.
void render_in_child(const synth::SynthOptions& options, const std::string& out_dir, int frames);

// {"frames":N,"size":[W,H],"rounds":R,"profiles":{NAME:{...,"fps_rounds":[...]}},
//  "ratio":default/seed fps (the median of the rounds' ratios) or null}
nlohmann::ordered_json bench_json(const std::vector<ProfileFigures>& figures, cv::Size size);

// `vodom bench --graph N`: what a loop closure costs on a map of N
// keyframes. The graph is made in the bench, as the keyframe method makes
// it (docs/architecture.md, "Loop closure"): keyframes 0.2 m apart, each
// measured from the one before, and closures to places walked before. Shape "day": a walk of 500 keyframes
// (100 m) back to the first station, again and again, closing three loops
// there and four to the room walked 200 keyframes before; shape "laps":
// one room of 200 keyframes round and round, a closure every 5 keyframes
// to the lap before. The steps are measured 1 % long and turning 0.01°
// too far about the vertical, so the walk drifts as an odometer's does,
// and are given that much uncertainty; the closures measure the truth,
// to 1 mm and 0.05°.
struct GraphFigures {
  std::string shape;
  int keyframes = 0, edges = 0, closures = 0, iterations = 0;
  double solve_ms = 0, covariances_ms = 0;  // the median round's
  double error_before_mm = 0, error_after_mm = 0;  // the largest keyframe position error from the truth
  double closed_before_mm = 0, closed_after_mm = 0;  // the closures' largest misfit in position
  double sigma_far_mm = 0;  // the largest position sigma the covariances give (about the fixed first keyframe)
  std::vector<double> solve_rounds, covariance_rounds;
};

// Solves and then takes the covariances of the graph `rounds` times, each
// from the same drifted poses, with the default profile's iterations.
// Throws std::invalid_argument for an unknown shape or fewer than 2 keyframes,
// std::runtime_error when the graph cannot be solved.
GraphFigures bench_pose_graph(int keyframes, const std::string& shape, int rounds);
nlohmann::ordered_json graph_json(const GraphFigures& figures);

}  // namespace vodom
