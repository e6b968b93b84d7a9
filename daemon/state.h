// What vodomd keeps in its state directory beside the snapshot journal: the
// pose it holds (saved every second, so that a restart — a crash, a
// watchdog kill, an update — continues from it instead of from a new origin)
// and the site origin set by `set_origin`.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "core/types.h"

namespace vodom {

struct HeldPose {
  std::int64_t epoch = 0;
  std::int64_t frame = -1;
  double wall_time_s = 0;  // when the frame was captured
  Pose T_origin_cam = Pose::Identity();
};

// The site frame's pose of the scanner's origin frame: a scanner pose T (the
// `T_scanner` of `pose`) is T_site_origin * T in the site's coordinates. It
// holds for one epoch.
struct SiteOrigin {
  std::int64_t epoch = 0;
  Pose T_site_origin = Pose::Identity();
  std::int64_t frame = -1;  // the frame it was set at
  double wall_time_s = 0;   // when it was set
};

// An orthonormal rotation with determinant +1 (to `tolerance`) and a last
// row 0 0 0 1, all finite.
bool rigid_transform(const Pose& T, double tolerance = 1e-6);

// Each throws JournalError when the disk refuses; a load returns nullopt for
// an absent file, and for an unreadable one after saying so in `warnings`.
void save_held_pose(const std::string& state_dir, const HeldPose& pose);  // not fsync'ed: a crash keeps it, a power cut may not
std::optional<HeldPose> load_held_pose(const std::string& state_dir, std::vector<std::string>& warnings);
void save_site_origin(const std::string& state_dir, const SiteOrigin& origin);  // durable before it returns
void clear_site_origin(const std::string& state_dir);
std::optional<SiteOrigin> load_site_origin(const std::string& state_dir, std::vector<std::string>& warnings);

// How vodomd starts: in which epoch, from which pose, with which site origin.
struct StartState {
  std::int64_t epoch = 1;
  std::optional<Pose> pose;          // resuming the held pose
  std::optional<SiteOrigin> site;    // the site origin, when it holds in `epoch`
  std::vector<std::string> notes;    // what was decided and why, for the log
};
// The held pose is resumed when it was saved at most `resume_within_s` ago
// (wall clock) and belongs to the newest epoch; otherwise a new epoch starts
// at a new origin, and a site origin of an older epoch is dropped (its file
// removed: it no longer says anything about the new poses).
StartState decide_start(const std::string& state_dir, std::int64_t journal_epoch, double resume_within_s,
                        double now_wall_s);

}  // namespace vodom
