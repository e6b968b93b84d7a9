// The held pose and the site origin as small JSON files.
#include "daemon/state.h"

#include <cmath>
#include <filesystem>
#include <iomanip>
#include <sstream>

#include <nlohmann/json.hpp>

#include "daemon/journal.h"

namespace vodom {
namespace {

std::string path_in(const std::string& dir, const char* name) { return (std::filesystem::path(dir) / name).string(); }

constexpr const char* kHeldPose = "held_pose.json";
constexpr const char* kSiteOrigin = "site_origin.json";

// The file's JSON, or nullopt (absent; unreadable, said in `warnings`).
std::optional<nlohmann::json> load_json(const std::string& path, std::vector<std::string>& warnings) {
  try {
    const auto text = read_state_file(path);
    if (!text) return std::nullopt;
    nlohmann::json j = nlohmann::json::parse(*text, nullptr, false);
    if (j.is_discarded() || !j.is_object()) {
      warnings.push_back(path + " is not a JSON object: ignored");
      return std::nullopt;
    }
    return j;
  } catch (const JournalError& e) {
    warnings.push_back(std::string(e.what()) + ": ignored");
    return std::nullopt;
  }
}

std::string seconds_text(double s) {
  std::ostringstream out;
  out << std::fixed << std::setprecision(1) << s;
  return out.str();
}

}  // namespace

bool rigid_transform(const Pose& T, double tolerance) {
  const Eigen::Matrix3d R = T.linear();
  return T.matrix().allFinite() && (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() < tolerance &&
         R.determinant() > 0 && T.matrix().row(3).isApprox(Eigen::RowVector4d(0, 0, 0, 1));
}

void save_held_pose(const std::string& dir, const HeldPose& p) {
  const nlohmann::json j = {{"epoch", p.epoch}, {"frame", p.frame}, {"wall_time", p.wall_time_s},
                            {"T", pose_json(p.T_origin_cam)}};
  replace_state_file(path_in(dir, kHeldPose), j.dump() + "\n", false);
}

std::optional<HeldPose> load_held_pose(const std::string& dir, std::vector<std::string>& warnings) {
  const std::string path = path_in(dir, kHeldPose);
  const auto j = load_json(path, warnings);
  if (!j) return std::nullopt;
  try {
    HeldPose p{j->at("epoch").get<std::int64_t>(), j->at("frame").get<std::int64_t>(),
               j->at("wall_time").get<double>(), pose_from_json(j->at("T"))};
    if (!rigid_transform(p.T_origin_cam)) throw JournalError("T is not a rigid transform");
    return p;
  } catch (const std::exception& e) {
    warnings.push_back(path + ": " + e.what() + ": ignored");
    return std::nullopt;
  }
}

void save_site_origin(const std::string& dir, const SiteOrigin& o) {
  const nlohmann::json j = {{"epoch", o.epoch}, {"frame", o.frame}, {"wall_time", o.wall_time_s},
                            {"T_site_origin", pose_json(o.T_site_origin)}};
  replace_state_file(path_in(dir, kSiteOrigin), j.dump() + "\n", true);
}

void clear_site_origin(const std::string& dir) { remove_state_file(path_in(dir, kSiteOrigin)); }

std::optional<SiteOrigin> load_site_origin(const std::string& dir, std::vector<std::string>& warnings) {
  const std::string path = path_in(dir, kSiteOrigin);
  const auto j = load_json(path, warnings);
  if (!j) return std::nullopt;
  try {
    SiteOrigin o{j->at("epoch").get<std::int64_t>(), pose_from_json(j->at("T_site_origin")),
                 j->at("frame").get<std::int64_t>(), j->at("wall_time").get<double>()};
    if (!rigid_transform(o.T_site_origin)) throw JournalError("T_site_origin is not a rigid transform");
    return o;
  } catch (const std::exception& e) {
    warnings.push_back(path + ": " + e.what() + ": ignored");
    return std::nullopt;
  }
}

StartState decide_start(const std::string& dir, std::int64_t journal_epoch, double resume_within_s,
                        double now_wall_s) {
  StartState start;
  const auto held = load_held_pose(dir, start.notes);
  const std::int64_t newest = std::max(journal_epoch, held ? held->epoch : 0);
  if (held && held->epoch == newest) {
    const double age_s = now_wall_s - held->wall_time_s;
    if (resume_within_s > 0 && age_s >= -1.0 && age_s <= resume_within_s) {
      start.epoch = held->epoch;
      start.pose = held->T_origin_cam;
      start.notes.push_back("resuming epoch " + std::to_string(held->epoch) + " from the pose held at frame " +
                            std::to_string(held->frame) + ", saved " + seconds_text(std::max(age_s, 0.0)) +
                            " s ago (what the rig moved while vodomd was down is not seen)");
    } else {
      start.notes.push_back("the held pose is " + seconds_text(age_s) + " s old (resume_within_s " +
                            seconds_text(resume_within_s) + "): a new epoch at a new origin");
    }
  }
  if (!start.pose) start.epoch = newest + 1;
  if (auto site = load_site_origin(dir, start.notes)) {
    if (site->epoch == start.epoch) {
      start.site = site;
      start.notes.push_back("site origin of epoch " + std::to_string(site->epoch) + " restored");
    } else {
      start.notes.push_back("the site origin set in epoch " + std::to_string(site->epoch) +
                            " does not hold in epoch " + std::to_string(start.epoch) + ": dropped; set it again");
      try {
        clear_site_origin(dir);
      } catch (const JournalError& e) {
        start.notes.push_back(e.what());
      }
    }
  }
  return start;
}

}  // namespace vodom
