// stationd's control socket: JSON lines over a Unix stream socket, a thread per client.
#include "daemon/control_socket.h"

#include <fcntl.h>
#include <poll.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <list>
#include <mutex>
#include <thread>

#include "daemon/log.h"

namespace station::daemon {
namespace {

using nlohmann::json;

constexpr std::size_t kMaxReplyBytes = 64u << 20;  // a client's guard against a runaway reply
constexpr int kMaxDepth = 64;  // no request nests deeper; a handler may then recurse freely
constexpr const char* kExample = "e.g. {\"command\":\"status\"}";

std::string errno_text(int error) { return std::strerror(error); }

// Dumps without throwing: strings with bytes that are not UTF-8 (a parse error quoting the
// client's input, a handler echoing it) are sent with U+FFFD in their place.
std::string dump_line(const json& value) {
  return value.dump(-1, ' ', false, json::error_handler_t::replace) + '\n';
}

json error_reply(const std::string& message) { return {{"ok", false}, {"error", message}}; }

// Fills a sockaddr_un, or returns false if the path does not fit (107 bytes on Linux).
bool make_address(const std::string& path, sockaddr_un& address) {
  address = {};
  address.sun_family = AF_UNIX;
  if (path.empty() || path.size() >= sizeof address.sun_path) return false;
  std::memcpy(address.sun_path, path.data(), path.size());
  return true;
}

std::string seconds_text(std::chrono::milliseconds ms) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%g s", static_cast<double>(ms.count()) / 1000.0);
  return buffer;
}

// Sends all of `data` on a blocking socket (SO_SNDTIMEO bounds each wait); false if the peer
// went away or stopped reading.
bool send_all(int fd, const std::string& data) {
  std::size_t done = 0;
  while (done < data.size()) {
    const ssize_t k = ::send(fd, data.data() + done, data.size() - done, MSG_NOSIGNAL);
    if (k < 0 && errno == EINTR) continue;
    if (k <= 0) return false;
    done += static_cast<std::size_t>(k);
  }
  return true;
}

// What is at `path` when bind() says it is in use: a listener (another stationd), a stale socket
// file, or something that is not ours to remove.
enum class Occupant { kLive, kStale };

Occupant probe_existing(const std::string& path, const sockaddr_un& address) {
  struct stat st {};
  if (::lstat(path.c_str(), &st) != 0)
    return Occupant::kStale;  // gone meanwhile: binding again will tell
  if (!S_ISSOCK(st.st_mode))
    throw ControlError("the control socket path " + path +
                       " exists and is not a socket: remove it, or set control.socket to "
                       "another path");
  const int probe = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
  if (probe < 0)
    throw ControlError("cannot check the existing control socket " + path + ": " +
                       errno_text(errno));
  const int r = ::connect(probe, reinterpret_cast<const sockaddr*>(&address), sizeof address);
  const int error = errno;
  ::close(probe);
  // A full backlog (EAGAIN) still means that someone listens.
  if (r == 0 || error == EAGAIN || error == EINPROGRESS) return Occupant::kLive;
  if (error == ECONNREFUSED) return Occupant::kStale;
  throw ControlError("cannot check the existing control socket " + path + ": " + errno_text(error) +
                     "; remove it if no stationd is running, or set " +
                     "control.socket to another path");
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Server

struct ControlServer::State {
  struct Client {
    int fd = -1;
    PeerCredentials peer;
    std::thread thread;
    std::atomic<bool> done{false};
  };

  std::string path;
  ControlHandler handler;
  ControlServerOptions options;
  int listen_fd = -1;
  int wake_fd = -1;  // an eventfd written once by stop(): every poll() of every thread wakes
  bool own_file = false;
  dev_t file_dev = 0;
  ino_t file_ino = 0;

  std::atomic<bool> stopping{false};
  std::mutex mutex;  // guards started, stopped, clients
  bool started = false;
  bool stopped = false;
  std::list<std::unique_ptr<Client>> clients;
  std::thread accept_thread;

  ~State() { release(); }

  void release() {
    if (listen_fd >= 0) ::close(listen_fd);
    listen_fd = -1;
    if (wake_fd >= 0) ::close(wake_fd);
    wake_fd = -1;
    // Only our own socket file: a newer stationd may have replaced it since.
    struct stat st {};
    if (own_file && ::lstat(path.c_str(), &st) == 0 && st.st_dev == file_dev &&
        st.st_ino == file_ino)
      ::unlink(path.c_str());
    own_file = false;
  }

  void bind_socket();
  void accept_loop();
  void serve(Client& client);
  // Answers one line; false when the connection is to be closed.
  bool answer(Client& client, std::string line, int& request_number);
  void reap_finished();
};

void ControlServer::State::bind_socket() {
  sockaddr_un address{};
  if (!make_address(path, address))
    throw ControlError(path.empty()
                           ? std::string("the control socket path is empty: set control.socket")
                           : "the control socket path " + path + " is " +
                                 std::to_string(path.size()) + " bytes long, more than the " +
                                 std::to_string(sizeof address.sun_path - 1) +
                                 " a Unix socket allows: set control.socket to a shorter path");
  const std::filesystem::path parent = std::filesystem::path(path).parent_path();
  if (!parent.empty()) {
    std::error_code ec;
    std::filesystem::create_directories(parent, ec);
    if (ec)
      throw ControlError("cannot create the directory " + parent.string() +
                         " for the control socket " + path + ": " + ec.message() +
                         "; create it for stationd's user, or set control.socket to another path");
  }
  listen_fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
  if (listen_fd < 0)
    throw ControlError("cannot create the control socket " + path + ": " + errno_text(errno));
  const auto* addr = reinterpret_cast<const sockaddr*>(&address);
  if (::bind(listen_fd, addr, sizeof address) != 0) {
    int error = errno;
    if (error == EADDRINUSE) {
      if (probe_existing(path, address) == Occupant::kLive)
        throw ControlError("another stationd is already listening on the control socket " + path +
                           ": stop it first (systemctl stop stationd), or set control.socket to "
                           "another path for this one");
      ::unlink(path.c_str());
      error = ::bind(listen_fd, addr, sizeof address) == 0 ? 0 : errno;
    }
    if (error != 0)
      throw ControlError("cannot bind the control socket " + path + ": " + errno_text(error) +
                         "; check that stationd's user may write to " + parent.string() +
                         ", or set control.socket to another path");
  }
  struct stat st {};
  if (::lstat(path.c_str(), &st) == 0) {
    own_file = true;
    file_dev = st.st_dev;
    file_ino = st.st_ino;
  }
  // Before listen(), so that no one connects while the file still has the umask's mode.
  if (::chmod(path.c_str(), options.mode) != 0) {
    const int error = errno;
    char mode[16];
    std::snprintf(mode, sizeof mode, "%04o", static_cast<unsigned>(options.mode));
    throw ControlError(std::string("cannot set mode ") + mode + " on the control socket " + path +
                       ": " + errno_text(error));
  }
  if (::listen(listen_fd, SOMAXCONN) != 0)
    throw ControlError("cannot listen on the control socket " + path + ": " + errno_text(errno));
  wake_fd = ::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
  if (wake_fd < 0)
    throw ControlError("cannot create an eventfd for the control socket " + path + ": " +
                       errno_text(errno));
}

void ControlServer::State::reap_finished() {
  std::list<std::unique_ptr<Client>> finished;
  {
    const std::lock_guard lock(mutex);
    for (auto it = clients.begin(); it != clients.end();) {
      if ((*it)->done) {
        finished.splice(finished.end(), clients, it++);
      } else {
        ++it;
      }
    }
  }
  for (auto& client : finished) {
    client->thread.join();
    ::close(client->fd);
  }
}

void ControlServer::State::accept_loop() {
  while (!stopping) {
    pollfd fds[2] = {{listen_fd, POLLIN, 0}, {wake_fd, POLLIN, 0}};
    // Wakes now and then to join the threads of clients that have gone.
    const int r = ::poll(fds, 2, 1000);
    reap_finished();
    if (r < 0 && errno != EINTR) {
      log(Priority::kErr, "control socket " + path + ": poll failed: " + errno_text(errno) +
                              "; no more control connections are accepted");
      return;
    }
    if (stopping || fds[1].revents != 0) return;
    if (r <= 0 || (fds[0].revents & POLLIN) == 0) continue;

    const int fd = ::accept4(listen_fd, nullptr, nullptr, SOCK_CLOEXEC);
    if (fd < 0) {
      const int error = errno;
      if (error == EMFILE || error == ENFILE || error == ENOBUFS || error == ENOMEM) {
        log(Priority::kWarning, "control socket " + path + ": cannot accept a connection: " +
                                    errno_text(error) + "; retrying");
        std::this_thread::sleep_for(std::chrono::milliseconds(100));  // no busy loop meanwhile
      }
      continue;  // EAGAIN, ECONNABORTED, EINTR: the next poll() tells
    }
    auto client = std::make_unique<Client>();
    client->fd = fd;
    ucred credentials{};
    socklen_t length = sizeof credentials;
    // Without credentials the handler could not authorise, and 0 would read as root.
    if (::getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &credentials, &length) != 0) {
      ::close(fd);
      continue;
    }
    client->peer = {credentials.pid, credentials.uid, credentials.gid};
    // Bounds a send() to a client that stops reading, so that stop() is never held up by it.
    const auto send_timeout =
        std::min<std::chrono::milliseconds>(options.idle_timeout, std::chrono::seconds(30));
    timeval tv{};
    tv.tv_sec = static_cast<time_t>(send_timeout.count() / 1000);
    tv.tv_usec = static_cast<suseconds_t>((send_timeout.count() % 1000) * 1000);
    ::setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof tv);

    std::unique_lock lock(mutex);
    const auto active =
        std::count_if(clients.begin(), clients.end(), [](const auto& c) { return !c->done; });
    if (active >= options.max_clients) {
      lock.unlock();
      const std::string message = "stationd already serves " + std::to_string(options.max_clients) +
                                  " control connections (the limit): close one and retry";
      log(Priority::kWarning, "control socket " + path + ": refused a client (pid " +
                                  std::to_string(client->peer.pid) + ", uid " +
                                  std::to_string(client->peer.uid) + "): " + message);
      send_all(fd, dump_line(error_reply(message)));
      ::close(fd);
      continue;
    }
    Client& ref = *client;
    clients.push_back(std::move(client));
    try {
      ref.thread = std::thread([this, &ref] {
        serve(ref);
        ::shutdown(ref.fd, SHUT_RDWR);  // the fd is closed when the thread is joined
        ref.done = true;
      });
    } catch (const std::system_error& e) {
      log(Priority::kWarning,
          "control socket " + path + ": cannot start a thread for a client: " + e.what());
      ::close(ref.fd);
      clients.pop_back();
    }
  }
}

void ControlServer::State::serve(Client& client) {
  std::string pending;
  int request_number = 0;
  char buffer[4096];
  while (!stopping) {
    std::size_t newline;
    while ((newline = pending.find('\n')) != std::string::npos) {
      std::string line = pending.substr(0, newline);
      pending.erase(0, newline + 1);
      if (!answer(client, std::move(line), request_number)) return;
    }
    if (pending.size() > options.max_line_bytes) {
      answer(client, std::move(pending), request_number);  // refused as too long
      return;
    }
    pollfd fds[2] = {{client.fd, POLLIN, 0}, {wake_fd, POLLIN, 0}};
    const int r = ::poll(fds, 2, static_cast<int>(options.idle_timeout.count()));
    if (r < 0) {
      if (errno == EINTR) continue;
      return;
    }
    if (r == 0 || fds[1].revents != 0) return;  // idle, or stopping
    const ssize_t k = ::recv(client.fd, buffer, sizeof buffer, 0);
    if (k < 0) {
      if (errno == EINTR || errno == EAGAIN) continue;
      return;
    }
    if (k == 0) {
      // The client shut down its side: a last request without a newline still gets its reply.
      if (!pending.empty()) answer(client, std::move(pending), request_number);
      return;
    }
    pending.append(buffer, static_cast<std::size_t>(k));
  }
}

ControlAnswer answer_control_line(std::string line, int& request_number,
                                  const ControlHandler& handler, const PeerCredentials& peer,
                                  std::size_t max_line_bytes) {
  if (!line.empty() && line.back() == '\r') line.pop_back();
  if (line.find_first_not_of(" \t\r") == std::string::npos) return {};  // a blank line
  ++request_number;
  const std::string which = "request " + std::to_string(request_number);
  if (line.size() > max_line_bytes) {
    return {dump_line(error_reply(which + " is longer than " + std::to_string(max_line_bytes) +
                                  " bytes, and the connection is closed: send one JSON object "
                                  "per line, each shorter than that")),
            false};
  }
  json reply;
  json request;
  struct TooDeep {};
  try {
    request = json::parse(line, [](int depth, json::parse_event_t, json&) {
      if (depth > kMaxDepth) throw TooDeep{};
      return true;
    });
  } catch (const TooDeep&) {
    reply = error_reply(which + " nests deeper than " + std::to_string(kMaxDepth) +
                        " levels: send one flat JSON object per line, " + kExample);
  } catch (const json::exception& e) {
    // nlohmann's parser also refuses strings that are not UTF-8, and says so in e.what().
    reply = error_reply(which + " is not valid JSON (" + e.what() +
                        "): send one JSON object per line, " + kExample);
  }
  if (reply.is_null() && !request.is_object()) {
    reply = error_reply(which + " is a JSON " + request.type_name() +
                        ", not an object: send one JSON object per line, " + kExample);
  }
  if (reply.is_null()) {
    try {
      reply = handler(request, peer);
    } catch (const std::exception& e) {
      reply = error_reply(e.what());
    } catch (...) {
      reply = error_reply("stationd failed on " + which +
                          " with an unknown error: see journalctl -u stationd");
    }
  }
  std::string text;
  try {
    text = dump_line(reply);
  } catch (const std::exception& e) {
    text = dump_line(error_reply(std::string("stationd cannot encode its reply: ") + e.what()));
  }
  return {std::move(text), true};
}

bool ControlServer::State::answer(Client& client, std::string line, int& request_number) {
  const ControlAnswer a = answer_control_line(std::move(line), request_number, handler, client.peer,
                                              options.max_line_bytes);
  if (!a.reply.empty() && !send_all(client.fd, a.reply)) return false;
  return a.keep_open;
}

ControlServer::ControlServer(std::string path, ControlHandler handler, ControlServerOptions options)
    : state_(std::make_unique<State>()) {
  state_->path = std::move(path);
  state_->handler = std::move(handler);
  state_->options = options;
  if (state_->options.max_clients < 1) state_->options.max_clients = 1;
  if (state_->options.idle_timeout.count() < 1)
    state_->options.idle_timeout = std::chrono::milliseconds(1);
  state_->bind_socket();  // on a throw, ~State closes and unlinks what was made
}

ControlServer::~ControlServer() { stop(); }

void ControlServer::start() {
  const std::lock_guard lock(state_->mutex);
  if (state_->stopped)
    throw ControlError("the control server on " + state_->path +
                       " has been stopped: make a new one to serve again");
  if (state_->started) return;
  state_->accept_thread = std::thread([state = state_.get()] { state->accept_loop(); });
  state_->started = true;
}

void ControlServer::stop() {
  State& s = *state_;
  {
    const std::lock_guard lock(s.mutex);
    if (s.stopped) return;
    s.stopped = true;
  }
  s.stopping = true;
  if (s.wake_fd >= 0) {
    const std::uint64_t one = 1;
    [[maybe_unused]] const ssize_t k = ::write(s.wake_fd, &one, sizeof one);
  }
  if (s.accept_thread.joinable()) s.accept_thread.join();
  std::list<std::unique_ptr<State::Client>> clients;
  {
    const std::lock_guard lock(s.mutex);
    clients.swap(s.clients);
  }
  // Wakes a client thread blocked in send(); one inside the handler finishes the handler first.
  for (auto& client : clients) ::shutdown(client->fd, SHUT_RDWR);
  for (auto& client : clients) {
    if (client->thread.joinable()) client->thread.join();
    ::close(client->fd);
  }
  s.release();
}

const std::string& ControlServer::path() const { return state_->path; }

// ---------------------------------------------------------------------------------------------
// Client

ControlClient::ControlClient(const std::string& path) : path_(path) {
  const auto fail = [&](const std::string& why) {
    return ControlError("cannot connect to stationd at " + path + ": " + why +
                        "; is stationd running? (systemctl status stationd), or give --socket");
  };
  sockaddr_un address{};
  if (!make_address(path, address))
    throw fail(path.empty() ? "the socket path is empty"
                            : "the socket path is longer than a Unix socket allows");
  fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd_ < 0) throw fail(errno_text(errno));
  // connect() to a Unix socket whose queue is full waits; this bounds the wait.
  timeval tv{10, 0};
  ::setsockopt(fd_, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof tv);
  int r;
  do {
    r = ::connect(fd_, reinterpret_cast<const sockaddr*>(&address), sizeof address);
  } while (r != 0 && errno == EINTR);
  if (r != 0) {
    const int error = errno;
    close_connection();
    throw fail(errno_text(error));
  }
}

ControlClient::~ControlClient() { close_connection(); }

ControlClient::ControlClient(ControlClient&& other) noexcept
    : path_(std::move(other.path_)), fd_(other.fd_), pending_(std::move(other.pending_)) {
  other.fd_ = -1;
}

ControlClient& ControlClient::operator=(ControlClient&& other) noexcept {
  if (this != &other) {
    close_connection();
    path_ = std::move(other.path_);
    fd_ = other.fd_;
    pending_ = std::move(other.pending_);
    other.fd_ = -1;
  }
  return *this;
}

void ControlClient::close_connection() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
  pending_.clear();
}

json ControlClient::request(const json& request, std::chrono::milliseconds timeout) {
  using Clock = std::chrono::steady_clock;
  std::string command = "the request";
  if (request.is_object() && request.contains("command") && request["command"].is_string())
    command = "\"" + request["command"].get<std::string>() + "\"";
  const auto fail = [&](const std::string& why) {
    close_connection();
    return ControlError("stationd at " + path_ + " " + why);
  };
  if (fd_ < 0)
    throw ControlError("the connection to stationd at " + path_ +
                       " is closed after an earlier failure: connect again");
  const Clock::time_point deadline = Clock::now() + timeout;
  // Waits until fd_ is ready for `events`; false on the deadline.
  const auto wait = [&](short events) {
    for (;;) {
      const auto left = std::chrono::ceil<std::chrono::milliseconds>(deadline - Clock::now());
      pollfd fd{fd_, events, 0};
      const int r = ::poll(&fd, 1, static_cast<int>(std::max<long long>(0, left.count())));
      if (r > 0) return true;
      if (r == 0) return false;
      if (errno != EINTR) return false;
    }
  };
  const std::string timed_out =
      "did not reply to " + command + " within " + seconds_text(timeout) +
      ": it may be busy or hung (journalctl -u stationd), or give a longer timeout";

  const std::string line = dump_line(request);
  std::size_t sent = 0;
  while (sent < line.size()) {
    if (!wait(POLLOUT)) throw fail(timed_out);
    const ssize_t k =
        ::send(fd_, line.data() + sent, line.size() - sent, MSG_NOSIGNAL | MSG_DONTWAIT);
    if (k < 0 && (errno == EINTR || errno == EAGAIN)) continue;
    if (k <= 0)
      throw fail("closed the connection before taking " + command + ": " + errno_text(errno) +
                 "; see journalctl -u stationd");
    sent += static_cast<std::size_t>(k);
  }

  std::size_t newline;
  while ((newline = pending_.find('\n')) == std::string::npos) {
    if (pending_.size() > kMaxReplyBytes)
      throw fail("sent a reply to " + command + " longer than " + std::to_string(kMaxReplyBytes) +
                 " bytes without a line end");
    if (!wait(POLLIN)) throw fail(timed_out);
    char buffer[65536];
    const ssize_t k = ::recv(fd_, buffer, sizeof buffer, MSG_DONTWAIT);
    if (k < 0 && (errno == EINTR || errno == EAGAIN)) continue;
    if (k < 0)
      throw fail("broke the connection before replying to " + command + ": " + errno_text(errno) +
                 "; see journalctl -u stationd");
    if (k == 0)
      throw fail("closed the connection before replying to " + command +
                 "; see journalctl -u stationd");
    pending_.append(buffer, static_cast<std::size_t>(k));
  }
  const std::string reply = pending_.substr(0, newline);
  pending_.erase(0, newline + 1);
  try {
    return json::parse(reply);
  } catch (const json::exception& e) {
    throw fail("sent a reply to " + command + " that is not JSON (" + e.what() +
               "); is the socket really stationd's?");
  }
}

}  // namespace station::daemon
