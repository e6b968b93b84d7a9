// The status page: HTTP/1.1 with Boost.Beast on vodomd's io_context, on its
// own port (`http`). GET serves the page (daemon/www, built in), its live
// data (/status.json) and the left image (/view.jpg); POST /snapshot takes a
// snapshot as the `snapshot` command does, for clients that `allow` admits.
#pragma once

#include <utility>  // before Asio: Boost 1.74 with C++20 needs it (std::exchange)
#include <boost/asio.hpp>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "daemon/server.h"

namespace vodom {

class HttpSession;

class HttpServer {
 public:
  HttpServer(boost::asio::io_context& io, Server& server);
  ~HttpServer();
  // Binds every `http` address; throws std::runtime_error naming the one that failed.
  void listen();
  void stop();

  // Used by sessions.
  Server& server() { return server_; }
  void leave(const std::shared_ptr<HttpSession>& session) { sessions_.erase(session); }
  // The page's live data for a client at this address.
  nlohmann::ordered_json status(const boost::asio::ip::address& client) const;

 private:
  void accept(std::shared_ptr<boost::asio::ip::tcp::acceptor> acceptor);

  boost::asio::io_context& io_;
  Server& server_;
  std::vector<std::shared_ptr<boost::asio::ip::tcp::acceptor>> acceptors_;
  std::set<std::shared_ptr<HttpSession>> sessions_;
  bool stopped_ = false;
};

}  // namespace vodom
