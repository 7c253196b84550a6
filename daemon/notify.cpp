// sd_notify(3) for stationd, through libsystemd.
#include "daemon/notify.h"

#include <time.h>

#include <cerrno>
#include <cstdint>
#include <cstdlib>
#include <cstring>

#include <systemd/sd-daemon.h>

#include "daemon/log.h"

namespace station::daemon {
namespace {

// A line break would start a new assignment in the notify datagram (STATUS=x\nREADY=1).
std::string one_line(const std::string& text) {
  std::string out = text;
  for (char& c : out)
    if (c == '\n' || c == '\r') c = ' ';
  return out;
}

std::uint64_t monotonic_usec() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::uint64_t>(ts.tv_sec) * 1000000u +
         static_cast<std::uint64_t>(ts.tv_nsec) / 1000u;
}

}  // namespace

Notifier::Notifier() {
  const char* socket = std::getenv("NOTIFY_SOCKET");
  enabled_ = socket && *socket;
  std::uint64_t usec = 0;
  if (sd_watchdog_enabled(0, &usec) > 0 && usec > 0)
    watchdog_interval_ = std::chrono::microseconds(usec / 2);
}

bool Notifier::enabled() const { return enabled_; }

void Notifier::ready() {
  std::string status;
  {
    const std::lock_guard lock(mutex_);
    status = last_status_.empty() ? "Ready" : last_status_;
  }
  send("READY=1\nSTATUS=" + status);
}

void Notifier::status(const std::string& text) {
  const std::string line = one_line(text);
  {
    const std::lock_guard lock(mutex_);
    last_status_ = line;
  }
  send("STATUS=" + line);
}

void Notifier::reloading() {
  send("RELOADING=1\nMONOTONIC_USEC=" + std::to_string(monotonic_usec()));
}

void Notifier::stopping() { send("STOPPING=1"); }

void Notifier::watchdog() { send("WATCHDOG=1"); }

std::optional<std::chrono::microseconds> Notifier::watchdog_interval() const {
  return watchdog_interval_;
}

void Notifier::send(const std::string& state) {
  if (!enabled_) return;
  const int r = sd_notify(0, state.c_str());
  if (r >= 0) return;
  const std::lock_guard lock(mutex_);
  if (warned_) return;
  warned_ = true;
  const char* socket = std::getenv("NOTIFY_SOCKET");
  log(Priority::kWarning, std::string("cannot notify the service manager at NOTIFY_SOCKET=") +
                              (socket ? socket : "") + ": " + std::strerror(-r) +
                              "; systemd will not see stationd's state (and its watchdog may "
                              "stop it); check the unit's NotifyAccess=main");
}

}  // namespace station::daemon
