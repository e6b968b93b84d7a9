// The network side of vodomd: Boost.Asio acceptors (TCP and a Unix socket),
// one session per client, the request handler. Everything network runs on
// the io_context's one thread; snapshots, resets and image encoding run on a
// small pool and post their replies back.
#pragma once

#include <utility>  // before Asio: Boost 1.74 with C++20 needs it (std::exchange)
#include <boost/asio.hpp>
#include <map>
#include <memory>
#include <functional>
#include <optional>
#include <set>
#include <string>

#include "daemon/config.h"
#include "daemon/journal.h"
#include "daemon/pipeline.h"
#include "proto/protocol.h"
#include "daemon/state.h"

namespace vodom {

class SessionBase;

// A TCP acceptor bound and listening on "HOST:PORT"; throws
// std::runtime_error naming the address.
std::shared_ptr<boost::asio::ip::tcp::acceptor> bind_tcp(boost::asio::io_context& io, const std::string& address);

class Server {
 public:
  Server(boost::asio::io_context& io, const Config& config, Pipeline& pipeline, Journal& journal,
         std::string version, std::optional<SiteOrigin> site = std::nullopt);
  ~Server();

  // Binds every listen address and the Unix socket; throws std::runtime_error
  // naming the address that failed. Starts saving the held pose every second.
  void listen();
  // Closes the acceptors and every session; saves the held pose a last time.
  void stop();

  std::size_t sessions() const { return sessions_.size(); }

  // A snapshot as `snapshot` takes it (waiting for the rig to stand still
  // unless the request says not to), for the status page too; `done` gets
  // the reply on the network thread.
  void take_snapshot(const proto::Request& request, std::function<void(const nlohmann::ordered_json&)> done);
  // Whether a client at this address may send control commands.
  bool allowed(const std::optional<boost::asio::ip::address>& address, bool trusted) const;
  // May this control command run? The `allow` list, the token (compared in
  // constant time) and at most `control_burst` commands at once, then
  // `control_per_s` a second, per address (trusted local clients: no limit).
  // The refusal, `forbidden` or `rate_limited`, or nothing.
  std::optional<proto::Error> admit_control(const proto::Request& request,
                                            const std::optional<boost::asio::ip::address>& address, bool trusted,
                                            const std::string& peer);
  // The latest image with the tracked features, as a JPEG of at most max_bytes (empty: no image yet).
  std::vector<unsigned char> view_jpeg(std::size_t max_bytes, int* width = nullptr, int* height = nullptr,
                                       std::int64_t* frame = nullptr) const;
  nlohmann::ordered_json health_fields() const;
  nlohmann::ordered_json journal_fields() const;
  Journal& journal() { return journal_; }
  Pipeline& pipeline() { return pipeline_; }
  boost::asio::thread_pool& pool() { return pool_; }

  // Used by sessions.
  // Answers one request line; false when the reply comes later (computed
  // off this thread), in which case the session reads on only after it.
  bool handle(const std::shared_ptr<SessionBase>& session, const std::string& line);
  void leave(const std::shared_ptr<SessionBase>& session);
  PoseReport report() const;
  nlohmann::ordered_json pose_fields(const PoseReport& report) const;
  const Config& config() const { return config_; }
  boost::asio::io_context& io() { return io_; }

 private:
  template <typename Protocol>
  void accept(std::shared_ptr<typename Protocol::acceptor> acceptor, bool trusted);
  void admit(const std::shared_ptr<SessionBase>& session);
  nlohmann::ordered_json view_fields(const nlohmann::ordered_json& id) const;
  nlohmann::ordered_json pose_at_reply(const proto::Request& request) const;
  // The fields every pose carries: T, T_scanner (and T_site), position, quaternion.
  nlohmann::ordered_json placed_fields(std::int64_t epoch, const Pose& T_origin_cam, const Pose& T_scanner,
                                       const std::optional<Matrix6>& covariance) const;
  // Runs `work` on the pool; its reply is sent from the network thread, then
  // the session reads on.
  void answer_later(const std::shared_ptr<SessionBase>& session, std::function<nlohmann::ordered_json()> work);
  void reply_and_resume(const std::shared_ptr<SessionBase>& session, const nlohmann::ordered_json& reply);
  // snapshot: now, or once the rig is still (polling the history each
  // frame); `done` gets the reply on the network thread.
  using Reply = std::function<void(const nlohmann::ordered_json&)>;
  void snapshot_now(const proto::Request& request, Reply done);
  void snapshot_at_rest(const proto::Request& request, std::int64_t asked_ns, Reply done);
  void store_snapshot(Snapshot snapshot, const nlohmann::ordered_json& id, Reply done);
  // set_origin: ties the site to the newest frame's pose once that frame's
  // keyframe work has settled it (polling each few milliseconds, to a limit).
  void set_origin(const std::shared_ptr<SessionBase>& session, const proto::Request& request,
                  std::int64_t asked_ns = 0);
  void correct(const std::shared_ptr<SessionBase>& session, const proto::Request& request);
  void save_held_pose_soon();
  // Stores the pipeline's revisions of snapshots (their keyframes moved) and
  // tells watchers; what the disk refuses waits for the next look.
  void store_revisions();
  std::optional<HeldPose> held_pose_now() const;  // of the latest frame; none before the first

  boost::asio::io_context& io_;
  Config config_;
  Pipeline& pipeline_;
  Journal& journal_;
  std::string version_;
  std::vector<Network> allow_;
  boost::asio::thread_pool pool_{1};
  std::vector<std::shared_ptr<boost::asio::ip::tcp::acceptor>> tcp_acceptors_;
  std::shared_ptr<boost::asio::local::stream_protocol::acceptor> unix_acceptor_;
  std::set<std::shared_ptr<SessionBase>> sessions_;
  std::int64_t started_ns_;
  bool stopped_ = false;
  std::optional<SiteOrigin> site_;  // read and written on the network thread only
  // The live pose follows a correction of a snapshot taken since this start
  // (its frame's wall time; the pipeline checks the epoch, and that no newer
  // one holds).
  double started_wall_s_ = 0;
  boost::asio::steady_timer held_timer_;
  std::int64_t held_frame_ = -2;    // the frame last saved as the held pose
  std::int64_t held_epoch_ = -1;
  struct Bucket {
    double tokens = 0;
    std::int64_t at_ns = 0;
  };
  std::map<std::string, Bucket> control_buckets_;  // per address; the full ones are pruned
  bool held_saving_ = false;
  std::string held_problem_;     // the last held-pose failure logged, empty when saved
  bool journal_retrying_ = false;
  std::vector<Revision> revisions_waiting_;  // taken from the pipeline, not yet stored
  bool revising_ = false;
  std::string revise_problem_;  // the last failure logged, empty when stored
};

}  // namespace vodom
