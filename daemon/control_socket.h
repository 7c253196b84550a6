// The control socket, JSON lines over a Unix stream socket: stationd's server, stationctl's client.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <cstddef>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>

#include <nlohmann/json.hpp>

#include "core/error.h"

namespace station::daemon {

// Who is on the other end of a connection (SO_PEERCRED), for the handler to authorise.
struct PeerCredentials {
  pid_t pid = 0;
  uid_t uid = 0;
  gid_t gid = 0;
};

// Answers one request. Called from the client's own thread, so several calls may run at once:
// the handler must be thread-safe. Its reply is sent as it is (the handler sets "ok"); an
// exception becomes {"ok":false,"error":what()}.
using ControlHandler =
    std::function<nlohmann::json(const nlohmann::json& request, const PeerCredentials& peer)>;

class ControlError : public Error {
 public:
  explicit ControlError(const std::string& message) : Error(ErrorCode::kControl, message) {}
};

struct ControlServerOptions {
  mode_t mode = 0660;                  // of the socket file: stationd's user and group may connect
  int max_clients = 16;                // connections served at once; one more is told so and closed
  std::size_t max_line_bytes = 65536;  // a longer request line is refused and the connection closed
  std::chrono::milliseconds idle_timeout{300000};  // a connection silent this long is closed
};

class ControlServer {
 public:
  // Binds now: creates the parent directory if missing; a stale socket file (nothing accepts on
  // it) is replaced; a live one (another stationd) is refused. The socket file gets
  // options.mode. Throws ControlError naming the path and the fix.
  ControlServer(std::string path, ControlHandler handler, ControlServerOptions options = {});
  ~ControlServer();  // stop()
  ControlServer(const ControlServer&) = delete;
  ControlServer& operator=(const ControlServer&) = delete;

  // Starts accepting on a thread of its own; each client is served on a thread of its own (a
  // long `calibrate` must not block `status`), at most max_clients at once.
  void start();
  // Stops accepting, closes every connection, waits for the handlers that are running to return,
  // and removes the socket file (if it is still this server's). Idempotent; no start() after it.
  void stop();
  const std::string& path() const;

 private:
  struct State;
  std::unique_ptr<State> state_;
};

// Request lines that are not JSON objects, too long, or not UTF-8 get {"ok":false,"error":"..."}
// (too long: the connection is closed after the reply); the server never dies of a client.

// What the server sends for one request line (without its '\n'; a trailing '\r' is dropped):
// `reply` is one JSON object and its '\n', or empty for a blank line, which gets none;
// `keep_open` is false when the connection is to be closed after it (a line over
// max_line_bytes). request_number counts the connection's requests for the messages; blank lines
// do not count. The server's threads call this; it touches no socket, so fuzz/fuzz_control.cpp
// can drive it with any bytes.
struct ControlAnswer {
  std::string reply;
  bool keep_open = true;
};
ControlAnswer answer_control_line(std::string line, int& request_number,
                                  const ControlHandler& handler, const PeerCredentials& peer,
                                  std::size_t max_line_bytes);

class ControlClient {
 public:
  // Connects now. Throws ControlError: "cannot connect to stationd at PATH: <strerror>; is
  // stationd running? (systemctl status stationd), or give --socket".
  explicit ControlClient(const std::string& path);
  ~ControlClient();
  ControlClient(ControlClient&& other) noexcept;
  ControlClient& operator=(ControlClient&& other) noexcept;
  ControlClient(const ControlClient&) = delete;
  ControlClient& operator=(const ControlClient&) = delete;

  // Sends one request line and waits up to `timeout` for one reply line. Throws ControlError on
  // a timeout, a closed connection and a reply that is not JSON; the connection is then closed,
  // since a late reply could not be told from the next one.
  nlohmann::json request(const nlohmann::json& request,
                         std::chrono::milliseconds timeout = std::chrono::seconds(10));
  const std::string& path() const { return path_; }

 private:
  void close_connection();

  std::string path_;
  int fd_ = -1;
  std::string pending_;  // bytes received after the last reply line
};

}  // namespace station::daemon
