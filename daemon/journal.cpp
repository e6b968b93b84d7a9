// Journal file handling with POSIX I/O (write, fsync, ftruncate): the
// guarantees it needs are the kernel's, so no buffering layer sits between.
#include "daemon/journal.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <boost/crc.hpp>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>

#include "drivers/trajectory_file.h"

namespace vodom {
namespace {

std::uint32_t crc32(const std::string& text) {
  boost::crc_32_type crc;
  crc.process_bytes(text.data(), text.size());
  return crc.checksum();
}

std::string errno_text() { return std::strerror(errno); }

void sync_directory(const std::string& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) throw JournalError(dir + ": cannot open the directory to sync it: " + errno_text());
  const int rc = ::fsync(fd);
  ::close(fd);
  if (rc != 0) throw JournalError(dir + ": fsync of the directory failed: " + errno_text());
}

}  // namespace

namespace {

// A matrix as JSON rows of numbers, and back (throws JournalError naming `what`).
template <int N>
nlohmann::json rows_json(const Eigen::Matrix<double, N, N>& M) {
  nlohmann::json rows = nlohmann::json::array();
  for (int r = 0; r < N; ++r) {
    nlohmann::json row = nlohmann::json::array();
    for (int c = 0; c < N; ++c) row.push_back(M(r, c));
    rows.push_back(row);
  }
  return rows;
}

template <int N>
Eigen::Matrix<double, N, N> rows_from_json(const nlohmann::json& j, const char* what) {
  Eigen::Matrix<double, N, N> M;
  const std::string shape = std::string(what) + " is not " + std::to_string(N) + "x" + std::to_string(N) + " numbers";
  if (!j.is_array() || j.size() != N) throw JournalError(shape);
  for (int r = 0; r < N; ++r) {
    if (!j[r].is_array() || j[r].size() != N) throw JournalError(shape);
    for (int c = 0; c < N; ++c) {
      if (!j[r][c].is_number()) throw JournalError(shape);
      M(r, c) = j[r][c].get<double>();
    }
  }
  return M;
}

}  // namespace

nlohmann::json pose_json(const Pose& T) { return rows_json<4>(T.matrix()); }
nlohmann::json covariance_json(const Matrix6& C) { return rows_json<6>(C); }
Matrix6 covariance_from_json(const nlohmann::json& j) { return rows_from_json<6>(j, "covariance"); }

Pose pose_from_json(const nlohmann::json& j) {
  Pose T = Pose::Identity();
  T.matrix() = rows_from_json<4>(j, "matrix");
  return T;
}

nlohmann::json to_json(const Snapshot& s) {
  nlohmann::json j = {{"seq", s.seq},         {"epoch", s.epoch},   {"scan", s.label},
                      {"wall_time", s.wall_time_s}, {"frame", s.frame}, {"state", s.state},
                      {"quality", s.quality}, {"T", pose_json(s.T_origin_cam)}, {"T_scanner", pose_json(s.T_scanner)}};
  if (s.T_site) j["T_site"] = pose_json(*s.T_site);
  if (s.covariance) j["covariance"] = covariance_json(*s.covariance);
  if (s.still_frames > 0) {
    j["still"] = {{"frames", s.still_frames}, {"spread_mm", s.spread_mm}, {"spread_deg", s.spread_deg},
                  {"waited_s", s.waited_s}};
  }
  if (s.T_correction) j["T_correction"] = pose_json(*s.T_correction);
  j["segment"] = s.segment;
  if (s.T_scanner_corrected)
    j["corrected"] = {{"T_scanner", pose_json(*s.T_scanner_corrected)}, {"wall_time", s.corrected_wall_time_s}};
  // Of protocol 1.5.
  j["joined"] = s.segment == 0;
  if (s.keyframe != 0 && s.T_kf_cam) {
    j["keyframe"] = {{"id", s.keyframe}, {"T_kf_cam", pose_json(*s.T_kf_cam)}};
    // Of protocol 1.7.
    if (s.covariance_kf_cam) j["keyframe"]["covariance"] = covariance_json(*s.covariance_kf_cam);
  }
  j["revision"] = s.revision;
  if (s.original) {
    j["original"] = {{"T", pose_json(s.original->T_origin_cam)},
                     {"T_scanner", pose_json(s.original->T_scanner)},
                     {"segment", s.original->segment}};
    if (s.original->T_site) j["original"]["T_site"] = pose_json(*s.original->T_site);
    if (s.original->covariance) j["original"]["covariance"] = covariance_json(*s.original->covariance);
    j["revised"] = {{"reason", s.revised_reason}, {"frame", s.revised_frame}, {"wall_time", s.revised_wall_time_s}};
  }
  return j;
}

namespace {

// A revision record applied to its snapshot (as written, and as read back).
void apply_revision(Snapshot& s, const nlohmann::json& j) {
  if (!s.original) s.original = Snapshot::Original{s.T_origin_cam, s.T_scanner, s.T_site, s.segment, s.covariance};
  s.revision = j.at("revision").get<int>();
  s.T_origin_cam = pose_from_json(j.at("T"));
  s.T_scanner = pose_from_json(j.at("T_scanner"));
  if (j.contains("T_site")) s.T_site = pose_from_json(j.at("T_site"));
  s.segment = j.at("segment").get<int>();
  // Of protocol 1.7; a revision without one keeps the covariance the snapshot has.
  if (j.contains("covariance")) s.covariance = covariance_from_json(j.at("covariance"));
  s.revised_reason = j.at("reason").get<std::string>();
  s.revised_frame = j.at("frame").get<std::int64_t>();
  s.revised_wall_time_s = j.at("wall_time").get<double>();
}

}  // namespace

Snapshot snapshot_from_json(const nlohmann::json& j) {
  Snapshot s;
  try {
    s.seq = j.at("seq").get<std::int64_t>();
    s.epoch = j.at("epoch").get<std::int64_t>();
    s.label = j.at("scan").get<std::string>();
    s.wall_time_s = j.at("wall_time").get<double>();
    s.frame = j.at("frame").get<std::int64_t>();
    s.state = j.at("state").get<std::string>();
    s.quality = j.at("quality").get<double>();
    s.T_origin_cam = pose_from_json(j.at("T"));
    s.T_scanner = pose_from_json(j.at("T_scanner"));
    // Fields of protocol 1.1; older records have none.
    if (j.contains("T_site")) s.T_site = pose_from_json(j.at("T_site"));
    if (j.contains("covariance")) s.covariance = covariance_from_json(j.at("covariance"));
    if (j.contains("still")) {
      const nlohmann::json& still = j.at("still");
      s.still_frames = still.at("frames").get<int>();
      s.spread_mm = still.at("spread_mm").get<double>();
      s.spread_deg = still.at("spread_deg").get<double>();
      s.waited_s = still.at("waited_s").get<double>();
    }
    // Fields of protocol 1.2.
    if (j.contains("T_correction")) s.T_correction = pose_from_json(j.at("T_correction"));
    // Of protocol 1.3.
    if (j.contains("segment")) s.segment = j.at("segment").get<int>();
    if (j.contains("corrected")) {
      s.T_scanner_corrected = pose_from_json(j.at("corrected").at("T_scanner"));
      s.corrected_wall_time_s = j.at("corrected").at("wall_time").get<double>();
    }
    // Of protocol 1.5.
    if (j.contains("keyframe")) {
      s.keyframe = j.at("keyframe").at("id").get<std::uint64_t>();
      s.T_kf_cam = pose_from_json(j.at("keyframe").at("T_kf_cam"));
      if (j.at("keyframe").contains("covariance"))
        s.covariance_kf_cam = covariance_from_json(j.at("keyframe").at("covariance"));
    }
    if (j.contains("original")) {
      const nlohmann::json& o = j.at("original");
      s.original = Snapshot::Original{pose_from_json(o.at("T")), pose_from_json(o.at("T_scanner")), std::nullopt,
                                      o.at("segment").get<int>(), std::nullopt};
      if (o.contains("T_site")) s.original->T_site = pose_from_json(o.at("T_site"));
      if (o.contains("covariance")) s.original->covariance = covariance_from_json(o.at("covariance"));
      s.revision = j.at("revision").get<int>();
      s.revised_reason = j.at("revised").at("reason").get<std::string>();
      s.revised_frame = j.at("revised").at("frame").get<std::int64_t>();
      s.revised_wall_time_s = j.at("revised").at("wall_time").get<double>();
    }
  } catch (const nlohmann::json::exception& e) {
    throw JournalError(std::string("malformed record: ") + e.what());
  }
  return s;
}

Journal::Journal(const std::string& dir, JournalCalls calls)
    : dir_(dir), path_((std::filesystem::path(dir) / "snapshots.journal").string()), calls_(calls) {
  std::lock_guard lock(mutex_);
  open_locked();
}

void Journal::open_locked() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
  std::error_code ec;
  std::filesystem::create_directories(dir_, ec);
  if (ec && !std::filesystem::is_directory(dir_)) {
    open_problem_ = dir_ + ": cannot create the state directory: " + ec.message();
    report_.push_back(open_problem_);
    return;
  }
  const bool existed = std::filesystem::exists(path_, ec);
  std::string not_writable;
  int fd = ::open(path_.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0640);
  if (fd < 0) {
    not_writable = path_ + ": cannot open for writing: " + errno_text();
  } else if (!existed) {
    std::string why;
    if (::fsync(fd) != 0) {
      why = errno_text();
    } else {
      try {
        sync_directory(dir_);
      } catch (const JournalError& e) {
        why = e.what();
      }
    }
    if (!why.empty()) {
      not_writable = path_ + ": cannot make the new journal durable: " + why;
      ::close(fd);
      fd = -1;
    }
  }
  const bool writable = fd >= 0;
  if (!writable) {
    // Read what is there (a read-only file system still lets `snapshots` answer).
    fd = ::open(path_.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0 && errno == ENOENT) {
      records_.clear();
      readable_ = true;
      end_ = 0;
      open_problem_ = not_writable;
      return;
    }
    if (fd < 0) {
      open_problem_ = not_writable + "; cannot read it either: " + errno_text();
      report_.push_back(open_problem_);
      return;
    }
  }

  // Recovery: read everything, keep the good prefix, cut a torn tail.
  std::string content;
  char buffer[65536];
  for (;;) {
    const ssize_t n = ::pread(fd, buffer, sizeof buffer, static_cast<off_t>(content.size()));
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      // What an earlier opening read stays known: those records were acknowledged.
      open_problem_ = path_ + ": read failed: " + errno_text();
      report_.push_back(open_problem_);
      ::close(fd);
      return;
    }
    if (n == 0) break;
    content.append(buffer, static_cast<std::size_t>(n));
  }
  std::vector<Snapshot> records;
  std::size_t good_end = 0, pos = 0;
  int line_number = 0;
  while (pos < content.size()) {
    const std::size_t nl = content.find('\n', pos);
    ++line_number;
    const std::string where = path_ + ": record " + std::to_string(line_number);
    if (nl == std::string::npos) {
      report_.push_back(where + " is torn (" + std::to_string(content.size() - pos) +
                        " bytes without an end): " + (writable ? "cut off" : "ignored") +
                        "; it had not been acknowledged");
      break;
    }
    const std::string line = content.substr(pos, nl - pos);
    const std::size_t space = line.find(' ');
    bool ok = false, sound = false;  // read, and its checksum holds
    if (space == 8) {
      const std::string hex = line.substr(0, 8);
      char* end = nullptr;
      const unsigned long crc = std::strtoul(hex.c_str(), &end, 16);
      const std::string body = line.substr(9);
      if (end && *end == '\0' && crc == crc32(body)) {
        sound = true;
        try {
          const nlohmann::json j = nlohmann::json::parse(body);
          if (j.contains("correct") || j.contains("revise")) {
            // A correction or a revision of an earlier snapshot.
            const bool correction = j.contains("correct");
            const std::int64_t seq = j.at(correction ? "correct" : "revise").get<std::int64_t>();
            auto it = std::find_if(records.begin(), records.end(), [&](const Snapshot& r) { return r.seq == seq; });
            if (it == records.end()) {
              report_.push_back(where + (correction ? " corrects" : " revises") + " snapshot " + std::to_string(seq) +
                                ", which is not in the journal: skipped");
            } else if (correction) {
              it->T_scanner_corrected = pose_from_json(j.at("T_scanner"));
              it->corrected_wall_time_s = j.at("wall_time").get<double>();
            } else {
              Snapshot revised = *it;  // applied whole or not at all
              apply_revision(revised, j);
              *it = std::move(revised);
            }
            ok = true;
            pos = nl + 1;
            good_end = pos;
            continue;
          }
          records.push_back(snapshot_from_json(j));
          ok = true;
        } catch (const std::exception&) {
          ok = false;
        }
      }
    }
    if (!ok) {
      // A bad record in the middle cannot come from a torn write: keep what
      // follows, but say so loudly.
      report_.push_back(where + (sound ? " is not a record vodomd writes (its checksum holds): skipped"
                                       : " fails its checksum: skipped"));
    } else if (records.size() > 1 && records.back().seq <= records[records.size() - 2].seq) {
      report_.push_back(where + " has a sequence number that does not increase: skipped");
      records.pop_back();
    }
    pos = nl + 1;
    good_end = pos;
  }
  records_ = std::move(records);
  readable_ = true;
  end_ = static_cast<off_t>(good_end);
  if (!writable) {
    ::close(fd);
    open_problem_ = not_writable;
    return;
  }
  if (good_end < content.size() && (::ftruncate(fd, end_) != 0 || ::fsync(fd) != 0)) {
    open_problem_ = path_ + ": cannot cut the torn record: " + errno_text();
    ::close(fd);
    return;
  }
  fd_ = fd;
  open_problem_.clear();
}

Journal::~Journal() {
  if (fd_ >= 0) ::close(fd_);
}

void Journal::fail_append_locked(const std::string& why) {
  // Take back what may have reached the file; whatever the disk holds now is
  // read again by the next append.
  if (::ftruncate(fd_, end_) == 0) (void)calls_.fdatasync(fd_);
  ::close(fd_);
  fd_ = -1;
  append_problem_ = why;
  throw JournalError(why);
}

Snapshot Journal::append(Snapshot snapshot) {
  std::lock_guard lock(mutex_);
  if (fd_ < 0) open_locked();
  if (fd_ < 0) throw JournalError(open_problem_.empty() ? append_problem_ : open_problem_);
  snapshot.seq = records_.empty() ? 1 : records_.back().seq + 1;
  write_record_locked(to_json(snapshot).dump(-1, ' ', false, nlohmann::json::error_handler_t::replace));
  records_.push_back(snapshot);
  return snapshot;
}

Snapshot& Journal::earlier_locked(std::int64_t seq) {
  if (fd_ < 0) open_locked();
  // Which snapshots there are is known only once the journal could be read.
  if (!readable_) throw JournalError(open_problem_.empty() ? append_problem_ : open_problem_);
  auto it = std::find_if(records_.begin(), records_.end(), [&](const Snapshot& r) { return r.seq == seq; });
  if (it == records_.end()) throw std::out_of_range("there is no snapshot " + std::to_string(seq) + " in the journal");
  if (fd_ < 0) throw JournalError(open_problem_.empty() ? append_problem_ : open_problem_);
  return *it;
}

Snapshot Journal::correct(std::int64_t seq, const Pose& T_scanner, double wall_time_s) {
  std::lock_guard lock(mutex_);
  Snapshot& s = earlier_locked(seq);
  const nlohmann::json j = {{"correct", seq}, {"T_scanner", pose_json(T_scanner)}, {"wall_time", wall_time_s}};
  write_record_locked(j.dump());
  s.T_scanner_corrected = T_scanner;
  s.corrected_wall_time_s = wall_time_s;
  return s;
}

Snapshot Journal::revise(const Revision& r, double wall_time_s) {
  std::lock_guard lock(mutex_);
  Snapshot& s = earlier_locked(r.seq);
  nlohmann::json j = {{"revise", r.seq},        {"revision", s.revision + 1},
                      {"T", pose_json(r.T_origin_cam)}, {"T_scanner", pose_json(r.T_scanner)},
                      {"segment", r.segment},   {"reason", r.reason},
                      {"frame", r.frame},       {"wall_time", wall_time_s}};
  if (r.covariance) j["covariance"] = covariance_json(*r.covariance);
  // The site origin stays where it was set: the snapshot's site pose moves as its scanner pose does.
  if (s.T_site) j["T_site"] = pose_json(*s.T_site * s.T_scanner.inverse(Eigen::Isometry) * r.T_scanner);
  write_record_locked(j.dump());
  apply_revision(s, j);
  return s;
}

void Journal::write_record_locked(const std::string& body) {
  char crc[16];
  std::snprintf(crc, sizeof crc, "%08x ", crc32(body));
  const std::string record = crc + body + "\n";
  std::size_t written = 0;
  while (written < record.size()) {
    const ssize_t n = calls_.pwrite(fd_, record.data() + written, record.size() - written,
                                    end_ + static_cast<off_t>(written));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) fail_append_locked(path_ + ": write failed: " + (n == 0 ? std::string("nothing written") : errno_text()));
    written += static_cast<std::size_t>(n);
  }
  if (calls_.fdatasync(fd_) != 0) fail_append_locked(path_ + ": fsync failed: " + errno_text());
  end_ += static_cast<off_t>(record.size());
  append_problem_.clear();
}

void Journal::retry() {
  std::lock_guard lock(mutex_);
  if (fd_ < 0) open_locked();
}

JournalStatus Journal::status() const {
  std::lock_guard lock(mutex_);
  JournalStatus st;
  st.path = path_;
  st.readable = readable_;
  st.writable = fd_ >= 0;
  st.records = static_cast<std::int64_t>(records_.size());
  st.problem = !open_problem_.empty() ? open_problem_ : append_problem_;
  return st;
}

std::vector<std::string> Journal::recovery_report() const {
  std::lock_guard lock(mutex_);
  return report_;
}

std::vector<Snapshot> Journal::since(std::int64_t seq) const {
  std::lock_guard lock(mutex_);
  std::vector<Snapshot> out;
  for (const Snapshot& s : records_)
    if (s.seq > seq) out.push_back(s);
  return out;
}

std::int64_t Journal::last_seq() const {
  std::lock_guard lock(mutex_);
  return records_.empty() ? 0 : records_.back().seq;
}

std::int64_t Journal::last_epoch() const {
  std::lock_guard lock(mutex_);
  return records_.empty() ? 0 : records_.back().epoch;
}

void replace_state_file(const std::string& path, const std::string& text, bool sync) {
  const std::string dir = std::filesystem::path(path).parent_path().string();
  const std::string temporary = path + ".new";
  const int fd = ::open(temporary.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0640);
  if (fd < 0) throw JournalError(temporary + ": cannot create: " + errno_text());
  std::string failure;
  std::size_t written = 0;
  while (failure.empty() && written < text.size()) {
    const ssize_t n = ::write(fd, text.data() + written, text.size() - written);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) failure = "write failed: " + errno_text();
    if (n > 0) written += static_cast<std::size_t>(n);
  }
  if (failure.empty() && sync && ::fsync(fd) != 0) failure = "fsync failed: " + errno_text();
  ::close(fd);
  if (!failure.empty()) {
    ::unlink(temporary.c_str());
    throw JournalError(path + ": not replaced: " + failure);
  }
  if (::rename(temporary.c_str(), path.c_str()) != 0) {
    const std::string why = errno_text();
    ::unlink(temporary.c_str());
    throw JournalError(path + ": not replaced: rename failed: " + why);
  }
  if (sync) sync_directory(dir);
}

void remove_state_file(const std::string& path) {
  if (::unlink(path.c_str()) != 0) {
    if (errno == ENOENT) return;
    throw JournalError(path + ": cannot remove: " + errno_text());
  }
  sync_directory(std::filesystem::path(path).parent_path().string());
}

std::optional<std::string> read_state_file(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    if (errno == ENOENT) return std::nullopt;
    throw JournalError(path + ": cannot open: " + errno_text());
  }
  std::string content;
  char buffer[4096];
  for (;;) {
    const ssize_t n = ::read(fd, buffer, sizeof buffer);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      const std::string why = errno_text();
      ::close(fd);
      throw JournalError(path + ": read failed: " + why);
    }
    if (n == 0) break;
    content.append(buffer, static_cast<std::size_t>(n));
    if (content.size() > (1 << 20)) {
      ::close(fd);
      throw JournalError(path + ": larger than a state file can be");
    }
  }
  ::close(fd);
  return content;
}

std::string scanner_pose_text(const std::vector<Snapshot>& snapshots, bool millimetres) {
  std::vector<NumberedPose> poses;
  for (const Snapshot& s : snapshots)
    poses.push_back({static_cast<long long>(s.seq), s.T_scanner_corrected.value_or(s.T_scanner)});
  return scanner_pose_text(poses, millimetres);
}

}  // namespace vodom
