// AravisCamera: a GigE Vision or USB3 Vision camera through libaravis 0.8.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "drivers/camera.h"
#include "drivers/registry.h"

// Aravis types, kept out of the header's includes so that users do not need GLib's headers.
typedef struct _ArvCamera ArvCamera;
typedef struct _ArvStream ArvStream;

namespace station::drivers::aravis {

enum class PacketSocket { kAuto, kOn, kOff };

// Transport settings, from BackendOptions (keys in docs/drivers.md).
struct AravisOptions {
  int buffers = 8;                              // Stream buffer pool, frames.
  std::optional<int> packet_size;               // Bytes; unset: keep the camera's; 0: negotiate.
  std::optional<std::int64_t> packet_delay_ns;  // Inter-packet delay (GevSCPD).
  // The packet socket (PF_PACKET, needs CAP_NET_RAW) is Aravis's fast path; it sees no loopback
  // traffic, so kAuto turns it off for cameras on 127.0.0.0/8.
  PacketSocket packet_socket = PacketSocket::kAuto;
  std::optional<int> socket_buffer_bytes;  // Unset: automatic (sized to the payload).
  bool packet_resend = true;
  std::optional<int> packet_timeout_ms;   // Wait for a missing packet before asking for it.
  std::optional<int> frame_retention_ms;  // Give up on an incomplete frame after this.
  std::chrono::milliseconds watchdog_period{250};  // GVCP liveness probe, 0 disables it.
  std::chrono::milliseconds reconnect_backoff_min{100};
  std::chrono::milliseconds reconnect_backoff_max{1000};
};

// Throws DeviceError(kConfig) for unknown keys and bad values.
AravisOptions parse_options(const BackendOptions& options);

class AravisCamera final : public Camera {
 public:
  // id: an IP address, a serial number, or an Aravis device id ("Vendor-Serial"). Throws
  // DeviceError(kNotFound) naming the cameras that are visible.
  AravisCamera(const std::string& id, const AravisOptions& options);
  ~AravisCamera() override;

  CameraInfo info() const override;
  void configure(const CameraConfig& config) override;
  CameraConfig config() const override { return config_; }
  cv::Size frame_size() const override { return frame_size_; }
  void start() override;
  void stop() override;
  bool started() const override { return started_; }
  Frame grab(std::chrono::milliseconds timeout) override;
  int drain() override;
  void software_trigger() override;
  CameraStatistics statistics() const override;
  bool disconnected() const override { return disconnected_.load(); }
  void set_disconnect_callback(DisconnectCallback callback) override;
  void reconnect(std::chrono::milliseconds timeout) override;

  // Aravis's own view, for logs: "GigE Vision" or "USB3 Vision".
  std::string transport() const;

 private:
  void open_device();
  void close_device();
  void apply_config();
  void create_stream();
  void destroy_stream();
  void report_disconnect(const std::string& why);
  void watchdog_loop();
  void start_watchdog();
  void stop_watchdog();
  std::uint64_t extend_frame_id(std::uint64_t raw);
  [[noreturn]] void fail(const void* gerror, const std::string& action);

  static void on_control_lost(void* device, void* self);

  std::string id_;
  std::string device_name_;  // "aravis:<id>", the prefix of every message.
  AravisOptions options_;
  CameraInfo info_;
  CameraConfig config_;
  bool configured_ = false;
  cv::Size frame_size_;
  ArvCamera* camera_ = nullptr;  // Owned reference (closed in close_device()).
  ArvStream* stream_ = nullptr;  // Owned reference (destroy_stream()).
  unsigned long control_lost_handler_ = 0;
  std::atomic<bool> control_lost_seen_{false};  // Aravis emitted control-lost for camera_
  bool is_gv_ = false;
  bool started_ = false;
  bool was_started_ = false;
  std::atomic<bool> disconnected_{false};
  std::mutex callback_mutex_;
  DisconnectCallback callback_;
  // Totals of streams already destroyed, so that statistics() survive restarts.
  CameraStatistics base_;
  std::uint64_t timeouts_ = 0;
  std::uint64_t failed_local_ = 0;
  std::optional<std::uint64_t> last_raw_id_;
  std::uint64_t id_epoch_ = 0;
  // Watchdog thread: probes a GigE camera so that a disconnect shows within a second.
  std::thread watchdog_;
  std::mutex watchdog_mutex_;
  std::condition_variable watchdog_cv_;
  bool watchdog_stop_ = false;
};

}  // namespace station::drivers::aravis
