// sd_notify(3) for stationd: readiness, status text, reload and stop, and the watchdog.
#pragma once

#include <chrono>
#include <mutex>
#include <optional>
#include <string>

namespace station::daemon {

// Tells the service manager how stationd is doing. Without $NOTIFY_SOCKET (started by hand, or
// by a unit that is not Type=notify) every call does nothing, so the daemon calls them always.
// Safe to call from several threads.
class Notifier {
 public:
  // Reads $NOTIFY_SOCKET, and $WATCHDOG_USEC / $WATCHDOG_PID through sd_watchdog_enabled(0, ...).
  // The environment is left as it is, so that a Notifier made after a reload sees the same.
  Notifier();

  bool enabled() const;  // $NOTIFY_SOCKET is set

  // READY=1 with STATUS= the last text given to status(), or "Ready" if none. After a reload
  // (reloading()), call ready() again when the new configuration is in effect.
  void ready();
  // STATUS=text, shown by `systemctl status stationd`; line breaks become spaces.
  void status(const std::string& text);
  void reloading();  // RELOADING=1 with MONOTONIC_USEC=, on SIGHUP before re-reading the config
  void stopping();   // STOPPING=1, on SIGTERM before shutting down
  void watchdog();   // WATCHDOG=1: call every watchdog_interval() while the station is healthy

  // Half of $WATCHDOG_USEC when the watchdog is on for this process (the interval at which to
  // call watchdog()); nullopt when it is off.
  std::optional<std::chrono::microseconds> watchdog_interval() const;

 private:
  void send(const std::string& state);

  bool enabled_ = false;
  std::optional<std::chrono::microseconds> watchdog_interval_;
  mutable std::mutex mutex_;
  std::string last_status_;
  bool warned_ = false;  // a failing notify socket is reported once, not on every watchdog ping
};

}  // namespace station::daemon
