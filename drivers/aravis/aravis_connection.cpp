// AravisCamera's connection supervision: the disconnect callback, the watchdog that notices a
// camera gone quiet, and reconnecting to the same device.
#include "drivers/aravis/aravis_camera.h"

#include <arv.h>

#include <chrono>
#include <string>
#include <thread>

#include "drivers/aravis/aravis_error.h"
#include "drivers/aravis/gobject_ptr.h"
#include "drivers/aravis/gvcp_probe.h"

namespace station::drivers::aravis {

void AravisCamera::set_disconnect_callback(DisconnectCallback callback) {
  std::lock_guard lock(callback_mutex_);
  callback_ = std::move(callback);
}

void AravisCamera::report_disconnect(const std::string& why) {
  if (disconnected_.exchange(true)) return;
  DeviceError error(ErrorKind::kDisconnected, device_name_, why);
  std::lock_guard lock(callback_mutex_);
  if (callback_) callback_(error);
}

void AravisCamera::on_control_lost(void* /*device*/, void* self) {
  // Runs on Aravis's heartbeat thread.
  static_cast<AravisCamera*>(self)->control_lost_seen_.store(true);
  static_cast<AravisCamera*>(self)->report_disconnect(
      "control of the camera lost (no heartbeat answer): check its cable, switch port and power");
}

void AravisCamera::start_watchdog() {
  if (!is_gv_ || options_.watchdog_period.count() == 0 || info_.address.empty()) return;
  {
    std::lock_guard lock(watchdog_mutex_);
    watchdog_stop_ = false;
  }
  watchdog_ = std::thread([this] { watchdog_loop(); });
}

void AravisCamera::stop_watchdog() {
  if (!watchdog_.joinable()) return;
  {
    std::lock_guard lock(watchdog_mutex_);
    watchdog_stop_ = true;
  }
  watchdog_cv_.notify_all();
  watchdog_.join();
}

void AravisCamera::watchdog_loop() {
  GvcpProbe probe(info_.address);
  int silent_rounds = 0;
  std::unique_lock lock(watchdog_mutex_);
  while (!watchdog_stop_ && !disconnected_) {
    if (watchdog_cv_.wait_for(lock, options_.watchdog_period, [this] { return watchdog_stop_; })) {
      break;
    }
    lock.unlock();
    const ProbeResult result = probe.probe(std::chrono::milliseconds(150), 3);
    lock.lock();
    if (watchdog_stop_) break;
    if (result == ProbeResult::kAlive) {
      silent_rounds = 0;
    } else if (result == ProbeResult::kRefused) {
      lock.unlock();
      report_disconnect(
          "the camera's control port is closed (camera restarted or gone): check "
          "its power and cable");
      lock.lock();
    } else if (++silent_rounds >= 2) {
      lock.unlock();
      report_disconnect(
          "the camera has not answered for about a second: check its cable, switch "
          "port and power");
      lock.lock();
    }
  }
}

void AravisCamera::reconnect(std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  const bool restart = started_ || was_started_;
  was_started_ = restart;
  started_ = false;
  destroy_stream();
  close_device();
  auto backoff = options_.reconnect_backoff_min;
  std::string last_error = "not tried";
  while (true) {
    try {
      open_device();
      if (configured_) apply_config();
      if (restart) start();
      was_started_ = false;
      ++base_.reconnects;
      return;
    } catch (const DeviceError& e) {
      last_error = e.what();
      started_ = false;
      destroy_stream();
      close_device();
    }
    const auto now = std::chrono::steady_clock::now();
    if (now >= deadline) break;
    std::this_thread::sleep_for(
        std::min<std::chrono::steady_clock::duration>(backoff, deadline - now));
    backoff = std::min(backoff * 2, options_.reconnect_backoff_max);
  }
  disconnected_.store(true);
  throw DeviceError(ErrorKind::kDisconnected, device_name_,
                    "camera still unreachable after " + std::to_string(timeout.count()) +
                        " ms of reconnect attempts; last error: " + last_error);
}

}  // namespace station::drivers::aravis
