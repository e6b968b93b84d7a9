// Sessions and request handling. A session reads newline-terminated requests
// (bounded), answers each with one line, and keeps a bounded output queue: a
// client that stops reading is dropped instead of holding the daemon back.
#include "daemon/server.h"

#include <sys/stat.h>
#include <sys/timex.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>

#include <Eigen/Geometry>
#include <deque>
#include <iomanip>
#include <optional>
#include <sstream>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/metrics.h"
#include "daemon/log.h"
#include "daemon/report.h"
#include "proto/base64.h"
#include "proto/protocol.h"

namespace vodom {
namespace asio = boost::asio;
using json = nlohmann::ordered_json;

class SessionBase : public std::enable_shared_from_this<SessionBase> {
 public:
  SessionBase(Server& server, bool trusted)
      : server_(server),
        trusted_(trusted),
        idle_(server.io()),
        watch_timer_(server.io()),
        in_(server.config().max_line_bytes + 1) {}
  virtual ~SessionBase() = default;
  virtual void start() = 0;
  virtual void close() = 0;
  // Reads the next request: after a reply that was computed off the network
  // thread, so that replies keep the order of the requests and each request
  // sees the effect of the one before.
  virtual void resume() = 0;

  // Queues one reply line; drops the client when its backlog is too large.
  void send(const std::string& line) {
    if (closed_) return;
    if (queued_bytes_ + line.size() > server_.config().max_output_bytes) {
      log::warning(peer_ + ": not reading its replies; dropped");
      close();
      return;
    }
    queued_bytes_ += line.size();
    out_.push_back(line);
    if (out_.size() == 1) write_next();
  }
  void send(const json& reply) { send(proto::to_line(reply)); }
  // Sends one last line and closes once it is written (the client can read why).
  void send_and_close(const json& reply) {
    send(reply);
    closing_after_write_ = true;
    if (out_.empty()) close();
  }

  void set_watch(bool enable, double rate_hz) {
    // Events from now on: a relocalization before the watch began is not news.
    if (enable && !watching_) {
      const Latest& l = server_.report().latest;
      relocalizations_seen_ = l.relocalized.count;
      loop_closures_seen_ = l.loop_closed.count;
    }
    watching_ = enable;
    watch_period_ = std::chrono::microseconds(static_cast<std::int64_t>(1e6 / rate_hz));
    watch_timer_.cancel();
    if (enable) {
      arm_watch();
    } else {
      touch();
    }
  }

  bool trusted() const { return trusted_; }
  bool watching() const { return watching_; }
  // The client's address (TCP clients only).
  const std::optional<asio::ip::address>& address() const { return address_; }
  const std::string& peer() const { return peer_; }

 protected:
  virtual void write_next() = 0;

  void arm_watch() {
    watch_timer_.expires_after(watch_period_);
    watch_timer_.async_wait([self = shared_from_this()](const boost::system::error_code& ec) {
      if (ec || self->closed_ || !self->watching_) return;
      const PoseReport report = self->server_.report();
      const Latest& l = report.latest;
      // The odometer recognised a place from before a loss, or one of its
      // own walk: the pose jumped there (and, closing a loop, the map's
      // keyframes moved to agree).
      auto tell = [&](const char* event, const Latest::Jumps& jumps, std::int64_t& seen) {
        if (jumps.count <= seen) return;
        seen = jumps.count;
        self->send(proto::ok_reply("event", nullptr,
                                   {{"event", event},
                                    {"frame", jumps.frame},
                                    {"segment", l.segment},
                                    {"jump_mm", jumps.mm},
                                    {"jump_deg", jumps.deg}}));
      };
      tell("relocalized", l.relocalized, self->relocalizations_seen_);
      tell("loop_closed", l.loop_closed, self->loop_closures_seen_);
      self->send(proto::ok_reply("pose", nullptr, self->server_.pose_fields(report)));
      self->arm_watch();
    });
  }

  void touch() {
    if (watching_) return;
    idle_.expires_after(
        std::chrono::milliseconds(static_cast<std::int64_t>(1e3 * server_.config().idle_timeout_s)));
    idle_.async_wait([weak = weak_from_this()](const boost::system::error_code& ec) {
      auto self = weak.lock();
      if (ec || !self || self->watching_) return;
      self->send_and_close(proto::error_reply({"idle_timeout", "no request for too long; closing", nullptr}));
    });
  }

  Server& server_;
  bool trusted_;
  std::optional<asio::ip::address> address_;
  std::string peer_ = "client";
  asio::steady_timer idle_, watch_timer_;
  std::chrono::microseconds watch_period_{100000};
  bool watching_ = false;
  std::int64_t relocalizations_seen_ = 0, loop_closures_seen_ = 0;
  std::deque<std::string> out_;
  std::size_t queued_bytes_ = 0;
  bool closed_ = false;
  bool closing_after_write_ = false;
  asio::streambuf in_;
};

namespace {

template <typename Protocol>
class Session : public SessionBase {
 public:
  Session(Server& server, typename Protocol::socket socket, bool trusted)
      : SessionBase(server, trusted), socket_(std::move(socket)) {
    if constexpr (std::is_same_v<Protocol, asio::ip::tcp>) {
      boost::system::error_code ec;
      const auto endpoint = socket_.remote_endpoint(ec);
      if (!ec) {
        address_ = endpoint.address();
        peer_ = endpoint.address().to_string() + ":" + std::to_string(endpoint.port());
      }
      socket_.set_option(asio::ip::tcp::no_delay(true), ec);
      // A modest kernel buffer: a client that stops reading fills it soon and
      // is then held to max_output_bytes instead of megabytes of kernel memory.
      socket_.set_option(asio::socket_base::send_buffer_size(65536), ec);
    } else {
      peer_ = "unix socket client";
    }
  }

  void start() override {
    touch();
    read_next();
  }

  void resume() override {
    if (!closed_ && !closing_after_write_) read_next();
  }

  void close() override {
    if (closed_) return;
    closed_ = true;
    boost::system::error_code ec;
    idle_.cancel();
    watch_timer_.cancel();
    socket_.shutdown(Protocol::socket::shutdown_both, ec);
    socket_.close(ec);
    server_.leave(shared_from_this());
  }

 private:
  void read_next() {
    asio::async_read_until(
        socket_, in_, '\n',
        [self = std::static_pointer_cast<Session>(shared_from_this())](const boost::system::error_code& ec,
                                                                       std::size_t n) {
          if (self->closed_) return;
          if (ec == asio::error::not_found) {
            self->send(proto::error_reply({"line_too_long",
                                           "request line longer than " +
                                               std::to_string(self->server_.config().max_line_bytes) +
                                               " bytes; closing",
                                           nullptr}));
            self->closing_after_write_ = true;
            return;
          }
          if (ec) {
            self->close();
            return;
          }
          std::string line(asio::buffers_begin(self->in_.data()),
                           asio::buffers_begin(self->in_.data()) + static_cast<std::ptrdiff_t>(n) - 1);
          self->in_.consume(n);
          self->touch();
          // A request answered later holds the ones behind it until its reply is sent.
          const bool answered = self->server_.handle(self, line);
          if (answered && !self->closing_after_write_) self->read_next();
        });
  }

  void write_next() override {
    asio::async_write(socket_, asio::buffer(out_.front()),
                      [self = std::static_pointer_cast<Session>(shared_from_this())](
                          const boost::system::error_code& ec, std::size_t) {
                        if (self->closed_) return;
                        if (ec) {
                          self->close();
                          return;
                        }
                        self->queued_bytes_ -= self->out_.front().size();
                        self->out_.pop_front();
                        if (!self->out_.empty()) {
                          self->write_next();
                        } else if (self->closing_after_write_) {
                          self->close();
                        }
                      });
  }

  typename Protocol::socket socket_;
};

json matrix_json(const Pose& T) { return json(pose_json(T)); }

// Whether the system clock is kept in step (NTP or PTP through the kernel's
// discipline): adjtimex with no change asks it.
json clock_fields() {
  timex tx{};
  const int state = ::adjtimex(&tx);
  if (state < 0) return {{"synchronised", nullptr}, {"reason", std::string("adjtimex: ") + std::strerror(errno)}};
  const bool synced = state != TIME_ERROR && (tx.status & STA_UNSYNC) == 0;
  return {{"synchronised", synced},
          {"max_error_ms", 1e-3 * static_cast<double>(tx.maxerror)},
          {"estimated_error_ms", 1e-3 * static_cast<double>(tx.esterror)}};
}

}  // namespace

std::shared_ptr<asio::ip::tcp::acceptor> bind_tcp(asio::io_context& io, const std::string& address) {
  const auto [host, port] = split_host_port(address);
  boost::system::error_code ec;
  const auto ip = asio::ip::make_address(host, ec);
  if (ec) throw std::runtime_error("listen address '" + address + "': '" + host + "' is not an IP address");
  auto acceptor = std::make_shared<asio::ip::tcp::acceptor>(io);
  const asio::ip::tcp::endpoint endpoint(ip, static_cast<unsigned short>(port));
  acceptor->open(endpoint.protocol(), ec);
  if (!ec) acceptor->set_option(asio::ip::tcp::acceptor::reuse_address(true), ec);
  if (!ec) acceptor->bind(endpoint, ec);
  if (!ec) acceptor->listen(asio::socket_base::max_listen_connections, ec);
  if (ec) throw std::runtime_error("cannot listen on " + address + ": " + ec.message());
  return acceptor;
}

Server::Server(asio::io_context& io, const Config& config, Pipeline& pipeline, Journal& journal,
               std::string version, std::optional<SiteOrigin> site)
    : io_(io),
      config_(config),
      pipeline_(pipeline),
      journal_(journal),
      version_(std::move(version)),
      started_ns_(monotonic_ns()),
      site_(std::move(site)),
      started_wall_s_(seconds(wall_ns())),
      held_timer_(io) {
  for (const std::string& a : config_.allow) allow_.push_back(parse_network(a));
}

Server::~Server() {
  stop();
  pool_.join();
}

void Server::listen() {
  for (const std::string& address : config_.listen) {
    auto acceptor = bind_tcp(io_, address);
    tcp_acceptors_.push_back(acceptor);
    accept<asio::ip::tcp>(acceptor, false);
    log::info("listening on " + address);
  }
  if (!config_.unix_socket.empty()) {
    std::error_code fec;
    std::filesystem::create_directories(std::filesystem::path(config_.unix_socket).parent_path(), fec);
    ::unlink(config_.unix_socket.c_str());  // a stale socket from a previous run
    boost::system::error_code ec;
    unix_acceptor_ = std::make_shared<asio::local::stream_protocol::acceptor>(io_);
    const asio::local::stream_protocol::endpoint endpoint(config_.unix_socket);
    unix_acceptor_->open(endpoint.protocol(), ec);
    if (!ec) unix_acceptor_->bind(endpoint, ec);
    if (!ec) unix_acceptor_->listen(asio::socket_base::max_listen_connections, ec);
    if (ec) throw std::runtime_error("cannot listen on " + config_.unix_socket + ": " + ec.message());
    ::chmod(config_.unix_socket.c_str(), 0660);
    accept<asio::local::stream_protocol>(unix_acceptor_, true);
    log::info("listening on " + config_.unix_socket);
  }
  save_held_pose_soon();
}

std::optional<HeldPose> Server::held_pose_now() const {
  const Latest l = pipeline_.latest();
  if (!l.has_frame) return std::nullopt;
  return HeldPose{l.epoch, l.frame, seconds(l.t_wall_ns), l.T_origin_cam};
}

void Server::save_held_pose_soon() {
  held_timer_.expires_after(std::chrono::seconds(1));
  held_timer_.async_wait([this](const boost::system::error_code& ec) {
    if (ec || stopped_) return;
    const std::optional<HeldPose> held = held_pose_now();
    if (held && (held->frame != held_frame_ || held->epoch != held_epoch_) && !held_saving_) {
      held_frame_ = held->frame;
      held_epoch_ = held->epoch;
      held_saving_ = true;
      asio::post(pool_, [this, held = *held] {
        std::string problem;
        try {
          save_held_pose(config_.state_dir, held);
        } catch (const std::exception& e) {
          problem = std::string("held pose not saved: ") + e.what();
        }
        asio::post(io_, [this, problem] {
          held_saving_ = false;
          // Once per problem, not once a second.
          if (problem != held_problem_) {
            if (!problem.empty()) log::warning(problem);
            else log::info("held pose saved again");
            held_problem_ = problem;
          }
        });
      });
    }
    // A journal that could not be opened is tried again (the disk may be back).
    if (!journal_retrying_ && !journal_.status().writable) {
      journal_retrying_ = true;
      asio::post(pool_, [this] {
        journal_.retry();
        asio::post(io_, [this] { journal_retrying_ = false; });
      });
    }
    store_revisions();
    save_held_pose_soon();
  });
}

void Server::store_revisions() {
  for (Revision& r : pipeline_.take_revisions()) revisions_waiting_.push_back(std::move(r));
  if (revising_ || revisions_waiting_.empty()) return;
  revising_ = true;
  asio::post(pool_, [this, todo = revisions_waiting_] {
    std::vector<json> events;
    std::size_t done = 0;
    std::string problem;
    for (std::size_t i = 0; i < todo.size(); ++i) {
      const Revision& r = todo[i];
      // A newer revision of the same snapshot waits behind it: that one is stored.
      if (std::any_of(todo.begin() + static_cast<std::ptrdiff_t>(i) + 1, todo.end(),
                      [&](const Revision& later) { return later.seq == r.seq; })) {
        ++done;
        continue;
      }
      try {
        const Snapshot s = journal_.revise(r, seconds(wall_ns()));
        const Pose moved = s.original->T_scanner.inverse(Eigen::Isometry) * s.T_scanner;
        const double mm = 1e3 * moved.translation().norm(), deg = rotation_angle_deg(moved.linear());
        events.push_back(proto::ok_reply("event", nullptr,
                                         {{"event", "revised"}, {"seq", s.seq}, {"revision", s.revision},
                                          {"reason", r.reason}, {"frame", r.frame}, {"segment", s.segment},
                                          {"moved_mm", mm}, {"moved_deg", deg}}));
        log::info("snapshot " + std::to_string(s.seq) + " revised (" + r.reason + " at frame " +
                  std::to_string(r.frame) + "): " + std::to_string(mm) + " mm, " + std::to_string(deg) +
                  " deg from its pose as taken");
      } catch (const std::out_of_range& e) {
        log::warning(std::string("revision not stored: ") + e.what());  // nothing to revise
      } catch (const std::exception& e) {
        problem = std::string("revision of snapshot ") + std::to_string(r.seq) + " not stored yet: " + e.what();
        break;
      }
      ++done;
    }
    asio::post(io_, [this, done, events = std::move(events), problem] {
      revisions_waiting_.erase(revisions_waiting_.begin(),
                               revisions_waiting_.begin() + static_cast<std::ptrdiff_t>(done));
      revising_ = false;
      if (problem != revise_problem_) {
        if (!problem.empty()) log::warning(problem + "; tried again each second");
        else log::info("revisions stored again");
        revise_problem_ = problem;
      }
      for (const json& event : events)
        for (const auto& session : sessions_)
          if (session->watching()) session->send(event);
    });
  });
}

template <typename Protocol>
void Server::accept(std::shared_ptr<typename Protocol::acceptor> acceptor, bool trusted) {
  acceptor->async_accept(
      [this, acceptor, trusted](const boost::system::error_code& ec, typename Protocol::socket socket) {
        if (stopped_) return;
        if (!ec) {
          admit(std::make_shared<Session<Protocol>>(*this, std::move(socket), trusted));
        } else if (ec != asio::error::operation_aborted) {
          log::warning(std::string("accept failed: ") + ec.message());
        }
        if (acceptor->is_open()) accept<Protocol>(acceptor, trusted);
      });
}

void Server::admit(const std::shared_ptr<SessionBase>& session) {
  sessions_.insert(session);
  if (static_cast<int>(sessions_.size()) > config_.max_clients) {
    // Told why, then closed once the line is written; none of its requests is read.
    session->send_and_close(proto::error_reply(
        {"busy", "too many clients (" + std::to_string(config_.max_clients) + "); try later", nullptr}));
    return;
  }
  session->start();
  session->send(proto::banner(version_));
}

void Server::leave(const std::shared_ptr<SessionBase>& session) { sessions_.erase(session); }

void Server::stop() {
  if (stopped_) return;
  stopped_ = true;
  held_timer_.cancel();
  // Revisions not yet stored: now, or never (snapshots follow their
  // keyframes within one run only).
  for (Revision& r : pipeline_.take_revisions()) revisions_waiting_.push_back(std::move(r));
  if (!revising_) {
    for (const Revision& r : revisions_waiting_) {
      try {
        journal_.revise(r, seconds(wall_ns()));
      } catch (const std::exception& e) {
        log::warning("revision of snapshot " + std::to_string(r.seq) + " not stored: " + e.what());
      }
    }
    revisions_waiting_.clear();
  }
  if (const std::optional<HeldPose> held = held_pose_now()) {
    try {
      save_held_pose(config_.state_dir, *held);
    } catch (const std::exception& e) {
      log::warning(std::string("held pose not saved: ") + e.what());
    }
  }
  boost::system::error_code ec;
  for (auto& a : tcp_acceptors_) a->close(ec);
  if (unix_acceptor_) {
    unix_acceptor_->close(ec);
    ::unlink(config_.unix_socket.c_str());
  }
  const auto all = sessions_;
  for (const auto& s : all) s->close();
}

namespace {

// Equal strings, in a time that does not tell how much of a guess was right.
bool same_secret(const std::string& given, const std::string& secret) {
  unsigned char differ = given.size() != secret.size() ? 1 : 0;
  for (std::size_t i = 0; i < secret.size(); ++i)
    differ |= static_cast<unsigned char>(secret[i] ^ (i < given.size() ? given[i] : '\0'));
  return differ == 0;
}

}  // namespace

std::optional<proto::Error> Server::admit_control(const proto::Request& r,
                                                  const std::optional<asio::ip::address>& address, bool trusted,
                                                  const std::string& peer) {
  const std::string command = proto::to_string(r.command);
  if (!allowed(address, trusted))
    return proto::Error{"forbidden", command + " is not allowed from " + peer + " (see 'allow' in the config)", r.id};
  if (!trusted && address && config_.control_per_s > 0) {
    // A token bucket per address: reconnecting does not refill it.
    const std::int64_t now = monotonic_ns();
    const std::string key = address->to_string();
    auto [it, fresh] = control_buckets_.try_emplace(key, Bucket{static_cast<double>(config_.control_burst), now});
    Bucket& b = it->second;
    b.tokens = std::min<double>(config_.control_burst, b.tokens + config_.control_per_s * 1e-9 * static_cast<double>(now - b.at_ns));
    b.at_ns = now;
    if (b.tokens < 1) {
      const double wait_s = (1 - b.tokens) / config_.control_per_s;
      char text[200];
      std::snprintf(text, sizeof text,
                    "more than %d control commands at once or %g a second from %s; try again in %.1f s", config_.control_burst,
                    config_.control_per_s, key.c_str(), wait_s);
      proto::Error e{"rate_limited", text, r.id};
      e.details = {{"retry_after_s", wait_s}};
      return e;
    }
    b.tokens -= 1;
    if (fresh && control_buckets_.size() > 1024) {
      // Forget the addresses whose buckets have filled up again.
      for (auto i = control_buckets_.begin(); i != control_buckets_.end();) {
        const double full_after_s = (config_.control_burst - i->second.tokens) / config_.control_per_s;
        i = 1e-9 * static_cast<double>(now - i->second.at_ns) > full_after_s ? control_buckets_.erase(i) : std::next(i);
      }
    }
  }
  if (!config_.token.empty() && (!r.token || !same_secret(*r.token, config_.token)))
    return proto::Error{"forbidden", command + " needs the configured token", r.id};
  return std::nullopt;
}


bool Server::allowed(const std::optional<asio::ip::address>& address, bool trusted) const {
  if (trusted) return true;
  if (!address) return false;
  for (const Network& net : allow_)
    if (network_contains(net, *address)) return true;
  return false;
}

PoseReport Server::report() const { return pipeline_.report(); }

json Server::placed_fields(std::int64_t epoch, const Pose& T_origin_cam, const Pose& T_scanner,
                           const std::optional<Matrix6>& covariance) const {
  const Eigen::Quaterniond q(T_scanner.linear());
  const Eigen::Vector3d p = T_scanner.translation();
  json j = {{"T", matrix_json(T_origin_cam)},
            {"T_scanner", matrix_json(T_scanner)},
            {"position", {p.x(), p.y(), p.z()}},
            {"quaternion", {{"w", q.w()}, {"x", q.x()}, {"y", q.y()}, {"z", q.z()}}}};
  if (site_ && site_->epoch == epoch) j["T_site"] = matrix_json(site_->T_site_origin * T_scanner);
  if (covariance) j["covariance"] = json(covariance_json(*covariance));
  return j;
}

json Server::pose_fields(const PoseReport& report) const {
  const Latest& l = report.latest;
  json j = {{"frame", l.frame},
            {"state", to_string(report.state)},
            {"epoch", l.epoch},
            {"t_source", seconds(l.t_source_ns)},
            {"t_monotonic", seconds(l.t_monotonic_ns)},
            {"t_wall", seconds(l.t_wall_ns)},
            {"age_ms", l.has_frame ? 1e-6 * static_cast<double>(monotonic_ns() - l.t_monotonic_ns) : -1.0}};
  const json placed = placed_fields(l.epoch, l.T_origin_cam, l.T_scanner, l.covariance);
  for (auto it = placed.begin(); it != placed.end(); ++it) j[it.key()] = it.value();
  j["segment"] = l.segment;
  j["features"] = l.features;
  j["tracked"] = l.tracked;
  j["inliers"] = l.inliers;
  j["quality"] = l.quality;
  if (!report.reason.empty()) j["reason"] = report.reason;
  return j;
}

json Server::pose_at_reply(const proto::Request& r) const {
  const TimeBase base = *r.time_base == "t_source"      ? TimeBase::source
                        : *r.time_base == "t_monotonic" ? TimeBase::monotonic
                                                        : TimeBase::wall;
  const auto found = pipeline_.pose_at(base, r.t_ns);
  if (const auto* miss = std::get_if<HistoryMiss>(&found)) return proto::error_reply({miss->code, miss->message, r.id});
  const InterpolatedPose& p = std::get<InterpolatedPose>(found);
  auto frame = [](const PoseSample& s) {
    return json{{"frame", s.frame},
                {"t_source", seconds(s.t_source_ns)},
                {"t_monotonic", seconds(s.t_monotonic_ns)},
                {"t_wall", seconds(s.t_wall_ns)}};
  };
  json j = {{"state", "tracking"},
            {"epoch", p.before.epoch},
            {*r.time_base, seconds(r.t_ns)},
            {"interpolated", {{"from", frame(p.before)}, {"to", frame(p.after)}, {"alpha", p.alpha}}}};
  const json placed = placed_fields(p.before.epoch, p.T_origin_cam, p.T_scanner, p.covariance);
  for (auto it = placed.begin(); it != placed.end(); ++it) j[it.key()] = it.value();
  return proto::ok_reply("pose", r.id, j);
}

json Server::journal_fields() const {
  const JournalStatus js = journal_.status();
  return {{"path", js.path},
          {"readable", js.readable},
          {"writable", js.writable},
          {"records", js.readable ? json(js.records) : json(nullptr)},
          {"problem", js.problem.empty() ? json(nullptr) : json(js.problem)},
          {"revisions_waiting", revisions_waiting_.size()}};
}

namespace {

// health's `stereo`: how the cameras' rows agree (core/rows.h).
json rows_fields(const RowsJudgement& judged) {
  const std::optional<RowAgreement>& rows = judged.rows;
  if (!rows) return {{"rows", nullptr}, {"problem", nullptr}};
  return {{"rows",
           {{"matches", rows->matches},
            {"offset_px", rows->offset_px},
            {"worst_px", rows->worst_px},
            {"per_px_x", rows->per_px_x},
            {"per_px_y", rows->per_px_y},
            {"spread_px", rows->spread_px}}},
          {"problem", judged.disagree ? json(rows_problem(*rows)) : json(nullptr)}};
}

}  // namespace

json Server::health_fields() const {
  const PoseReport report = pipeline_.report();
  const PipelineStats& st = report.stats;
  const Latest& l = report.latest;
  const double age_ms = st.last_frame_age_s < 0 ? -1.0 : 1e3 * st.last_frame_age_s;
  json cameras = json::array();
  for (const CameraStatus& c : st.cameras) {
    cameras.push_back({{"name", c.name},
                       {"serial", c.identity},
                       {"state", to_string(c.state)},
                       {"device", c.device.empty() ? json(nullptr) : json(c.device)},
                       {"format", c.format},
                       {"fps", c.state == CameraState::streaming ? st.capture_fps : 0.0},
                       {"frames", c.frames},
                       {"dropped", c.dropped},
                       {"opened", c.opens},
                       {"last_error", c.last_error},
                       {"last_frame_age_ms", age_ms}});
  }
  if (cameras.empty()) {  // a replay: one account for both
    for (const char* name : {"left", "right"}) {
      cameras.push_back({{"name", name},
                         {"device", pipeline_.source_description()},
                         {"serial", nullptr},
                         {"fps", st.capture_fps},
                         {"dropped", st.frames_dropped},
                         {"last_frame_age_ms", age_ms}});
    }
  }
  return {{"cameras", cameras},
          {"sync_skew_ms", st.skew_ms},
          {"pipeline",
           {{"fps", st.pipeline_fps},
            {"latency_ms", {{"p50", st.latency_p50_ms}, {"p99", st.latency_p99_ms}}},
            {"frames_captured", st.frames_captured},
            {"frames_processed", st.frames_processed},
            {"source_ended", st.source_ended}}},
          {"map", {{"keyframes", st.map_keyframes}, {"capacity", st.map_capacity}, {"mb", st.map_mb}}},
          {"stereo", rows_fields(st.rows)},
          {"features", l.features},
          {"state", to_string(report.state)},
          {"reason", report.reason.empty() ? json(nullptr) : json(report.reason)},
          {"uptime_s", 1e-9 * static_cast<double>(monotonic_ns() - started_ns_)},
          {"version", version_},
          {"clients", sessions_.size()},
          {"snapshots", journal_.last_seq()},
          {"journal", journal_fields()},
          {"site_origin", site_ ? json{{"epoch", site_->epoch},
                                       {"frame", site_->frame},
                                       {"wall_time", site_->wall_time_s},
                                       {"T_site_origin", matrix_json(site_->T_site_origin)}}
                                : json(nullptr)},
          {"clock", clock_fields()},
          {"errors", pipeline_.recent_errors()}};
}

std::vector<unsigned char> Server::view_jpeg(std::size_t max_bytes, int* width, int* height,
                                            std::int64_t* frame) const {
  const Latest l = pipeline_.latest();
  if (l.image.empty()) return {};
  cv::Mat canvas;
  cv::cvtColor(l.image, canvas, cv::COLOR_GRAY2BGR);
  // The thesis' overlay: green near to red far, a white ring beyond range.
  const double far_m = config_.view_range_m;
  for (const FeatureView& f : l.feature_views) {
    const cv::Point p(cvRound(f.pixel.x), cvRound(f.pixel.y));
    if (f.depth_m > far_m) {
      cv::circle(canvas, p, 4, cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
      continue;
    }
    const double a = std::clamp(f.depth_m / far_m, 0.0, 1.0);
    cv::circle(canvas, p, 3, cv::Scalar(0, 255 * (1 - a), 255 * a), cv::FILLED, cv::LINE_AA);
  }
  std::vector<unsigned char> jpeg;
  for (int attempt = 0; attempt < 6; ++attempt) {
    cv::imencode(".jpg", canvas, jpeg, {cv::IMWRITE_JPEG_QUALITY, 80});
    if (jpeg.size() <= max_bytes) break;
    cv::resize(canvas, canvas, cv::Size(), 0.5, 0.5, cv::INTER_AREA);
  }
  if (jpeg.size() > max_bytes) jpeg.clear();
  if (width) *width = canvas.cols;
  if (height) *height = canvas.rows;
  if (frame) *frame = l.frame;
  return jpeg;
}

json Server::view_fields(const json& id) const {
  const Latest l = pipeline_.latest();
  if (l.image.empty()) return proto::error_reply({"no_image", "no frame has been processed yet", id});
  int width = 0, height = 0;
  std::int64_t frame = -1;
  // Base64 makes four characters of three bytes.
  const std::size_t limit = config_.view_max_bytes > 4 ? (config_.view_max_bytes - 4) / 4 * 3 : 0;
  const std::vector<unsigned char> jpeg = view_jpeg(limit, &width, &height, &frame);
  if (jpeg.empty()) return proto::error_reply({"too_large", "the image does not fit view_max_bytes", id});
  return proto::ok_reply("view", id,
                         {{"frame", frame},
                          {"width", width},
                          {"height", height},
                          {"features", l.feature_views.size()},
                          {"format", "jpeg"},
                          {"data", proto::base64_encode(jpeg)}});
}

bool Server::handle(const std::shared_ptr<SessionBase>& session, const std::string& line) {
  const proto::ParseResult parsed = proto::parse_request(line);
  if (const auto* e = std::get_if<proto::Error>(&parsed)) {
    session->send(proto::error_reply(*e));
    return true;
  }
  const proto::Request& r = std::get<proto::Request>(parsed);
  if (proto::is_control(r.command)) {
    if (auto refusal = admit_control(r, session->address(), session->trusted(), session->peer())) {
      session->send(proto::error_reply(*refusal));
      return true;
    }
  }
  switch (r.command) {
    case proto::Command::pose:
      if (r.time_base) {
        session->send(pose_at_reply(r));
      } else {
        session->send(proto::ok_reply("pose", r.id, pose_fields(report())));
      }
      break;
    case proto::Command::health:
      session->send(proto::ok_reply("health", r.id, health_fields()));
      break;
    case proto::Command::version:
      session->send(proto::ok_reply(
          "version", r.id,
          {{"release", version_},
           {"protocol", {{"major", proto::kProtocolMajor}, {"minor", proto::kProtocolMinor}}}}));
      break;
    case proto::Command::help: {
      json commands = json::array();
      for (const auto& [name, text] : proto::command_help())
        commands.push_back({{"cmd", name}, {"help", text}});
      session->send(proto::ok_reply("help", r.id, {{"commands", commands}}));
      break;
    }
    case proto::Command::watch:
      session->set_watch(r.enable, r.rate_hz);
      session->send(proto::ok_reply("watch", r.id, {{"enable", r.enable}, {"rate", r.rate_hz}}));
      break;
    case proto::Command::snapshots: {
      if (const JournalStatus js = journal_.status(); !js.readable) {
        session->send(proto::error_reply(
            {"journal_failed", "the journal cannot be read (" + js.problem + "); nothing on the disk was changed", r.id}));
        break;
      }
      auto list = journal_.since(r.since.value_or(0));
      const bool more = static_cast<std::int64_t>(list.size()) > r.limit;
      if (more) list.resize(static_cast<std::size_t>(r.limit));
      const std::int64_t last = list.empty() ? r.since.value_or(0) : list.back().seq;
      if (r.format == "text") {
        session->send(proto::ok_reply("snapshots", r.id,
                                      {{"format", "text"},
                                       {"units", config_.snapshot_units},
                                       {"more", more},
                                       {"last_seq", last},
                                       {"text", scanner_pose_text(list, config_.snapshot_units == "mm")}}));
      } else {
        json items = json::array();
        for (const Snapshot& s : list) items.push_back(json(to_json(s)));
        session->send(
            proto::ok_reply("snapshots", r.id, {{"more", more}, {"last_seq", last}, {"snapshots", items}}));
      }
      break;
    }
    case proto::Command::snapshot: {
      take_snapshot(r, [this, session](const json& reply) { reply_and_resume(session, reply); });
      return false;
    }
    case proto::Command::set_origin:
      set_origin(session, r);
      return false;
    case proto::Command::correct:
      correct(session, r);
      return false;
    case proto::Command::reset:
      answer_later(session, [this, id = r.id]() -> json {
        const std::int64_t epoch = pipeline_.reset();
        log::info("origin reset; epoch " + std::to_string(epoch));
        json fields = {{"epoch", epoch}};
        try {
          clear_site_origin(config_.state_dir);
        } catch (const std::exception& e) {
          // The origin no longer holds (the epoch changed), whatever the disk says.
          log::warning(e.what());
          fields["warning"] = std::string("the old site origin file could not be removed: ") + e.what();
        }
        return proto::ok_reply("reset", id, fields);
      });
      // The site origin held in the old epoch only.
      site_.reset();
      return false;
    case proto::Command::view:
      answer_later(session, [this, id = r.id]() -> json { return view_fields(id); });
      return false;
  }
  return true;
}

void Server::reply_and_resume(const std::shared_ptr<SessionBase>& session, const json& reply) {
  session->send(reply);
  session->resume();
}

void Server::answer_later(const std::shared_ptr<SessionBase>& session, std::function<json()> work) {
  // Work that may block (disk, encoding) runs on the pool; the reply comes
  // back here, and only then does the session read its next request.
  asio::post(pool_, [this, session, work = std::move(work)] {
    json reply = work();
    asio::post(io_, [this, session, reply = std::move(reply)] { reply_and_resume(session, reply); });
  });
}

void Server::take_snapshot(const proto::Request& r, Reply done) {
  const PoseReport now = pipeline_.report();
  if (now.state != PublicState::tracking) {
    proto::Error refusal{"not_tracking",
                         std::string("state ") + to_string(now.state) + ": " + now.reason + "; no pose to store", r.id};
    refusal.details = {{"state", to_string(now.state)}};
    done(proto::error_reply(refusal));
    return;
  }
  if (r.wait && config_.snapshot_settle_s > 0) {
    snapshot_at_rest(r, monotonic_ns(), std::move(done));
  } else {
    snapshot_now(r, std::move(done));
  }
}

void Server::store_snapshot(Snapshot s, const json& id, Reply done) {
  if (site_ && site_->epoch == s.epoch) s.T_site = site_->T_site_origin * s.T_scanner;
  asio::post(pool_, [this, s, id, done = std::move(done)] {
    json reply;
    try {
      const Snapshot stored = journal_.append(s);
      pipeline_.follow(stored);
      reply = proto::ok_reply("snapshot", id, json(to_json(stored)));
    } catch (const std::exception& e) {
      log::error(e.what());
      reply = proto::error_reply({"journal_failed", std::string("not stored: ") + e.what(), id});
    }
    asio::post(io_, [done, reply = std::move(reply)] { done(reply); });
  });
}

void Server::snapshot_now(const proto::Request& r, Reply done) {
  const PoseReport report = pipeline_.report();
  const Latest& l = report.latest;
  Snapshot s;
  s.epoch = l.epoch;
  s.label = r.label.value_or("");
  s.wall_time_s = seconds(l.t_wall_ns);
  s.frame = l.frame;
  s.state = to_string(report.state);
  s.quality = l.quality;
  s.T_origin_cam = l.T_origin_cam;
  s.T_scanner = l.T_scanner;
  s.covariance = l.covariance;
  if (l.T_correction.matrix() != Pose::Identity().matrix()) s.T_correction = l.T_correction;
  s.segment = l.segment;
  if (l.keyframe != 0) {
    s.keyframe = l.keyframe;
    s.T_kf_cam = l.T_kf_cam;
    s.covariance_kf_cam = l.covariance_kf_cam;
  }
  store_snapshot(s, r.id, std::move(done));
}

void Server::snapshot_at_rest(const proto::Request& r, std::int64_t asked_ns, Reply done) {
  const PoseReport report = pipeline_.report();
  const double waited_s = 1e-9 * static_cast<double>(monotonic_ns() - asked_ns);
  if (report.state != PublicState::tracking) {
    proto::Error refusal{"not_tracking",
                         std::string("state ") + to_string(report.state) + " while waiting for the rig to stand still: " +
                             report.reason + "; no pose to store",
                         r.id};
    refusal.details = {{"state", to_string(report.state)}, {"waited_s", waited_s}};
    done(proto::error_reply(refusal));
    return;
  }
  // The frames captured in the snapshot_still_s up to the newest.
  const std::vector<PoseSample> window = pipeline_.newest(static_cast<std::int64_t>(1e9 * config_.snapshot_still_s));
  const MeanPose mean = mean_pose(window);
  const bool still = mean.usable && mean.frames >= 3 && mean.spread_mm <= config_.snapshot_still_mm &&
                     mean.spread_deg <= config_.snapshot_still_deg;
  if (still) {
    const PoseSample& last = window.back();
    Snapshot s;
    s.epoch = last.epoch;
    s.label = r.label.value_or("");
    s.wall_time_s = seconds(last.t_wall_ns);
    s.frame = last.frame;
    s.state = "tracking";
    s.quality = report.latest.quality;
    s.T_origin_cam = mean.T_origin_cam;
    s.T_scanner = mean.T_scanner;
    // The newest frame's: averaging still frames narrows their noise, not the drift that dominates.
    s.covariance = last.covariance;
    s.still_frames = mean.frames;
    s.spread_mm = mean.spread_mm;
    s.spread_deg = mean.spread_deg;
    s.waited_s = waited_s;
    if (mean.T_correction.matrix() != Pose::Identity().matrix()) s.T_correction = mean.T_correction;
    s.segment = mean.segment;
    if (last.keyframe != 0) {
      // The mean where the newest frame's keyframe sees it: T_kf_cam * T_origin_cam^-1 * mean.
      s.keyframe = last.keyframe;
      s.T_kf_cam = last.T_kf_cam * last.T_origin_cam.inverse(Eigen::Isometry) * mean.T_origin_cam;
      // The newest frame's, as the covariance.
      s.covariance_kf_cam = last.covariance_kf_cam;
    }
    store_snapshot(s, r.id, std::move(done));
    return;
  }
  if (waited_s >= config_.snapshot_settle_s) {
    std::ostringstream text;
    text << std::fixed << std::setprecision(1) << "the rig did not stand still within " << config_.snapshot_settle_s
         << " s (";
    if (!mean.usable) {
      text << "a frame of the last " << config_.snapshot_still_s << " s was not tracking";
    } else if (mean.frames < 3) {
      text << "only " << mean.frames << " frame(s) in the last " << config_.snapshot_still_s
           << " s: too few to tell";
    } else {
      text << "the last " << config_.snapshot_still_s << " s spread " << mean.spread_mm << " mm, "
           << std::setprecision(2) << mean.spread_deg << " deg; still is within " << config_.snapshot_still_mm
           << " mm and " << config_.snapshot_still_deg << " deg";
    }
    text << "); not stored";
    proto::Error refusal{"moving", text.str(), r.id};
    refusal.details = {{"waited_s", waited_s},
                       {"frames", mean.frames},
                       {"spread_mm", mean.spread_mm},
                       {"spread_deg", mean.spread_deg}};
    done(proto::error_reply(refusal));
    return;
  }
  // Look again after about a frame.
  auto timer = std::make_shared<asio::steady_timer>(io_, std::chrono::milliseconds(15));
  timer->async_wait([this, r, asked_ns, timer, done = std::move(done)](const boost::system::error_code& ec) mutable {
    if (ec || stopped_) return;
    snapshot_at_rest(r, asked_ns, std::move(done));
  });
}

namespace {

// A pose of a request: rigid to 1e-4 (a pose typed with a few decimals is
// about that), then made exactly rigid (the nearest rotation); or nothing.
std::optional<Pose> rigid_pose(const std::array<double, 16>& rows) {
  Pose T = Pose::Identity();
  for (int row = 0; row < 4; ++row)
    for (int col = 0; col < 4; ++col) T.matrix()(row, col) = rows[static_cast<std::size_t>(4 * row + col)];
  // Beyond a thousand kilometres it is no pose of a building.
  if (!rigid_transform(T, 1e-4) || T.translation().norm() > 1e6) return std::nullopt;
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(T.linear(), Eigen::ComputeFullU | Eigen::ComputeFullV);
  T.linear() = svd.matrixU() * svd.matrixV().transpose();
  return T;
}

proto::Error not_rigid(const std::string& name, const json& id) {
  return {"bad_argument",
          "\"" + name + "\" is not a rigid transform (an orthonormal rotation with determinant +1, to 1e-4, a "
          "last row 0 0 0 1, and a translation within 1e6 m)",
          id};
}

}  // namespace

void Server::set_origin(const std::shared_ptr<SessionBase>& session, const proto::Request& r, std::int64_t asked_ns) {
  const std::optional<Pose> given = rigid_pose(*r.T_site_scanner);
  if (!given) {
    reply_and_resume(session, proto::error_reply(not_rigid("T_site_scanner", r.id)));
    return;
  }
  const Pose T_site_scanner = *given;
  const PoseReport report = pipeline_.report();
  // A frame that makes a keyframe is out once as tracked and once more as
  // its keyframe's work adjusts it: the site is tied to the second, the pose
  // that frame keeps. That work takes a few tens of milliseconds; past half
  // a second (an odometer that failed at it) the first is taken.
  if (asked_ns == 0) asked_ns = monotonic_ns();
  if (report.state == PublicState::tracking && !report.latest.settled && monotonic_ns() - asked_ns < 500'000'000) {
    auto timer = std::make_shared<asio::steady_timer>(io_, std::chrono::milliseconds(2));
    timer->async_wait([this, session, r, asked_ns, timer](const boost::system::error_code& ec) {
      if (ec || stopped_) return;
      set_origin(session, r, asked_ns);
    });
    return;
  }
  if (report.state == PublicState::tracking && !report.latest.settled) {
    log::warning("set_origin: frame " + std::to_string(report.latest.frame) +
              "'s keyframe work did not end within 0.5 s; the site is tied to its pose as tracked");
  }
  if (report.state != PublicState::tracking) {
    proto::Error refusal{"not_tracking",
                         std::string("state ") + to_string(report.state) + ": " + report.reason +
                             "; no pose to tie the site to",
                         r.id};
    refusal.details = {{"state", to_string(report.state)}};
    reply_and_resume(session, proto::error_reply(refusal));
    return;
  }
  const Latest& l = report.latest;
  const SiteOrigin origin{l.epoch, T_site_scanner * l.T_scanner.inverse(Eigen::Isometry), l.frame, seconds(wall_ns())};
  asio::post(pool_, [this, session, origin, id = r.id] {
    json reply;
    bool stored = false;
    try {
      save_site_origin(config_.state_dir, origin);
      stored = true;
      reply = proto::ok_reply("set_origin", id,
                              {{"epoch", origin.epoch},
                               {"frame", origin.frame},
                               {"T_site_origin", matrix_json(origin.T_site_origin)}});
    } catch (const std::exception& e) {
      log::error(e.what());
      reply = proto::error_reply({"journal_failed", std::string("site origin not stored: ") + e.what(), id});
    }
    asio::post(io_, [this, session, origin, stored, reply = std::move(reply)] {
      // A reset while it was being written wins: the origin belongs to the old epoch.
      if (stored) site_ = origin;
      reply_and_resume(session, reply);
    });
  });
}

void Server::correct(const std::shared_ptr<SessionBase>& session, const proto::Request& r) {
  const std::optional<Pose> given = rigid_pose(*r.T_scanner);
  if (!given) {
    reply_and_resume(session, proto::error_reply(not_rigid("T_scanner", r.id)));
    return;
  }
  const Pose T = *given;
  const std::int64_t seq = *r.seq;
  const std::int64_t epoch = pipeline_.latest().epoch;
  asio::post(pool_, [this, session, T, seq, epoch, id = r.id] {
    json reply;
    json event;
    bool applied = false;
    try {
      const Snapshot s = journal_.correct(seq, T, seconds(wall_ns()));
      // What the odometer would have said at the snapshot without any
      // correction, and the correction that makes it say T there.
      const Pose estimate = s.T_correction.value_or(Pose::Identity()).inverse(Eigen::Isometry) * s.T_scanner;
      const Pose correction = T * estimate.inverse(Eigen::Isometry);
      std::string why;
      if (s.epoch != epoch) {
        why = "snapshot " + std::to_string(seq) + " is of epoch " + std::to_string(s.epoch) + ", the pose now of epoch " +
              std::to_string(epoch) + ": stored; the pose now is not moved";
      } else if (s.wall_time_s < started_wall_s_) {
        why = "snapshot " + std::to_string(seq) + " was taken before vodomd last started: stored; the pose now is not moved";
      } else {
        switch (pipeline_.set_correction(epoch, seq, correction)) {
          case Pipeline::Correction::applied:
            applied = true;
            break;
          case Pipeline::Correction::epoch_moved:
            why = "the origin was reset meanwhile: stored; the pose now is not moved";
            break;
          case Pipeline::Correction::newer_holds:
            why = "a newer snapshot's correction holds the pose now: stored; the pose now is not moved";
            break;
        }
      }
      const double mm = 1e3 * (T.translation() - s.T_scanner.translation()).norm();
      const double deg = rotation_angle_deg(s.T_scanner.linear().transpose() * T.linear());
      json fields = {{"seq", seq},
                     {"applied", applied},
                     {"correction_mm", mm},
                     {"correction_deg", deg},
                     {"T_scanner", matrix_json(s.T_scanner)},
                     {"T_scanner_corrected", matrix_json(T)}};
      if (!why.empty()) fields["note"] = why;
      reply = proto::ok_reply("correct", id, fields);
      event = proto::ok_reply("event", nullptr,
                              {{"event", "corrected"}, {"seq", seq}, {"applied", applied}, {"correction_mm", mm},
                               {"correction_deg", deg}});
      log::info("snapshot " + std::to_string(seq) + " corrected by " + std::to_string(mm) + " mm, " +
                std::to_string(deg) + " deg" + (applied ? "; the pose follows" : "; " + why));
    } catch (const std::out_of_range& e) {
      proto::Error refusal{"unknown_snapshot", e.what(), id};
      refusal.details = {{"seq", seq}};
      reply = proto::error_reply(refusal);
    } catch (const std::exception& e) {
      log::error(e.what());
      reply = proto::error_reply({"journal_failed", std::string("correction not stored: ") + e.what(), id});
    }
    asio::post(io_, [this, session, applied, reply = std::move(reply), event = std::move(event)] {
      // The held pose moved with the correction: saved at the next second's look.
      if (applied) held_frame_ = -2;
      if (!event.is_null())
        for (const auto& other : sessions_)
          if (other->watching()) other->send(event);
      reply_and_resume(session, reply);
    });
  });
}

}  // namespace vodom
