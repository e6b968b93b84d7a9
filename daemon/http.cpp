// HTTP sessions: one request at a time per connection (keep-alive), bounded
// headers and body, a 30 s timeout; every reply is built on the network
// thread except the JPEG, which is encoded on the server's pool.
#include "daemon/http.h"

#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>

#include "daemon/log.h"
#include "daemon/www_assets.h"
#include "proto/protocol.h"

namespace vodom {
namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
using json = nlohmann::ordered_json;

class HttpSession : public std::enable_shared_from_this<HttpSession> {
 public:
  HttpSession(HttpServer& owner, asio::ip::tcp::socket socket) : owner_(owner), stream_(std::move(socket)) {
    boost::system::error_code ec;
    const auto endpoint = stream_.socket().remote_endpoint(ec);
    if (!ec) address_ = endpoint.address();
  }

  void start() { read(); }

  void close() {
    if (closed_) return;
    closed_ = true;
    boost::system::error_code ec;
    stream_.socket().shutdown(asio::ip::tcp::socket::shutdown_both, ec);
    stream_.socket().close(ec);
    owner_.leave(shared_from_this());
  }

 private:
  using Response = http::response<http::string_body>;

  void read() {
    parser_.emplace();
    parser_->header_limit(16 * 1024);
    parser_->body_limit(16 * 1024);
    stream_.expires_after(std::chrono::seconds(30));
    http::async_read(stream_, buffer_, *parser_,
                     [self = shared_from_this()](const boost::system::error_code& ec, std::size_t) {
                       if (self->closed_) return;
                       if (ec) {
                         self->close();
                         return;
                       }
                       self->handle(self->parser_->release());
                     });
  }

  Response reply(http::status status, const std::string& type, std::string body) const {
    Response r{status, version_};
    r.set(http::field::server, "vodomd");
    r.set(http::field::content_type, type);
    r.set(http::field::cache_control, "no-store");
    r.keep_alive(keep_alive_);
    r.body() = std::move(body);
    r.prepare_payload();
    return r;
  }

  Response json_reply(http::status status, const json& body) const {
    return reply(status, "application/json", body.dump(-1, ' ', false, json::error_handler_t::replace));
  }

  Response error(http::status status, const std::string& code, const std::string& message) const {
    return json_reply(status, proto::error_reply({code, message, nullptr}));
  }

  void handle(http::request<http::string_body> request) {
    version_ = request.version();
    keep_alive_ = request.keep_alive();
    std::string target(request.target());
    const auto query = target.find('?');
    if (query != std::string::npos) target.resize(query);
    if (target == "/") target = "/index.html";
    Server& server = owner_.server();

    if (request.method() == http::verb::get || request.method() == http::verb::head) {
      for (const WebAsset& a : web_assets()) {
        if (target == a.path) return send(reply(http::status::ok, a.content_type, std::string(a.body)));
      }
      if (target == "/status.json")
        return send(json_reply(http::status::ok, owner_.status(address_.value_or(asio::ip::address()))));
      if (target == "/view.jpg") {
        asio::post(server.pool(), [self = shared_from_this(), &server] {
          std::vector<unsigned char> jpeg = server.view_jpeg(4 << 20);
          asio::post(server.io(), [self, jpeg = std::move(jpeg)] {
            if (jpeg.empty()) {
              self->send(self->error(http::status::service_unavailable, "no_image", "no frame has been processed yet"));
            } else {
              self->send(self->reply(http::status::ok, "image/jpeg", std::string(jpeg.begin(), jpeg.end())));
            }
          });
        });
        return;
      }
      return send(error(http::status::not_found, "not_found", "no " + target + " here"));
    }
    if (request.method() == http::verb::post && target == "/snapshot") {
      // The body is the JSON of the `snapshot` command (without "cmd"), or nothing.
      json body = json::object();
      if (!request.body().empty()) {
        body = json::parse(request.body(), nullptr, false);
        if (body.is_discarded() || !body.is_object())
          return send(error(http::status::bad_request, "invalid_json", "the body is not a JSON object"));
      }
      const std::string token(request[http::field::authorization]);
      if (!server.config().token.empty() && !body.contains("token") && token.rfind("Bearer ", 0) == 0)
        body["token"] = token.substr(7);
      body["cmd"] = "snapshot";
      const proto::ParseResult parsed = proto::parse_request(body.dump());
      if (const auto* e = std::get_if<proto::Error>(&parsed))
        return send(json_reply(http::status::bad_request, proto::error_reply(*e)));
      const proto::Request& r = std::get<proto::Request>(parsed);
      if (const auto refusal =
              server.admit_control(r, address_, false, address_ ? address_->to_string() : std::string("here"))) {
        const auto status = refusal->code == "rate_limited" ? http::status::too_many_requests : http::status::forbidden;
        return send(json_reply(status, proto::error_reply(*refusal)));
      }
      server.take_snapshot(r, [self = shared_from_this()](const json& answer) {
        self->send(self->json_reply(answer.value("ok", false) ? http::status::ok : http::status::conflict, answer));
      });
      return;
    }
    send(error(http::status::method_not_allowed, "bad_method", "GET the page, or POST /snapshot"));
  }

  void send(Response response) {
    if (closed_) return;
    auto held = std::make_shared<Response>(std::move(response));
    stream_.expires_after(std::chrono::seconds(30));
    http::async_write(stream_, *held,
                      [self = shared_from_this(), held](const boost::system::error_code& ec, std::size_t) {
                        if (self->closed_) return;
                        if (ec || !held->keep_alive()) {
                          self->close();
                          return;
                        }
                        self->read();
                      });
  }

  HttpServer& owner_;
  beast::tcp_stream stream_;
  beast::flat_buffer buffer_;
  std::optional<http::request_parser<http::string_body>> parser_;
  std::optional<asio::ip::address> address_;
  unsigned version_ = 11;
  bool keep_alive_ = true;
  bool closed_ = false;
};

HttpServer::HttpServer(asio::io_context& io, Server& server) : io_(io), server_(server) {}

HttpServer::~HttpServer() { stop(); }

void HttpServer::listen() {
  for (const std::string& address : server_.config().http) {
    auto acceptor = bind_tcp(io_, address);
    acceptors_.push_back(acceptor);
    accept(acceptor);
    log::info("status page on http://" + address + "/");
  }
}

void HttpServer::accept(std::shared_ptr<asio::ip::tcp::acceptor> acceptor) {
  acceptor->async_accept([this, acceptor](const boost::system::error_code& ec, asio::ip::tcp::socket socket) {
    if (stopped_) return;
    if (!ec) {
      auto session = std::make_shared<HttpSession>(*this, std::move(socket));
      if (static_cast<int>(sessions_.size()) >= server_.config().max_clients) {
        session->close();  // a browser retries; the line clients keep their share
      } else {
        sessions_.insert(session);
        session->start();
      }
    } else if (ec != asio::error::operation_aborted) {
      log::warning(std::string("status page: accept failed: ") + ec.message());
    }
    if (acceptor->is_open()) accept(acceptor);
  });
}

void HttpServer::stop() {
  if (stopped_) return;
  stopped_ = true;
  boost::system::error_code ec;
  for (auto& a : acceptors_) a->close(ec);
  const auto all = sessions_;
  for (const auto& s : all) s->close();
}

json HttpServer::status(const asio::ip::address& client) const {
  const PoseReport report = server_.report();
  const std::int64_t epoch = report.latest.epoch;
  json snapshots = json::array();
  std::vector<Snapshot> list = server_.journal().since(0);
  std::size_t shown = 0;
  for (auto it = list.rbegin(); it != list.rend() && shown < 200; ++it) {
    if (it->epoch != epoch) continue;
    const Eigen::Vector3d cam = it->T_origin_cam.translation(), scanner = it->T_scanner.translation();
    snapshots.insert(snapshots.begin(), json{{"seq", it->seq},
                                             {"scan", it->label},
                                             {"x", cam.x()},
                                             {"z", cam.z()},
                                             {"position", {scanner.x(), scanner.y(), scanner.z()}}});
    ++shown;
  }
  json track = json::array();
  for (const auto& p : server_.pipeline().track(epoch)) track.push_back({p[0], p[1]});
  return {{"pose", server_.pose_fields(report)},
          {"health", server_.health_fields()},
          {"snapshots", snapshots},
          {"track", track},
          {"control", server_.allowed(client, false)}};
}

}  // namespace vodom
