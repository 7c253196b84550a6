// stationd's control socket: requests and replies, concurrency, malformed and hostile input,
// peer credentials, the socket file's mode and life cycle, and the client's errors.
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <future>
#include <mutex>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "daemon/control_socket.h"

namespace station::daemon {
namespace {

using nlohmann::json;
using std::chrono::milliseconds;
using ::testing::HasSubstr;
using ::testing::StartsWith;

// Waits that only a broken server runs into; no test asserts on time.
constexpr milliseconds kPatience{10000};

std::string socket_path(const std::string& name) {
  const std::string dir = ::testing::TempDir() + "/station_ctl_" + std::to_string(getpid());
  std::filesystem::create_directories(dir);
  const std::string path = dir + "/" + name + ".sock";
  std::filesystem::remove(path);
  return path;
}

// Answers {"command":"echo",...} with the request, "whoami" with the peer's credentials.
json echo_handler(const json& request, const PeerCredentials& peer) {
  const std::string command = request.value("command", "");
  if (command == "whoami")
    return {{"ok", true}, {"pid", peer.pid}, {"uid", peer.uid}, {"gid", peer.gid}};
  if (command == "throw") throw std::runtime_error("camera left is not connected");
  if (command == "throw-int") throw 42;
  return {{"ok", true}, {"echo", request}};
}

// A plain connection that sends raw bytes, for what ControlClient would never send.
class RawConnection {
 public:
  explicit RawConnection(const std::string& path) {
    fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    std::strncpy(address.sun_path, path.c_str(), sizeof address.sun_path - 1);
    connected_ = ::connect(fd_, reinterpret_cast<sockaddr*>(&address), sizeof address) == 0;
  }
  ~RawConnection() { ::close(fd_); }
  bool connected() const { return connected_; }
  bool send(const std::string& bytes) {
    std::size_t done = 0;
    while (done < bytes.size()) {
      const ssize_t k = ::send(fd_, bytes.data() + done, bytes.size() - done, MSG_NOSIGNAL);
      if (k <= 0) return false;
      done += static_cast<std::size_t>(k);
    }
    return true;
  }
  void shutdown_write() { ::shutdown(fd_, SHUT_WR); }
  // The next line without its '\n'; nullopt on EOF or after kPatience.
  std::optional<std::string> read_line() {
    for (;;) {
      const auto newline = pending_.find('\n');
      if (newline != std::string::npos) {
        std::string line = pending_.substr(0, newline);
        pending_.erase(0, newline + 1);
        return line;
      }
      if (!fill()) return std::nullopt;
    }
  }
  // True when the server closes the connection (after any bytes still in flight).
  bool closed_by_server() {
    while (fill()) pending_.clear();
    return eof_;
  }

 private:
  bool fill() {
    pollfd p{fd_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(kPatience.count())) <= 0) return false;
    char buffer[65536];
    const ssize_t k = ::recv(fd_, buffer, sizeof buffer, 0);
    if (k <= 0) {
      eof_ = true;
      return false;
    }
    pending_.append(buffer, static_cast<std::size_t>(k));
    return true;
  }
  int fd_ = -1;
  bool connected_ = false;
  bool eof_ = false;
  std::string pending_;
};

// A gate that handlers wait at until the test opens it (or kPatience passes).
class Gate {
 public:
  void open() {
    const std::lock_guard lock(mutex_);
    open_ = true;
    cv_.notify_all();
  }
  bool wait() {
    std::unique_lock lock(mutex_);
    return cv_.wait_for(lock, kPatience, [&] { return open_; });
  }

 private:
  std::mutex mutex_;
  std::condition_variable cv_;
  bool open_ = false;
};

TEST(ControlSocket, AnswersRequestsInOrderOnOneConnection) {
  const std::string path = socket_path("order");
  ControlServer server(path, echo_handler);
  server.start();
  EXPECT_EQ(server.path(), path);
  ControlClient client(path);
  for (int i = 0; i < 5; ++i) {
    const json reply = client.request({{"command", "echo"}, {"n", i}, {"part", "A-1"}});
    EXPECT_EQ(reply["ok"], true);
    EXPECT_EQ(reply["echo"]["n"], i);
    EXPECT_EQ(reply["echo"]["part"], "A-1");
  }
}

TEST(ControlSocket, HandlerRepliesAreSentAsTheyAre) {
  const std::string path = socket_path("as_is");
  ControlServer server(path, [](const json&, const PeerCredentials&) {
    return json{{"ok", false}, {"error", "not calibrated"}, {"code", 7}};
  });
  server.start();
  EXPECT_EQ(ControlClient(path).request({{"command", "measure"}}),
            (json{{"ok", false}, {"error", "not calibrated"}, {"code", 7}}));
}

TEST(ControlSocket, PeerCredentialsAreTheClientProcess) {
  const std::string path = socket_path("peer");
  ControlServer server(path, echo_handler);
  server.start();
  const json reply = ControlClient(path).request({{"command", "whoami"}});
  EXPECT_EQ(reply["uid"], getuid());
  EXPECT_EQ(reply["gid"], getgid());
  EXPECT_EQ(reply["pid"], getpid());
}

TEST(ControlSocket, SocketFileHasMode0660AndItsDirectoryIsMade) {
  const std::string dir =
      ::testing::TempDir() + "/station_ctl_" + std::to_string(getpid()) + "/run/stationd";
  std::filesystem::remove_all(dir);
  const std::string path = dir + "/control.sock";
  {
    ControlServer server(path, echo_handler);
    struct stat st {};
    ASSERT_EQ(::stat(path.c_str(), &st), 0);
    EXPECT_TRUE(S_ISSOCK(st.st_mode));
    EXPECT_EQ(st.st_mode & 07777, 0660u);
  }
  EXPECT_FALSE(std::filesystem::exists(path)) << "the server removes its socket file";

  ControlServerOptions options;
  options.mode = 0600;
  ControlServer server(path, echo_handler, options);
  struct stat st {};
  ASSERT_EQ(::stat(path.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 07777, 0600u);
}

TEST(ControlSocket, TenClientsAreServedAtOnce) {
  // Each handler waits until all ten are inside it: served one after another, none would get
  // through.
  constexpr int kClients = 10;
  std::mutex mutex;
  std::condition_variable cv;
  int inside = 0;
  const std::string path = socket_path("ten");
  ControlServer server(path, [&](const json& request, const PeerCredentials&) {
    std::unique_lock lock(mutex);
    ++inside;
    cv.notify_all();
    const bool all = cv.wait_for(lock, kPatience, [&] { return inside >= kClients; });
    return json{{"ok", all}, {"client", request["client"]}};
  });
  server.start();
  std::vector<std::future<json>> replies;
  for (int c = 0; c < kClients; ++c) {
    replies.push_back(std::async(std::launch::async, [&path, c] {
      ControlClient client(path);
      return client.request({{"command", "status"}, {"client", c}}, kPatience * 2);
    }));
  }
  for (int c = 0; c < kClients; ++c) {
    const json reply = replies[c].get();
    EXPECT_EQ(reply["ok"], true) << "client " << c << " was not served alongside the others";
    EXPECT_EQ(reply["client"], c);
  }
}

TEST(ControlSocket, ManyRequestsFromConcurrentClientsAllGetTheirOwnReplies) {
  const std::string path = socket_path("many");
  ControlServer server(path, echo_handler);
  server.start();
  std::vector<std::future<int>> good;
  for (int c = 0; c < 10; ++c) {
    good.push_back(std::async(std::launch::async, [&path, c] {
      ControlClient client(path);
      int n = 0;
      for (int i = 0; i < 50; ++i) {
        const json reply = client.request({{"command", "echo"}, {"c", c}, {"i", i}});
        n += reply["echo"]["c"] == c && reply["echo"]["i"] == i;
      }
      return n;
    }));
  }
  for (auto& f : good) EXPECT_EQ(f.get(), 50);
}

TEST(ControlSocket, ASlowHandlerDoesNotBlockAnotherClient) {
  Gate calibration_done;
  const std::string path = socket_path("slow");
  ControlServer server(path, [&](const json& request, const PeerCredentials&) {
    if (request["command"] == "calibrate")
      return json{{"ok", calibration_done.wait()}, {"command", "calibrate"}};
    return json{{"ok", true}, {"command", request["command"]}};
  });
  server.start();
  auto calibrate = std::async(std::launch::async, [&path] {
    return ControlClient(path).request({{"command", "calibrate"}}, kPatience * 2);
  });
  // While calibrate waits, status is answered (it would time out behind a blocked server).
  ControlClient status_client(path);
  const json status = status_client.request({{"command", "status"}}, kPatience);
  EXPECT_EQ(status["command"], "status");
  EXPECT_EQ(calibrate.wait_for(milliseconds(0)), std::future_status::timeout)
      << "calibrate returned before the gate opened";
  calibration_done.open();
  const json reply = calibrate.get();
  EXPECT_EQ(reply["ok"], true);
  EXPECT_EQ(reply["command"], "calibrate");
}

TEST(ControlSocket, HandlerExceptionsBecomeErrorReplies) {
  const std::string path = socket_path("throw");
  ControlServer server(path, echo_handler);
  server.start();
  ControlClient client(path);
  EXPECT_EQ(client.request({{"command", "throw"}}),
            (json{{"ok", false}, {"error", "camera left is not connected"}}));
  const json odd = client.request({{"command", "throw-int"}});
  EXPECT_EQ(odd["ok"], false);
  EXPECT_THAT(odd["error"].get<std::string>(), HasSubstr("unknown error"));
  EXPECT_EQ(client.request({{"command", "echo"}})["ok"], true) << "the connection survives";
}

TEST(ControlSocket, BadJsonGetsAnErrorAndTheConnectionStaysOpen) {
  const std::string path = socket_path("bad_json");
  ControlServer server(path, echo_handler);
  server.start();
  RawConnection raw(path);
  ASSERT_TRUE(raw.connected());

  ASSERT_TRUE(raw.send("status please\n"));
  json reply = json::parse(raw.read_line().value());
  EXPECT_EQ(reply["ok"], false);
  EXPECT_THAT(reply["error"].get<std::string>(), StartsWith("request 1 is not valid JSON"));
  EXPECT_THAT(reply["error"].get<std::string>(), HasSubstr("{\"command\":\"status\"}"));

  ASSERT_TRUE(raw.send("[\"status\"]\r\n"));
  reply = json::parse(raw.read_line().value());
  EXPECT_EQ(reply["error"],
            "request 2 is a JSON array, not an object: send one JSON object per "
            "line, e.g. {\"command\":\"status\"}");

  ASSERT_TRUE(raw.send("{\"command\":\"echo\",\"part\":\"\xff\xfe\"}\n"));
  const std::string line = raw.read_line().value();
  ASSERT_NO_THROW(reply = json::parse(line)) << "the reply itself must be valid JSON: " << line;
  EXPECT_EQ(reply["ok"], false);
  EXPECT_THAT(reply["error"].get<std::string>(), HasSubstr("UTF-8"));

  // Blank lines are no requests; the next reply is the next request's.
  ASSERT_TRUE(raw.send("\n  \n{\"command\":\"echo\",\"n\":4}\n"));
  reply = json::parse(raw.read_line().value());
  EXPECT_EQ(reply["echo"]["n"], 4);
}

TEST(ControlSocket, DeeplyNestedJsonIsRefusedBeforeTheHandler) {
  std::atomic<int> calls{0};
  const std::string path = socket_path("nested");
  ControlServer server(path, [&](const json& request, const PeerCredentials& peer) {
    ++calls;
    return echo_handler(request, peer);  // would recurse once per level to dump its echo
  });
  server.start();
  RawConnection raw(path);
  std::string deep_object;
  for (int i = 0; i < 10000; ++i) deep_object += "{\"a\":";
  deep_object += "1" + std::string(10000, '}');
  for (const std::string& line : {std::string(30000, '[') + std::string(30000, ']'), deep_object}) {
    ASSERT_TRUE(raw.send(line + "\n"));
    const json reply = json::parse(raw.read_line().value());
    EXPECT_EQ(reply["ok"], false);
    EXPECT_THAT(reply["error"].get<std::string>(), HasSubstr("nests deeper than 64 levels"));
  }
  EXPECT_EQ(calls, 0);
  // 64 levels are fine.
  std::string ok = "{\"command\":\"echo\",\"a\":";
  for (int i = 0; i < 62; ++i) ok += "[";
  ok += "1" + std::string(62, ']') + "}";
  ASSERT_TRUE(raw.send(ok + "\n"));
  EXPECT_EQ(json::parse(raw.read_line().value())["ok"], true);
}

TEST(ControlSocket, OverlongLineIsRefusedAndTheConnectionClosed) {
  ControlServerOptions options;
  options.max_line_bytes = 1024;
  const std::string path = socket_path("long");
  ControlServer server(path, echo_handler, options);
  server.start();
  {
    // Without a line end at all: refused once the buffer passes the limit.
    RawConnection raw(path);
    ASSERT_TRUE(raw.send("{\"command\":\"echo\",\"x\":\"" + std::string(5000, 'x')));
    const json reply = json::parse(raw.read_line().value());
    EXPECT_EQ(reply["ok"], false);
    EXPECT_EQ(reply["error"],
              "request 1 is longer than 1024 bytes, and the connection is "
              "closed: send one JSON object per line, each shorter than that");
    EXPECT_TRUE(raw.closed_by_server());
  }
  {
    // A complete line that is too long, after a good one.
    RawConnection raw(path);
    ASSERT_TRUE(raw.send("{\"command\":\"echo\"}\n{\"x\":\"" + std::string(1100, 'x') + "\"}\n"));
    EXPECT_EQ(json::parse(raw.read_line().value())["ok"], true);
    const json reply = json::parse(raw.read_line().value());
    EXPECT_THAT(reply["error"].get<std::string>(), StartsWith("request 2 is longer than 1024"));
    EXPECT_TRUE(raw.closed_by_server());
  }
  // Exactly at the limit is still a request.
  const std::string padding(1024 - std::string("{\"command\":\"echo\",\"p\":\"\"}").size(), 'p');
  RawConnection raw(path);
  ASSERT_TRUE(raw.send("{\"command\":\"echo\",\"p\":\"" + padding + "\"}\n"));
  EXPECT_EQ(json::parse(raw.read_line().value())["ok"], true);
}

TEST(ControlSocket, ALastRequestWithoutLineEndIsAnswered) {
  const std::string path = socket_path("no_newline");
  ControlServer server(path, echo_handler);
  server.start();
  RawConnection raw(path);
  ASSERT_TRUE(raw.send("{\"command\":\"echo\",\"n\":9}"));
  raw.shutdown_write();  // as `printf '...' | socat - UNIX-CONNECT:...` does
  EXPECT_EQ(json::parse(raw.read_line().value())["echo"]["n"], 9);
  EXPECT_TRUE(raw.closed_by_server());
}

TEST(ControlSocket, GarbageAndVanishingClientsDoNotHurtTheServer) {
  const std::string path = socket_path("garbage");
  Gate slow;
  ControlServerOptions options;
  options.max_clients = 64;  // the limit is not under test: clients here come faster than they go
  ControlServer server(
      path,
      [&](const json& request, const PeerCredentials& peer) {
        if (request.value("command", "") == "slow") slow.wait();
        return echo_handler(request, peer);
      },
      options);
  server.start();
  std::mt19937 rng(20260101);
  std::uniform_int_distribution<int> byte(0, 255), length(0, 300);
  for (int c = 0; c < 20; ++c) {
    RawConnection raw(path);
    std::string bytes;
    for (int i = 0, n = length(rng); i < n; ++i) bytes += static_cast<char>(byte(rng));
    raw.send(bytes + "\n" + bytes);
  }
  {
    // Gone before its reply is written: the server must not die of SIGPIPE.
    RawConnection raw(path);
    raw.send("{\"command\":\"slow\"}\n");
  }
  slow.open();
  EXPECT_EQ(ControlClient(path).request({{"command", "echo"}})["ok"], true);
}

TEST(ControlSocket, MoreThanMaxClientsAreToldSo) {
  ControlServerOptions options;
  options.max_clients = 2;
  const std::string path = socket_path("max_clients");
  ControlServer server(path, echo_handler, options);
  server.start();
  std::optional<ControlClient> first(path);
  ControlClient second(path);
  ASSERT_EQ(first->request({{"command", "echo"}})["ok"], true);  // both are being served now
  ASSERT_EQ(second.request({{"command", "echo"}})["ok"], true);
  {
    RawConnection third(path);
    const json reply = json::parse(third.read_line().value());
    EXPECT_EQ(reply["ok"], false);
    EXPECT_EQ(reply["error"],
              "stationd already serves 2 control connections (the limit): close one and retry");
    EXPECT_TRUE(third.closed_by_server());
  }
  first.reset();  // frees a place; the server notices when that client's thread ends
  const auto deadline = std::chrono::steady_clock::now() + kPatience;
  bool served = false;
  while (!served && std::chrono::steady_clock::now() < deadline) {
    try {
      served = ControlClient(path).request({{"command", "echo"}})["ok"] == true;
    } catch (const ControlError&) {
      std::this_thread::sleep_for(milliseconds(20));
    }
  }
  EXPECT_TRUE(served);
}

TEST(ControlSocket, IdleConnectionsAreClosed) {
  ControlServerOptions options;
  options.idle_timeout = milliseconds(50);
  const std::string path = socket_path("idle");
  ControlServer server(path, echo_handler, options);
  server.start();
  RawConnection raw(path);
  EXPECT_TRUE(raw.closed_by_server());
}

TEST(ControlSocket, StaleSocketFileIsReplaced) {
  const std::string path = socket_path("stale");
  {
    // What a crashed stationd leaves behind: the file, and nothing listening.
    const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    std::strncpy(address.sun_path, path.c_str(), sizeof address.sun_path - 1);
    ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof address), 0);
    ::close(fd);
  }
  ASSERT_TRUE(std::filesystem::exists(path));
  ControlServer server(path, echo_handler);
  server.start();
  EXPECT_EQ(ControlClient(path).request({{"command", "echo"}})["ok"], true);
}

TEST(ControlSocket, LiveSocketIsRefused) {
  const std::string path = socket_path("live");
  ControlServer first(path, echo_handler);
  first.start();
  try {
    ControlServer second(path, echo_handler);
    FAIL() << "a second server took over a live socket";
  } catch (const ControlError& e) {
    EXPECT_EQ(std::string(e.what()),
              "another stationd is already listening on the control socket " + path +
                  ": stop it first (systemctl stop stationd), or set control.socket to another "
                  "path for this one");
  }
  EXPECT_EQ(ControlClient(path).request({{"command", "echo"}})["ok"], true)
      << "the first server lost its socket";
}

TEST(ControlSocket, AFileThatIsNotASocketIsLeftAlone) {
  const std::string path = socket_path("not_a_socket");
  std::ofstream(path) << "calibration notes\n";
  try {
    ControlServer server(path, echo_handler);
    FAIL() << "a regular file was replaced";
  } catch (const ControlError& e) {
    EXPECT_THAT(e.what(), HasSubstr(path + " exists and is not a socket"));
  }
  std::ifstream in(path);
  std::string text;
  std::getline(in, text);
  EXPECT_EQ(text, "calibration notes");
}

TEST(ControlSocket, TooLongAPathIsRefused) {
  const std::string path = ::testing::TempDir() + "/" + std::string(120, 's') + ".sock";
  try {
    ControlServer server(path, echo_handler);
    FAIL();
  } catch (const ControlError& e) {
    EXPECT_THAT(e.what(), HasSubstr("more than the 107 a Unix socket allows"));
    EXPECT_THAT(e.what(), HasSubstr("control.socket"));
  }
}

TEST(ControlSocket, StopClosesConnectionsAndRemovesTheFile) {
  const std::string path = socket_path("stop");
  ControlServer server(path, echo_handler);
  server.start();
  ControlClient client(path);
  ASSERT_EQ(client.request({{"command", "echo"}})["ok"], true);
  server.stop();
  EXPECT_FALSE(std::filesystem::exists(path));
  EXPECT_THROW(client.request({{"command", "echo"}}, milliseconds(2000)), ControlError);
  EXPECT_THROW(server.start(), ControlError);
  server.stop();  // again: nothing to do
}

TEST(ControlClient, TimesOutWhenNoReplyComes) {
  Gate release;
  const std::string path = socket_path("timeout");
  ControlServer server(path, [&](const json&, const PeerCredentials&) {
    release.wait();
    return json{{"ok", true}};
  });
  server.start();
  ControlClient client(path);
  try {
    client.request({{"command", "calibrate"}}, milliseconds(100));
    FAIL() << "no timeout";
  } catch (const ControlError& e) {
    EXPECT_EQ(std::string(e.what()),
              "stationd at " + path +
                  " did not reply to \"calibrate\" within 0.1 s: it may be busy or hung "
                  "(journalctl -u stationd), or give a longer timeout");
  }
  // The late reply would be taken for the next one's: the connection is given up.
  try {
    client.request({{"command", "status"}});
    FAIL() << "the connection was reused after a timeout";
  } catch (const ControlError& e) {
    EXPECT_THAT(e.what(), HasSubstr("is closed after an earlier failure: connect again"));
  }
  release.open();
}

TEST(ControlClient, NoDaemonGivesTheHint) {
  const std::string path = socket_path("nobody_here");
  try {
    ControlClient client(path);
    FAIL() << "connected to nothing";
  } catch (const ControlError& e) {
    EXPECT_EQ(std::string(e.what()),
              "cannot connect to stationd at " + path +
                  ": No such file or directory; is stationd running? (systemctl status "
                  "stationd), or give --socket");
  }
}

// A listener that is not stationd: answers each connection with `reply` (then closes).
class FakeServer {
 public:
  FakeServer(const std::string& path, std::string reply) : reply_(std::move(reply)) {
    fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    std::strncpy(address.sun_path, path.c_str(), sizeof address.sun_path - 1);
    ::bind(fd_, reinterpret_cast<sockaddr*>(&address), sizeof address);
    ::listen(fd_, 4);
    thread_ = std::thread([this] {
      const int client = ::accept(fd_, nullptr, nullptr);
      if (client < 0) return;
      char buffer[256];
      [[maybe_unused]] const ssize_t got = ::recv(client, buffer, sizeof buffer, 0);
      [[maybe_unused]] const ssize_t sent =
          ::send(client, reply_.data(), reply_.size(), MSG_NOSIGNAL);
      ::close(client);
    });
  }
  ~FakeServer() {
    ::shutdown(fd_, SHUT_RDWR);
    thread_.join();
    ::close(fd_);
  }

 private:
  std::string reply_;
  int fd_ = -1;
  std::thread thread_;
};

TEST(ControlClient, AReplyThatIsNotJsonIsAnError) {
  const std::string path = socket_path("not_json");
  FakeServer fake(path, "HTTP/1.0 400 Bad Request\n");
  ControlClient client(path);
  try {
    client.request({{"command", "status"}});
    FAIL();
  } catch (const ControlError& e) {
    EXPECT_THAT(e.what(),
                StartsWith("stationd at " + path + " sent a reply to \"status\" that is not JSON"));
  }
}

TEST(ControlClient, AConnectionClosedBeforeTheReplyIsAnError) {
  const std::string path = socket_path("closed");
  FakeServer fake(path, "");
  ControlClient client(path);
  try {
    client.request({{"command", "status"}});
    FAIL();
  } catch (const ControlError& e) {
    EXPECT_THAT(e.what(), HasSubstr("closed the connection before replying to \"status\""));
  }
}

}  // namespace
}  // namespace station::daemon
