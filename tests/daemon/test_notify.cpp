// sd_notify traffic of stationd's Notifier, received on a NOTIFY_SOCKET that the test binds.
#include <fcntl.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <optional>
#include <string>

#include <gtest/gtest.h>

#include "daemon/notify.h"

namespace station::daemon {
namespace {

using std::chrono::microseconds;

// A datagram socket standing in for systemd's notify socket; the environment is cleaned after.
class NotifySocket {
 public:
  NotifySocket() {
    dir_ = ::testing::TempDir() + "/station_notify_" + std::to_string(getpid());
    std::filesystem::create_directories(dir_);
    path_ = dir_ + "/notify.sock";
    std::filesystem::remove(path_);
    fd_ = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    std::strncpy(address.sun_path, path_.c_str(), sizeof address.sun_path - 1);
    bound_ = ::bind(fd_, reinterpret_cast<sockaddr*>(&address), sizeof address) == 0;
    timeval tv{5, 0};  // a wide margin: only a missing datagram runs into it
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    ::setenv("NOTIFY_SOCKET", path_.c_str(), 1);
  }
  ~NotifySocket() {
    ::close(fd_);
    std::filesystem::remove(path_);
    for (const char* name : {"NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"}) ::unsetenv(name);
  }
  bool bound() const { return bound_; }
  // The next datagram, or nullopt if none came within the timeout.
  std::optional<std::string> receive() {
    char buffer[4096];
    const ssize_t k = ::recv(fd_, buffer, sizeof buffer, 0);
    if (k < 0) return std::nullopt;
    return std::string(buffer, static_cast<std::size_t>(k));
  }
  // True when nothing is waiting (without blocking).
  bool empty() {
    char buffer[16];
    return ::recv(fd_, buffer, sizeof buffer, MSG_DONTWAIT) < 0;
  }

 private:
  std::string dir_, path_;
  int fd_ = -1;
  bool bound_ = false;
};

TEST(Notifier, SendsTheStatesSystemdWaitsFor) {
  NotifySocket socket;
  ASSERT_TRUE(socket.bound());
  Notifier notifier;
  EXPECT_TRUE(notifier.enabled());

  notifier.status("Starting: opening cameras");
  EXPECT_EQ(socket.receive(), "STATUS=Starting: opening cameras");
  notifier.ready();
  EXPECT_EQ(socket.receive(), "READY=1\nSTATUS=Starting: opening cameras")
      << "READY=1 carries the last status";
  notifier.status("Measuring\nREADY=1");
  EXPECT_EQ(socket.receive(), "STATUS=Measuring READY=1")
      << "a line break must not smuggle in another assignment";
  notifier.watchdog();
  EXPECT_EQ(socket.receive(), "WATCHDOG=1");
  notifier.reloading();
  const auto reloading = socket.receive();
  ASSERT_TRUE(reloading.has_value());
  EXPECT_EQ(reloading->rfind("RELOADING=1\nMONOTONIC_USEC=", 0), 0u) << *reloading;
  const auto usec = std::stoull(reloading->substr(reloading->find('=', 12) + 1));
  EXPECT_GT(usec, 0u);
  notifier.stopping();
  EXPECT_EQ(socket.receive(), "STOPPING=1");
  EXPECT_TRUE(socket.empty());
}

TEST(Notifier, ReadyWithoutAStatusSaysReady) {
  NotifySocket socket;
  ASSERT_TRUE(socket.bound());
  Notifier notifier;
  notifier.ready();
  EXPECT_EQ(socket.receive(), "READY=1\nSTATUS=Ready");
}

TEST(Notifier, WatchdogIntervalIsHalfOfWatchdogUsec) {
  NotifySocket socket;
  ::setenv("WATCHDOG_USEC", "10000000", 1);  // WatchdogSec=10
  ::setenv("WATCHDOG_PID", std::to_string(getpid()).c_str(), 1);
  Notifier notifier;
  ASSERT_TRUE(notifier.watchdog_interval().has_value());
  EXPECT_EQ(*notifier.watchdog_interval(), microseconds(5000000));

  ::unsetenv("WATCHDOG_PID");  // systemd may leave it out: then the watchdog is ours
  ::setenv("WATCHDOG_USEC", "3000", 1);
  EXPECT_EQ(Notifier().watchdog_interval(), microseconds(1500));
}

TEST(Notifier, WatchdogOffForAnotherProcessOrWithoutWatchdogUsec) {
  NotifySocket socket;
  ::setenv("WATCHDOG_USEC", "10000000", 1);
  ::setenv("WATCHDOG_PID", std::to_string(getpid() + 1).c_str(), 1);  // meant for another pid
  EXPECT_FALSE(Notifier().watchdog_interval().has_value());
  ::unsetenv("WATCHDOG_PID");
  ::unsetenv("WATCHDOG_USEC");
  EXPECT_FALSE(Notifier().watchdog_interval().has_value());
  ::setenv("WATCHDOG_USEC", "ten seconds", 1);
  EXPECT_FALSE(Notifier().watchdog_interval().has_value());
}

TEST(Notifier, DisabledWithoutNotifySocket) {
  for (const char* name : {"NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"}) ::unsetenv(name);
  Notifier notifier;
  EXPECT_FALSE(notifier.enabled());
  EXPECT_FALSE(notifier.watchdog_interval().has_value());
  // Every call is a no-op, not an error, so that stationd runs the same by hand.
  notifier.ready();
  notifier.status("Measuring");
  notifier.watchdog();
  notifier.reloading();
  notifier.stopping();
}

TEST(Notifier, AVanishedNotifySocketIsReportedOnceAndNotFatal) {
  const std::string dir = ::testing::TempDir() + "/station_notify_" + std::to_string(getpid());
  std::filesystem::create_directories(dir);
  const std::string missing = dir + "/gone.sock";
  std::filesystem::remove(missing);
  ::setenv("NOTIFY_SOCKET", missing.c_str(), 1);
  Notifier notifier;
  ASSERT_TRUE(notifier.enabled());
  const std::string log_path = missing + ".stderr";
  ::fflush(stderr);
  const int saved = ::dup(STDERR_FILENO);
  const int fd = ::open(log_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
  ::dup2(fd, STDERR_FILENO);
  ::close(fd);
  notifier.watchdog();  // the socket is gone: stationd carries on, and says why once
  notifier.watchdog();
  notifier.status("still running");
  ::dup2(saved, STDERR_FILENO);
  ::close(saved);
  ::unsetenv("NOTIFY_SOCKET");

  std::ifstream in(log_path);
  std::string line, all;
  int lines = 0;
  while (std::getline(in, line)) {
    ++lines;
    all += line;
  }
  EXPECT_EQ(lines, 1) << all;
  EXPECT_EQ(all.rfind("<4>cannot notify the service manager at NOTIFY_SOCKET=" + missing, 0), 0u)
      << all;
}

}  // namespace
}  // namespace station::daemon
