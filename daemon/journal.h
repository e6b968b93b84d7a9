// The snapshot journal: an append-only file in the state directory. A
// snapshot is on disk (written and fsync'ed, the directory too when the file
// is new) before append() returns, so an acknowledged snapshot survives a
// crash or a power cut. Each record is one line "<crc32> <json>" so that a
// torn last record is detected on recovery, reported and cut off.
#pragma once

#include <cstdint>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/types.h"

namespace vodom {

struct Snapshot {
  std::int64_t seq = 0;    // increasing across restarts
  std::int64_t epoch = 0;  // incremented by each reset
  std::string label;       // the "scan" label, may be empty
  double wall_time_s = 0;  // Unix time of the frame
  std::int64_t frame = 0;
  std::string state;
  double quality = 0;
  Pose T_origin_cam = Pose::Identity();      // odometer pose, metres
  Pose T_scanner = Pose::Identity();         // Tlv * T * Tvl, metres
  std::optional<Pose> T_site;                // the scanner in the site frame, when an origin was set
  std::optional<Matrix6> covariance;         // of T_scanner (docs/api.md, `pose`)
  // A snapshot at rest: the mean over this many still frames, and how far
  // they spread around it (largest distance, largest angle). 0 frames: the
  // pose of one frame, taken at once.
  int still_frames = 0;
  double spread_mm = 0, spread_deg = 0;
  double waited_s = 0;  // from the request to the stored pose
};

// A 4x4 pose as JSON rows, and back (throws JournalError if it is not 4x4 numbers).
nlohmann::json pose_json(const Pose& T);
nlohmann::json covariance_json(const Matrix6& C);  // six rows of six
Matrix6 covariance_from_json(const nlohmann::json& j);
Pose pose_from_json(const nlohmann::json& j);

nlohmann::json to_json(const Snapshot& s);
Snapshot snapshot_from_json(const nlohmann::json& j);  // throws on a malformed record

class JournalError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class Journal {
 public:
  // Opens (creating if needed) `dir`/snapshots.journal and recovers it.
  explicit Journal(const std::string& dir);
  ~Journal();
  Journal(const Journal&) = delete;
  Journal& operator=(const Journal&) = delete;

  // Assigns the next sequence number, writes and syncs; returns the stored record.
  Snapshot append(Snapshot snapshot);
  std::vector<Snapshot> since(std::int64_t seq) const;
  std::int64_t last_seq() const;
  std::int64_t last_epoch() const;
  // What recovery found wrong (a torn tail, a corrupt record), one sentence each.
  const std::vector<std::string>& recovery_report() const { return report_; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  int fd_ = -1;
  mutable std::mutex mutex_;
  std::vector<Snapshot> records_;
  std::vector<std::string> report_;
};

// Small state files beside the journal (the site origin, the held pose),
// replaced whole: a reader finds the old content or the new, never a mix.
// With `sync` the new content is on disk when this returns. Throw JournalError.
void replace_state_file(const std::string& path, const std::string& text, bool sync);
void remove_state_file(const std::string& path);     // durably; absent is fine
std::optional<std::string> read_state_file(const std::string& path);  // nullopt: absent

// The thesis' ScannerPose.txt: "Scan: N" and the 4x4 scanner pose, 15
// significant digits; lengths in mm or m.
std::string scanner_pose_text(const std::vector<Snapshot>& snapshots, bool millimetres);

}  // namespace vodom
