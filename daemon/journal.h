// The snapshot journal: an append-only file in the state directory. A
// snapshot is on disk (written and fsync'ed, the directory too when the file
// is new) before append() returns, so an acknowledged snapshot survives a
// crash or a power cut. Each record is one line "<crc32> <json>" so that a
// torn last record is detected on recovery, reported and cut off. Besides
// the snapshots it holds their corrections (`correct`) and revisions (the
// map moved the keyframe a snapshot was measured from), one record each,
// applied to their snapshot as the journal is read; a record is never
// rewritten.
#pragma once

#include <cstdint>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include <sys/types.h>
#include <unistd.h>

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
  // The correction vodomd applied to its poses when this one was taken
  // (`correct`: corrected = T_correction * estimate, scanner frame); none:
  // the odometer's own.
  std::optional<Pose> T_correction;
  // Where the snapshot really was, as a registration found it (`correct`),
  // and when that was said; the newest correction record wins.
  std::optional<Pose> T_scanner_corrected;
  double corrected_wall_time_s = 0;
  // The odometer's segment the pose belongs to (0: the first since vodomd
  // started; another: begun after a loss that relocalization did not
  // repair, its relation to the first unknown).
  int segment = 0;
  // The keyframe the pose was measured from (OdometryResult::keyframe_id,
  // of this vodomd run only; 0: none) and the pose relative to it in the
  // odometer's frame, before any correction: what a revision starts from.
  std::uint64_t keyframe = 0;
  std::optional<Pose> T_kf_cam;
  // Of T_kf_cam (an increment in the camera's own frame, odometer axes):
  // what the frame added to its keyframe's uncertainty, which a revision
  // adds to the keyframe's as the map then holds it.
  std::optional<Matrix6> covariance_kf_cam;
  // Revised poses: T_origin_cam, T_scanner, T_site and segment above are the
  // newest revision's (0: as taken); `original` holds them as taken.
  int revision = 0;
  struct Original {
    Pose T_origin_cam = Pose::Identity(), T_scanner = Pose::Identity();
    std::optional<Pose> T_site;
    int segment = 0;
    std::optional<Matrix6> covariance;
  };
  std::optional<Original> original;
  std::string revised_reason;  // what moved the keyframe: loop_closed or relocalized
  std::int64_t revised_frame = 0;
  double revised_wall_time_s = 0;
};

// A new pose for snapshot `seq`: its keyframe moved (a loop closure, or a
// relocalization joining its segment to an earlier one).
struct Revision {
  std::int64_t seq = 0;
  Pose T_origin_cam = Pose::Identity(), T_scanner = Pose::Identity();
  int segment = 0;
  std::string reason;
  std::int64_t frame = 0;  // the frame whose closure moved it
  std::optional<Matrix6> covariance;  // of T_scanner, as the map now holds the keyframe's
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

// The system calls an append makes, so that a test can make them fail the
// way a dying disk does (EIO); the defaults are the kernel's.
struct JournalCalls {
  ssize_t (*pwrite)(int, const void*, std::size_t, off_t) = ::pwrite;
  int (*fdatasync)(int) = ::fdatasync;
};

// What the journal knows and can do, for `health`.
struct JournalStatus {
  std::string path;
  bool readable = false;  // its records are known (recovered from the disk)
  bool writable = false;  // open for appending
  std::int64_t records = 0;
  std::string problem;    // why it cannot store, or why the last append failed; empty when well
};

class Journal {
 public:
  // Opens (creating if needed) `dir`/snapshots.journal and recovers it. It
  // never throws for the disk: a journal that cannot be opened, or only read
  // (a read-only file system), says so in status(), and every append first
  // tries to open it again.
  explicit Journal(const std::string& dir, JournalCalls calls = {});
  ~Journal();
  Journal(const Journal&) = delete;
  Journal& operator=(const Journal&) = delete;

  // Assigns the next sequence number, writes and syncs; returns the stored
  // record. Throws JournalError, with the reason, if the record is not on
  // disk; then nothing was acknowledged, the record is cut off again where
  // that is possible, and the next append starts by recovering the file as
  // the disk has it (so a record the disk kept after all is found, and its
  // sequence number is never given twice).
  Snapshot append(Snapshot snapshot);
  // Appends a correction record for snapshot `seq` (durably, as append()
  // does) and returns the snapshot with it. Throws std::out_of_range when
  // there is no such snapshot (nothing is written), JournalError when the
  // disk refuses.
  Snapshot correct(std::int64_t seq, const Pose& T_scanner, double wall_time_s);
  // Appends a revision record for snapshot `r.seq` (durably; its T_site, if
  // it has one, moves with T_scanner) and returns the snapshot revised.
  // Throws as correct() does.
  Snapshot revise(const Revision& r, double wall_time_s);
  // Opens the journal again if it is not open for appending (the disk may be
  // back); appends do this by themselves.
  void retry();
  std::vector<Snapshot> since(std::int64_t seq) const;  // empty while not readable
  std::int64_t last_seq() const;
  std::int64_t last_epoch() const;
  JournalStatus status() const;
  // What recovery found wrong (a torn tail, a corrupt record, a journal it
  // could not open), one sentence each, over every opening.
  std::vector<std::string> recovery_report() const;
  const std::string& path() const { return path_; }

 private:
  void open_locked();
  // Writes one record line for `body` at the end and syncs it.
  void write_record_locked(const std::string& body);
  [[noreturn]] void fail_append_locked(const std::string& why);
  // The snapshot `seq` for a correction or a revision: throws JournalError
  // while the journal cannot be written, std::out_of_range if there is none.
  Snapshot& earlier_locked(std::int64_t seq);

  std::string dir_, path_;
  JournalCalls calls_;
  int fd_ = -1;           // open for appending, or -1
  off_t end_ = 0;         // where the next record goes
  bool readable_ = false;
  std::string open_problem_, append_problem_;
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

// The thesis' ScannerPose.txt: "Scan: N" and the 4x4 scanner pose (the
// corrected one where a correction came), 15 significant digits; lengths in
// mm or m.
std::string scanner_pose_text(const std::vector<Snapshot>& snapshots, bool millimetres);

}  // namespace vodom
