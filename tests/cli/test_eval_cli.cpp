// `vodom eval` and `vodom run` as a user calls them: the binary on real files.
#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <sstream>

#include "drivers/trajectory_file.h"
#include "tests/support/test_support.h"

namespace vodom {
namespace {

TEST(EvalCli, GivesTheNumbersOfAnIndependentComputation) {
  test::TempDir dir;
  // Truth: 11 m along x at 1 m per second. Estimate: 3 % long, and a constant
  // 5 cm offset in y from the second pose on.
  Trajectory gt, est;
  for (int i = 0; i <= 110; ++i) {
    const std::int64_t t = i * 100'000'000LL;
    gt.push_back({t, test::make_pose({0, 0, 0}, {0.1 * i, 0, 0})});
    est.push_back({t, test::make_pose({0, 0, 0}, {0.103 * i, i > 0 ? 0.05 : 0.0, 0})});
  }
  save_trajectory((dir.path() / "gt.txt").string(), gt, TrajectoryFormat::tum);
  save_trajectory((dir.path() / "est.txt").string(), est, TrajectoryFormat::tum);
  std::string out;
  const std::string cmd = test::binary("vodom").string() + " eval --groundtruth " +
                          (dir.path() / "gt.txt").string() + " --trajectory " +
                          (dir.path() / "est.txt").string() + " --json --lengths 2,5 --plot " +
                          (dir.path() / "plot.png").string();
  ASSERT_EQ(test::run_command(cmd, &out), 0) << out;
  const auto j = nlohmann::json::parse(out);

  // Independent figures.
  const double end = std::hypot(0.103 * 110 - 11.0, 0.05);
  EXPECT_NEAR(j["path_length_m"].get<double>(), 11.0, 1e-6);
  EXPECT_NEAR(j["end_error_m"].get<double>(), end, 1e-6);
  EXPECT_NEAR(j["end_error_pct"].get<double>(), 100 * end / 11.0, 1e-5);
  EXPECT_NEAR(j["end_rotation_deg"].get<double>(), 0.0, 1e-9);
  // Segment errors: over a segment of L metres not starting at pose 0 the
  // error is 3 % exactly; segments starting at pose 0 also carry the 5 cm jump.
  double sum = 0;
  int count = 0;
  for (double L : {2.0, 5.0}) {
    const int frames = static_cast<int>(std::lround(L / 0.1));
    for (int first = 0; first + frames <= 110; ++first) {
      const double dy = first == 0 ? 0.05 : 0.0;
      sum += 100.0 * std::hypot(0.003 * frames, dy) / L;
      ++count;
    }
  }
  EXPECT_NEAR(j["translation_error_pct"].get<double>(), sum / count, 1e-4);
  EXPECT_EQ(j["segments"].size(), 2u);
  EXPECT_TRUE(j["stations"].empty());  // the truth never stands still
  EXPECT_EQ(j["unmatched"].get<int>(), 0);
  EXPECT_GT(std::filesystem::file_size(dir.path() / "plot.png"), 1000u);
}

TEST(EvalCli, RejectsBadArguments) {
  std::string out;
  EXPECT_EQ(test::run_command(test::binary("vodom").string() + " eval --trajectory /nonexistent 2>&1", &out),
            2)
      << out;
  EXPECT_NE(out.find("exactly one of --groundtruth and --sequence"), std::string::npos) << out;
  EXPECT_EQ(test::run_command(test::binary("vodom").string() +
                                  " eval --groundtruth /nonexistent --trajectory /nonexistent 2>&1",
                              &out),
            1);
  EXPECT_NE(out.find("/nonexistent: cannot open the file"), std::string::npos) << out;
  EXPECT_EQ(test::run_command(test::binary("vodom").string() + " frobnicate 2>&1", &out), 2);
}

TEST(RunCli, SynthRunEvalChain) {
  test::TempDir dir;
  const std::string vodom = test::binary("vodom").string();
  const std::string seq = (dir.path() / "seq").string();
  std::string out;
  ASSERT_EQ(test::run_command(
                vodom + " synth --scenario line --out " + seq + " --size 320x256 --frames 40 2>&1", &out),
            0)
      << out;
  ASSERT_EQ(test::run_command(vodom + " run -q --sequence " + seq + " --trajectory " + seq + "/est.txt --log " +
                                  seq + "/frames.csv 2>&1",
                              &out),
            0)
      << out;
  EXPECT_NE(out.find("40 frames"), std::string::npos) << out;
  EXPECT_NE(out.find("end-point error"), std::string::npos) << out;
  // The frame log: a header and one line per frame, saying what happened.
  std::ifstream log(seq + "/frames.csv");
  std::string header, line;
  ASSERT_TRUE(std::getline(log, header));
  EXPECT_EQ(header,
            "frame,t_s,state,motion,features,tracked,inliers,residual_px,residual_rms_m,sigma_m,keyframe,"
            "segment_start,quality,noise_sigma,cells_covered,segment,relocalized,loop_closed,jump_m,jump_deg,"
            "row_offset_px,row_worst_px");
  int lines = 0, tracking = 0, keyframes = 0, rows = 0;
  while (std::getline(log, line)) {
    std::vector<std::string> cells;
    std::istringstream in(line);
    for (std::string cell; std::getline(in, cell, ',');) cells.push_back(cell);
    if (line.back() == ',') cells.emplace_back();  // the last field empty
    ASSERT_EQ(cells.size(), 22u) << line;
    // The rows of a rendered rig agree, once enough matches spread over
    // the image: measured at most 0.027 px at the centre and 0.081 px at
    // the corners on any frame (the first keyframes' fewer matches); bounds
    // those plus half.
    if (!cells[21].empty()) {
      ++rows;
      EXPECT_LT(std::abs(std::stod(cells[20])), 0.04) << line;
      EXPECT_LT(std::stod(cells[21]), 0.12) << line;
      EXPECT_GE(std::stod(cells[21]), std::abs(std::stod(cells[20]))) << "the corners' largest, then the centre's";
    }
    EXPECT_EQ(cells[15], "0") << line;  // one segment: nothing was lost
    EXPECT_EQ(cells[16], "0") << line;
    EXPECT_EQ(std::stoi(cells[0]), lines) << line;
    tracking += cells[2] == "tracking";
    keyframes += cells[10] == "1";
    if (cells[2] == "tracking") {
      EXPECT_EQ(cells[3], "ok") << line;
      EXPECT_GT(std::stoi(cells[6]), 40) << line;  // inliers
    }
    // The line renders sensor noise of 1 grey level at mid-grey, growing
    // with the square root of the signal: in its dim hall (a mean near 40)
    // about 0.55. Its 8-pixel grid cells at this size hold a feature in a
    // fifth of the cells.
    EXPECT_GT(std::stod(cells[13]), 0.4) << line;
    EXPECT_LT(std::stod(cells[13]), 0.8) << line;
    EXPECT_GT(std::stod(cells[14]), 0.1) << line;
    EXPECT_LE(std::stod(cells[14]), 1.0) << line;
    ++lines;
  }
  EXPECT_EQ(lines, 40);
  EXPECT_EQ(tracking, 39);  // all but the first
  EXPECT_GT(keyframes, 1);
  EXPECT_GT(rows, 30) << "the rows measured from the first keyframe's matches on";
  EXPECT_NE(out.find("the cameras' rows differ by"), std::string::npos) << out;
  EXPECT_EQ(out.find("warning:"), std::string::npos) << out;
  {
    // The thesis' method measures no rows: the two fields are there, empty.
    std::string seed_out;
    ASSERT_EQ(test::run_command(vodom + " run -q --no-eval --profile seed --sequence " + seq + " --log " + seq +
                                    "/seed.csv 2>&1",
                                &seed_out),
              0)
        << seed_out;
    EXPECT_EQ(seed_out.find("the cameras' rows"), std::string::npos) << seed_out;
    std::ifstream seed_log(seq + "/seed.csv");
    int seed_lines = 0;
    for (std::string row; std::getline(seed_log, row);) {
      if (seed_lines++ == 0) continue;  // the header
      EXPECT_EQ(std::count(row.begin(), row.end(), ','), 21) << row;
      EXPECT_EQ(row.substr(row.size() - 2), ",,") << row;
    }
    EXPECT_EQ(seed_lines, 41);
  }
  ASSERT_EQ(
      test::run_command(vodom + " eval --sequence " + seq + " --trajectory " + seq + "/est.txt --json", &out),
      0)
      << out;
  const auto j = nlohmann::json::parse(out);
  EXPECT_EQ(j["poses"].get<int>(), 40);
  EXPECT_LT(j["end_error_pct"].get<double>(), 20.0);
  // The plot marks the lost frames of the run's own log, and refuses another's.
  const std::string eval = vodom + " eval --sequence " + seq + " --trajectory " + seq + "/est.txt --plot " + seq;
  ASSERT_EQ(test::run_command(eval + "/plot.png --frames " + seq + "/frames.csv 2>&1", &out), 0) << out;
  EXPECT_FALSE(cv::imread(seq + "/plot.png").empty());
  {
    std::ofstream shorter(seq + "/short.csv");
    std::ifstream full(seq + "/frames.csv");
    for (int i = 0; i < 10 && std::getline(full, line); ++i) shorter << line << '\n';
  }
  EXPECT_EQ(test::run_command(eval + "/plot2.png --frames " + seq + "/short.csv 2>&1", &out), 2) << out;
  EXPECT_NE(out.find("9 frames for 40 poses"), std::string::npos) << out;
  EXPECT_NE(test::run_command(eval + "/plot2.png --frames " + seq + "/est.txt 2>&1", &out), 0) << out;
  EXPECT_NE(out.find("not a frame log"), std::string::npos) << out;
  EXPECT_EQ(test::run_command(vodom + " run --sequence " + seq + " --profile turbo 2>&1", &out), 2);
  EXPECT_NE(out.find("unknown profile 'turbo'"), std::string::npos) << out;
}

TEST(BenchCli, BothProfilesOnTheSameFramesAsOneJsonLine) {
  std::string out;
  const std::string vodom = test::binary("vodom").string();
  ASSERT_EQ(
      test::run_command(vodom + " bench --scenario line --size 320x256 --frames 12 --rounds 3 --json", &out),
      0)
      << out;
  const auto j = nlohmann::json::parse(out);
  EXPECT_EQ(j["frames"].get<int>(), 12);
  EXPECT_EQ(j["size"], nlohmann::json::array({320, 256}));
  EXPECT_EQ(j["rounds"].get<int>(), 3);
  for (const char* profile : {"seed", "default"}) {
    const auto& p = j["profiles"][profile];
    // The figures are those of the median round.
    std::vector<double> rounds = p["fps_rounds"].get<std::vector<double>>();
    ASSERT_EQ(rounds.size(), 3u) << profile;
    std::sort(rounds.begin(), rounds.end());
    EXPECT_DOUBLE_EQ(p["fps"].get<double>(), rounds[1]) << profile;
    EXPECT_GT(p["fps"].get<double>(), 0.0) << profile;
    const double p50 = p["latency_ms"]["p50"].get<double>(), p99 = p["latency_ms"]["p99"].get<double>();
    EXPECT_GT(p50, 0.0) << profile;
    EXPECT_LE(p50, p99) << profile;
    EXPECT_LE(p99, p["latency_ms"]["max"].get<double>()) << profile;
    // The same frames split by what they did (the first frame is left out),
    // and each frame's time to its pose, which is at most its whole time.
    const auto& by = p["latency_ms"];
    EXPECT_EQ(by["keyframe"]["frames"].get<int>() + by["other"]["frames"].get<int>(), 11) << profile;
    EXPECT_LE(by["closure"]["frames"].get<int>(), by["keyframe"]["frames"].get<int>()) << profile;
    EXPECT_EQ(by["to_pose"]["frames"].get<int>(), 11) << profile;
    EXPECT_LE(by["to_pose"]["p99"].get<double>(), p99) << profile;
    EXPECT_LE(by["to_pose"]["max"].get<double>(), p["latency_ms"]["max"].get<double>()) << profile;
    // 12 frames of line: the keyframe method makes a keyframe within them, the seed none.
    if (std::string(profile) == "default") {
      EXPECT_GT(by["keyframe"]["frames"].get<int>(), 0);
      EXPECT_GE(by["keyframe"]["max"].get<double>(), by["keyframe"]["p50"].get<double>());
    } else {
      EXPECT_EQ(by["keyframe"]["frames"].get<int>(), 0);
    }
    // Memory the odometer took beyond the frames (measured 14.4 MB for the
    // seed and 15.8 MB for the default profile at this size, with OpenCV's
    // thread pool): its buffers at least, and no more than the measure plus half.
    EXPECT_GT(p["peak_rss_mb"].get<double>(), 1.0) << profile;
    EXPECT_LT(p["peak_rss_mb"].get<double>(), 24.0) << profile;
    EXPECT_GT(p["features"].get<double>(), 10.0) << profile;
    // The map: the keyframe method keeps its keyframes, the seed keeps none.
    if (std::string(profile) == "default") {
      EXPECT_GT(p["map"]["keyframes"].get<int>(), 0);
      EXPECT_GT(p["map"]["mb"].get<double>(), 0.0);
      EXPECT_LT(p["map"]["mb"].get<double>(), p["peak_rss_mb"].get<double>());
    } else {
      EXPECT_EQ(p["map"]["keyframes"].get<int>(), 0);
    }
  }
  // The ratio compares the profiles round by round (they ran next to each other), then takes the median.
  const auto seed = j["profiles"]["seed"]["fps_rounds"].get<std::vector<double>>();
  const auto standard = j["profiles"]["default"]["fps_rounds"].get<std::vector<double>>();
  std::vector<double> ratios;
  for (std::size_t r = 0; r < 3; ++r) ratios.push_back(standard[r] / seed[r]);
  std::sort(ratios.begin(), ratios.end());
  EXPECT_NEAR(j["ratio"].get<double>(), ratios[1], 1e-9);
  EXPECT_EQ(test::run_command(vodom + " bench --scenario line --rounds 0 2>&1", &out), 2);
  EXPECT_NE(out.find("--rounds must be at least 1"), std::string::npos) << out;
  EXPECT_EQ(test::run_command(vodom + " bench --scenario line --profile turbo 2>&1", &out), 2);
  EXPECT_NE(out.find("unknown profile 'turbo'"), std::string::npos) << out;
}

TEST(BenchCli, APoseGraphIsSolvedAndTimedAsOneJsonLine) {
  std::string out;
  const std::string vodom = test::binary("vodom").string();
  ASSERT_EQ(test::run_command(vodom + " bench --graph 1000 --rounds 3 --json", &out), 0) << out;
  const auto j = nlohmann::json::parse(out);
  // A day's shape: back at the first station after 500 keyframes, three
  // closures there and four to the room 200 keyframes before.
  EXPECT_EQ(j["graph"]["shape"], "day");
  EXPECT_EQ(j["graph"]["keyframes"].get<int>(), 1000);
  EXPECT_EQ(j["graph"]["closures"].get<int>(), 7);
  EXPECT_EQ(j["graph"]["edges"].get<int>(), 999 + 7);
  EXPECT_EQ(j["rounds"].get<int>(), 3);
  for (const char* what : {"solve", "covariances"}) {
    std::vector<double> rounds = j[std::string(what) + "_rounds_ms"].get<std::vector<double>>();
    ASSERT_EQ(rounds.size(), 3u) << what;
    std::sort(rounds.begin(), rounds.end());
    EXPECT_DOUBLE_EQ(j[std::string(what) + "_ms"].get<double>(), rounds[1]) << what;
    EXPECT_GT(rounds[0], 0.0) << what;
  }
  EXPECT_GE(j["iterations"].get<int>(), 1);
  EXPECT_LE(j["iterations"].get<int>(), 10);  // the default profile's LoopParams::iterations
  // The solve takes out what the closures measure (1 422 mm of misfit
  // before, 0.2 mm after) and with it half the drift (2 932 mm at worst
  // before, 1 501 mm after, mid-way round a lap); the bounds are those
  // plus a half.
  EXPECT_GT(j["closed_error_mm"]["before"].get<double>(), 1000.0);
  EXPECT_LT(j["closed_error_mm"]["after"].get<double>(), 0.3);
  EXPECT_GT(j["error_mm"]["before"].get<double>(), 2000.0);
  EXPECT_LT(j["error_mm"]["after"].get<double>(), 0.75 * j["error_mm"]["before"].get<double>());
  const double sigma = j["sigma_far_mm"].get<double>();
  EXPECT_GT(sigma, 1.0);
  EXPECT_TRUE(std::isfinite(sigma));

  // Laps of one room: a closure every 5 keyframes after the first lap of 200.
  ASSERT_EQ(test::run_command(vodom + " bench --graph 400 --graph-shape laps --rounds 1 --json", &out), 0) << out;
  const auto laps = nlohmann::json::parse(out);
  EXPECT_EQ(laps["graph"]["closures"].get<int>(), 40);
  EXPECT_LT(laps["closed_error_mm"]["after"].get<double>(), 0.3);

  EXPECT_EQ(test::run_command(vodom + " bench --graph 1 2>&1", &out), 2);
  EXPECT_NE(out.find("at least 2 keyframes"), std::string::npos) << out;
  EXPECT_EQ(test::run_command(vodom + " bench --graph 100 --graph-shape spiral 2>&1", &out), 2);
  EXPECT_NE(out.find("unknown graph shape 'spiral'"), std::string::npos) << out;
  EXPECT_EQ(test::run_command(vodom + " bench --graph 100 --scenario line 2>&1", &out), 2);
  EXPECT_NE(out.find("--scenario does not go with it"), std::string::npos) << out;
  EXPECT_EQ(test::run_command(vodom + " bench --graph-shape laps 2>&1", &out), 2);
  EXPECT_NE(out.find("--graph-shape goes with --graph N"), std::string::npos) << out;
}

// `vodom synth` renders a real day's conditions on request, says which, and
// refuses what makes no sense.
TEST(SynthCli, RendersTheConditionsOfARealDay) {
  test::TempDir dir;
  const std::string vodom = test::binary("vodom").string();
  const std::string out = (dir.path() / "day").string();
  std::string text;
  ASSERT_EQ(test::run_command(vodom + " synth --scenario static --frames 3 --size 160x128 --visitors 2 --flicker 100 "
                                      "--rolling-shutter --exposure-steps --dim --out " + out + " 2>&1",
                              &text),
            0)
      << text;
  EXPECT_NE(text.find("2 visitors, flicker 100 Hz (rolling shutter), exposure steps, dim, exposure 4 ms"),
            std::string::npos)
      << text;
  EXPECT_EQ(cv::imread(out + "/left/000002.png", cv::IMREAD_UNCHANGED).size(), cv::Size(160, 128));
  EXPECT_NE(test::run_command(vodom + " synth --scenario static --frames 3 --rolling-shutter --out " + out + " 2>&1", &text), 0);
  EXPECT_NE(text.find("--rolling-shutter needs --flicker"), std::string::npos) << text;
  EXPECT_NE(test::run_command(vodom + " synth --scenario static --visitors -1 --out " + out + " 2>&1", &text), 0);
  EXPECT_NE(text.find("--visitors"), std::string::npos) << text;
  // The lenses covered for a while: those frames dark, the rest as rendered.
  const std::string covered = (dir.path() / "covered").string();
  ASSERT_EQ(test::run_command(vodom + " synth --scenario static --frames 6 --size 160x128 --cover 0.1-0.2 --out " +
                                  covered + " 2>&1",
                              &text),
            0)
      << text;
  EXPECT_NE(text.find("covered 0.1-0.2 s"), std::string::npos) << text;
  const auto mean_of = [&](int frame) {
    char name[32];
    std::snprintf(name, sizeof name, "/left/%06d.png", frame);
    return cv::mean(cv::imread(covered + name, cv::IMREAD_GRAYSCALE))[0];
  };
  // Frames at 20 fps: 2 and 3 fall in [0.1, 0.2) s.
  for (int frame = 0; frame < 6; ++frame) {
    if (frame == 2 || frame == 3) {
      EXPECT_LT(mean_of(frame), 12.0) << "frame " << frame << " is covered";
    } else {
      EXPECT_GT(mean_of(frame), 30.0) << "frame " << frame << " sees";
    }
  }
  for (const char* bad : {"10", "12-10", "a-b", "-1-2", "1-2x"}) {
    EXPECT_NE(test::run_command(vodom + " synth --scenario static --cover " + std::string(bad) + " --out " + out + " 2>&1",
                                &text),
              0)
        << bad;
    EXPECT_NE(text.find("--cover wants FROM-TO"), std::string::npos) << bad << ": " << text;
  }
  // A knocked rig: the right camera turned, the left one and the calibration as before.
  const std::string knocked = (dir.path() / "knocked").string();
  ASSERT_EQ(test::run_command(vodom + " synth --scenario static --frames 1 --size 160x128 --misalign 1,0,0 --out " +
                                  knocked + " 2>&1",
                              &text),
            0)
      << text;
  const std::string straight = (dir.path() / "straight").string();
  ASSERT_EQ(test::run_command(vodom + " synth --scenario static --frames 1 --size 160x128 --out " + straight + " 2>&1",
                              &text),
            0)
      << text;
  const auto image = [](const std::string& seq, const char* side) {
    return cv::imread(seq + "/" + side + "/000000.png", cv::IMREAD_GRAYSCALE);
  };
  EXPECT_EQ(cv::norm(image(knocked, "left"), image(straight, "left"), cv::NORM_INF), 0.0);
  EXPECT_GT(cv::norm(image(knocked, "right"), image(straight, "right"), cv::NORM_L1) / (160.0 * 128.0), 1.0);
  std::ifstream a(knocked + "/stereoCalibration.yml"), b(straight + "/stereoCalibration.yml");
  EXPECT_EQ(std::string(std::istreambuf_iterator<char>(a), {}), std::string(std::istreambuf_iterator<char>(b), {}));
  for (const char* bad : {"1,0", "a,b,c", "6,0,0", "0,0,0x"}) {
    EXPECT_NE(test::run_command(vodom + " synth --scenario static --misalign " + std::string(bad) + " --out " + out +
                                    " 2>&1",
                                &text),
              0)
        << bad;
    EXPECT_NE(text.find("--misalign wants X,Y,Z"), std::string::npos) << bad << ": " << text;
  }
}

}  // namespace
}  // namespace vodom
