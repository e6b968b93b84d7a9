// The synthetic stereo renderer: textured rooms and halls made of boxes, a
// stereo rig with lens distortion and sensor noise, and the scenarios of
// docs/cli.md (`vodom synth`), with exact ground truth and the true calibration.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "drivers/frame_source.h"

namespace vodom::synth {

// What a surface is made of. `patterned` is what paintings, furniture and
// brick look like (tiles and grain of high contrast); the others are the
// walls a heritage crew scans all day, whose texture is a few grey levels:
//  * plaster: soft blotches of a few grey levels and fine grain;
//  * whitewash: long faint brush strokes over grain;
//  * stone: blocks of slightly different tone, darker joints, rough grain;
//  * polished: a low-contrast floor that also mirrors the light: a
//    highlight that moves with the viewer and belongs to no surface point.
enum class Surface { patterned, plaster, whitewash, stone, polished };

struct Material {
  std::uint32_t seed = 1;
  float base = 0.5f;  // mean albedo
  // patterned: the pattern's amplitude (0: a bare surface, nothing to track);
  // the others: the albedo's standard deviation up close (the finest grain
  // fades with distance, as the pixel footprint outgrows it).
  float contrast = 0.8f;
  float tile_m = 0.09f;  // patterned: the finest pattern element; others: blotch, stroke or block size
  Surface surface = Surface::patterned;
  float gloss = 0.0f;  // polished: brightness of the mirrored light, share of full scale
};

// An axis-aligned box. Faces in the order -x +x -y +y -z +z.
struct Box {
  Eigen::Vector3d min, max;
  std::array<int, 6> material{};
  // Where its texture is laid from: the world's origin, so that no two
  // places look alike; a copy of a box laid from its own corner looks
  // exactly like the original (repeated pillars, the same print twice).
  Eigen::Vector3d texture_origin = Eigen::Vector3d::Zero();
};

// World frame: y points down (the floor has the largest y), like the camera frame.
struct Scene {
  Box room;                 // seen from inside
  std::vector<Box> solids;  // seen from outside
  std::vector<Material> materials;
  // Direction towards the light (from above: negative y).
  Eigen::Vector3d light_dir = Eigen::Vector3d(0.3, -0.9, 0.4).normalized();
};

struct RigOptions {
  cv::Size size{1280, 1024};
  double hfov_deg = 79.0;  // the thesis' 4.5 mm lenses on a 1/2" sensor
  double baseline_m = 0.12;
  bool distortion = true;
  double noise_sigma = 1.0;          // grey levels, at mid-grey
  double exposure_variation = 0.03;  // relative, slow
  // The right camera turned by this rotation vector (degrees, in its own
  // axes) from where the calibration puts it, as a knock or a loose mount
  // leaves a rig: the images show it, the calibration does not know.
  cv::Vec3d misalign_deg{0, 0, 0};
};

struct Scenario {
  std::string name;
  std::string description;
  Scene scene;
  int default_frames = 300;
  double fps = 20.0;
  // Pose of the raw left camera in the world at normalised time s in [0, 1].
  std::function<Pose(double)> T_world_left;
  // Sensor noise of the scenario (grey levels at mid-grey), when it asks for
  // its own; otherwise the rig's.
  std::optional<double> noise_sigma;
  // Set for calibration scenarios: a chessboard in front of the rig instead
  // of the scene, its pose in the raw left camera frame at time s.
  std::function<Pose(double)> T_left_board;
  // Stretches of normalised time [from, to) while a hand covers both
  // lenses: the images are a dark, even field with sensor noise.
  std::vector<std::pair<double, double>> covered;
  cv::Size board_inner{9, 6};
  double board_square_m = 0.04;
};

const std::vector<std::string>& scenario_names();
// Throws std::invalid_argument naming the known scenarios.
Scenario make_scenario(const std::string& name);

// A terrestrial laser scanner carried on the rig (`vodom synth --scans`,
// docs/formats.md "Scans"): one ray per angular step over the full turn and
// the elevations between the two limits, each giving the first surface hit
// with Gaussian range noise, and the surface's albedo as intensity.
struct ScanOptions {
  double step_deg = 0.36;
  double min_elevation_deg = -60.0;
  double max_elevation_deg = 90.0;
  double range_sigma_m = 0.002;
  double max_range_m = 30.0;
};

struct ScanPoint {
  Eigen::Vector3f position;  // scanner frame, metres
  float intensity;           // 0..1
};

// Where the scanner sits on the rig: scanner-frame points into the
// rectified left camera (Tvl of stereoAlign.yml). The scanner frame has x
// to the right, y forward and z up; its centre is 0.35 m above the cameras,
// turned 4 degrees about its own axis.
Pose scanner_mount();

// A square of pixels of a ray table and the narrowest cone about `axis`
// (camera frame) that holds every ray through it: a solid outside the cone
// is not seen there, so the tile's rays are not tried against it.
struct RayTile {
  cv::Rect pixels;
  Eigen::Vector3d axis = Eigen::Vector3d::UnitZ();
  double half_angle = 0;  // radians
};

// A stereo rig and its images of a scene.
class Renderer {
 public:
  Renderer(Scene scene, RigOptions rig, std::uint64_t seed);

  const StereoCalibration& calibration() const { return calibration_; }
  // Raw camera -> rectified camera (for ground truth of the rectified left camera).
  Pose T_left_rect() const;
  Pose T_left_right() const { return T_left_right_; }

  // 8-bit grey raw images of the left and right cameras; `frame` seeds the noise.
  void render(const Pose& T_world_left, std::int64_t frame, cv::Mat& left, cv::Mat& right) const;
  // Render of one camera with its own ray table (tests, depth checks): the
  // two steps below.
  cv::Mat render_camera(const Pose& T_world_cam, bool right_camera, double gain, std::uint64_t noise_seed,
                        double noise_sigma) const;
  // The noise-free image (grey levels as floats, times `gain`) of the
  // renderer's scene, or of `scene` (the same rig in a changed scene).
  cv::Mat shade_camera(const Pose& T_world_cam, bool right_camera, double gain, const Scene* scene = nullptr) const;
  // Sensor noise (growing with the square root of the signal; none at
  // sigma 0) and 8-bit quantisation of a shaded image.
  cv::Mat expose(cv::Mat image, std::uint64_t noise_seed, double noise_sigma) const;
  // A scan from `T_world_scanner` of the renderer's scene or of `scene`;
  // `seed` seeds the range noise. Rays that hit nothing within the maximum
  // range give no point.
  std::vector<ScanPoint> scan(const Pose& T_world_scanner, const ScanOptions& options, std::uint64_t seed,
                              const Scene* scene = nullptr) const;
  const Scene& scene() const { return scene_; }
  const RigOptions& rig() const { return rig_; }
  // A chessboard alone in front of the rig (for calibration): `inner` corners,
  // squares of `square_m`, a white margin of one square, a grey background.
  // Board frame: the plane z = 0, inner corner (c, r) at (c, r, 0) * square_m.
  void render_chessboard(const Pose& T_left_board, cv::Size inner, double square_m, std::uint64_t noise_seed,
                         cv::Mat& left, cv::Mat& right) const;
  // White matte spheres of radius `radius_m` in a dark room, centres given in
  // the raw left camera frame (for the odometer-to-scanner alignment).
  void render_spheres(const std::vector<Eigen::Vector3d>& centres_left, double radius_m,
                      std::uint64_t noise_seed, cv::Mat& left, cv::Mat& right) const;
  // Depth along z of the first surface seen through a raw pixel of the left camera.
  double depth_at(const Pose& T_world_left, cv::Point2d raw_pixel) const;
  // Depth (z of the rectified left camera) of the surface seen through a
  // rectified left pixel; NaN where nothing is hit.
  double depth_rectified(const Pose& T_world_left, cv::Point2d rectified_pixel) const;

 private:
  Scene scene_;
  RigOptions rig_;
  std::uint64_t seed_;
  StereoCalibration calibration_;
  Pose T_left_right_;
  cv::Mat rays_left_, rays_right_;  // CV_32FC3 unit ray per raw pixel, camera frame
  std::vector<RayTile> tiles_left_, tiles_right_;
  // The light each pixel of the scene sends (before the gain and the
  // conversion to grey levels), CV_64F.
  cv::Mat shade_light(const Pose& T_world_cam, bool right_camera, const Scene& seen) const;
  // Each camera's last view of the renderer's own scene: its pose and light.
  struct LastView {
    std::mutex mutex;
    std::array<std::optional<std::pair<Pose, cv::Mat>>, 2> camera;
  };
  std::shared_ptr<LastView> last_view_ = std::make_shared<LastView>();
  double pixel_angle_left_ = 0, pixel_angle_right_ = 0;
};

// A real day in any scenario (`vodom synth`, docs/cli.md). The ground truth
// is the rig's and is not changed by any of them; `fast` changes the path.
struct Conditions {
  // People (0.5 x 1.75 m, patterned clothes) crossing the view one after
  // another, 1.2 to 3.5 m in front of the rig, at 1 to 1.5 m/s.
  int visitors = 0;
  // Light flicker at this frequency (100 or 120 Hz: twice the mains), 30 %
  // deep, integrated over the exposure; the cameras' clocks run 0.5 % off
  // the nominal rate, so it beats against the frame rate. 0: none.
  double flicker_hz = 0;
  bool rolling_shutter = false;  // the flicker as bands: rows read out over 80 % of a frame
  bool exposure_steps = false;   // automatic exposure jumping by ±1 EV, each camera by itself
  bool blur = false;             // motion blur: the image integrated over the exposure
  bool dim = false;              // low light: three times the sensor noise at the same brightness
  bool fast = false;             // turns back and forth of ±45° at up to 120°/s on top of the path
  double exposure_ms = 4;        // the exposure time (flicker, blur)
  // The lenses covered (a hand, a visitor right in front of them) from and
  // to these times, in seconds from the first frame, besides any of the
  // scenario's own.
  std::vector<std::pair<double, double>> covered_s;
  // Only what changes how a seen frame is rendered (a covered one is dark whatever else).
  bool any() const {
    return visitors > 0 || flicker_hz > 0 || exposure_steps || blur || dim || fast;
  }
  std::string describe() const;  // "visitors 5, flicker 100 Hz, ..." or ""
};

struct SynthOptions {
  std::string scenario = "line";
  RigOptions rig;
  Conditions conditions;
  // Whether rig.noise_sigma was chosen by the caller; if not, a scenario
  // that asks for its own sensor noise gets it.
  bool noise_given = false;
  int frames = 0;  // 0: the scenario's default
  double fps = 0;  // 0: the scenario's own rate (the same path, walked in more or less time)
  std::uint64_t seed = 1;
};

// Renders frames on demand: the daemon's synthetic:SCENARIO source and the
// generator behind `vodom synth`.
class SyntheticSource : public FrameSource {
 public:
  explicit SyntheticSource(const SynthOptions& options);

  std::optional<StereoFrame> next() override;
  bool rewind() override {
    next_ = 0;
    return true;
  }
  const StereoCalibration& calibration() const override { return renderer_.calibration(); }
  std::string describe() const override;
  std::size_t size() const override { return static_cast<std::size_t>(frames_); }
  double nominal_fps() const override { return scenario_.fps; }
  std::optional<Trajectory> groundtruth() const override;

  const Scenario& scenario() const { return scenario_; }
  const Renderer& renderer() const { return renderer_; }
  const Conditions& conditions() const { return conditions_; }
  // Ground truth pose of the rectified left camera at frame i, or between
  // frames (the scenario's motion is continuous).
  Pose T_world_rect(double frame) const;
  std::int64_t t_ns(int frame) const;
  // The scan stations: the middle frame of every stretch where the rig
  // stands still for at least `min_frames` frames (the scan waits for it).
  std::vector<int> station_frames(int min_frames = 10) const;
  // Whether both lenses are covered at frame i (Scenario::covered).
  bool covered(int frame) const;
  // The scan of frame i: the scene then (visitors too), from the scanner on the rig.
  std::vector<ScanPoint> scan(int frame, const ScanOptions& options) const;

 private:
  struct Visitor {
    double t0_s, t1_s;                // in view between these times
    Eigen::Vector3d start, velocity;  // of the centre of the feet, world frame
    int material;
  };
  // The scene at time t (with the visitors then walking), and the images of
  // frame i under the conditions.
  Scene scene_at(double t_s) const;
  void render_conditions(int frame, cv::Mat& left, cv::Mat& right) const;
  double seconds_of(int frame) const { return frame / scenario_.fps; }
  Pose T_world_left_at(double t_s) const;

  Scenario scenario_;
  Conditions conditions_;
  Renderer renderer_;
  int frames_;
  std::uint64_t seed_;
  int next_ = 0;
  std::vector<Visitor> visitors_;
};

// Writes a vodom sequence (docs/formats.md) to `out_dir`, the first
// `max_frames` frames when > 0 (the scenario's timing unchanged); `progress`
// is called after each frame with (done, total). Throws SourceError on I/O failure.
void write_sequence(SyntheticSource& source, const std::string& out_dir,
                    const std::function<void(int, int)>& progress = {}, int max_frames = 0);

// Writes the scans of `frames` into `out_dir`/scans (docs/formats.md,
// "Scans"): NNN.ply (binary little-endian, x y z intensity as float, the
// scanner frame), truth.txt (the scanner's true poses, TUM, metres, in the
// world), frames.txt (the frame of each scan), and `out_dir`/stereoAlign.yml
// with the scanner's mount. `progress` is called after each scan. Throws
// SourceError on I/O failure.
void write_scans(const SyntheticSource& source, const std::string& out_dir, const std::vector<int>& frames,
                 const ScanOptions& options, const std::function<void(int, int)>& progress = {});

}  // namespace vodom::synth
