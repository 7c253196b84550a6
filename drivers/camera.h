// Camera: the interface every camera backend implements (Aravis, V4L2, the simulator's sim).
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <string_view>

#include <opencv2/core/mat.hpp>

#include "drivers/error.h"

namespace station::drivers {

enum class PixelFormat {
  kMono8,   // CV_8UC1.
  kMono12,  // Unpacked, one CV_16UC1 sample per pixel holding 0..4095.
  kMono16,  // CV_16UC1.
};

std::string_view to_string(PixelFormat format);
// Accepts "Mono8", "Mono12", "Mono16" (case-insensitive); throws DeviceError(kConfig) otherwise.
PixelFormat parse_pixel_format(std::string_view text);

enum class TriggerMode {
  kFreeRun,   // The camera streams at its own frame rate; for focusing and set-up only.
  kSoftware,  // One frame per Camera::software_trigger().
  kHardware,  // One frame per edge on CameraConfig::trigger_line (e.g. "Line0").
};

std::string_view to_string(TriggerMode mode);

// A region of interest in sensor pixels. Width or height 0 means "the whole sensor".
struct Roi {
  int x = 0;
  int y = 0;
  int width = 0;
  int height = 0;
  bool full_sensor() const { return width <= 0 || height <= 0; }
};

struct CameraConfig {
  PixelFormat pixel_format = PixelFormat::kMono8;
  std::optional<double> exposure_us;  // Unset: leave the camera's value.
  std::optional<double> gain_db;      // Unset: leave the camera's value.
  Roi roi;                            // Default: the whole sensor.
  TriggerMode trigger = TriggerMode::kSoftware;
  std::string trigger_line = "Line0";  // Used by TriggerMode::kHardware only.
};

// The host clock of Frame::host_timestamp_ns: CLOCK_MONOTONIC, ns (std::chrono::steady_clock on
// Linux reads the same clock).
std::int64_t monotonic_ns();

// One image as delivered by a camera.
struct Frame {
  cv::Mat image;  // CV_8UC1 for Mono8, CV_16UC1 for Mono12 and Mono16. Owns its pixels.
  PixelFormat pixel_format = PixelFormat::kMono8;
  // The camera's own clock (device ticks converted to ns); only comparable between cameras whose
  // clocks are synchronised (PTP), 0 if the device gives none.
  std::int64_t camera_timestamp_ns = 0;
  // CLOCK_MONOTONIC, ns, when the host received the frame (Aravis: arrival of its first packet,
  // the GVSP leader, so a frame completed late by resends keeps its early time; V4L2: the
  // kernel's buffer timestamp). Comparable between cameras on one host.
  std::int64_t host_timestamp_ns = 0;
  // The device's frame counter (GigE Vision block id, V4L2 sequence): consecutive frames differ
  // by one, so a gap is a lost frame.
  std::uint64_t frame_id = 0;
};

// Counters since open(), kept across reconnects.
struct CameraStatistics {
  std::uint64_t completed = 0;        // Frames delivered whole.
  std::uint64_t failed = 0;           // Frames that arrived incomplete or corrupt.
  std::uint64_t timeouts = 0;         // grab() calls that ran out of time.
  std::uint64_t missing_packets = 0;  // GigE Vision packets never received.
  std::uint64_t resent_packets = 0;   // GigE Vision packets received after a resend request.
  std::uint64_t resend_requests = 0;  // GigE Vision resend requests sent.
  std::uint64_t underruns = 0;        // Frames lost because no buffer was free.
  std::uint64_t reconnects = 0;       // Successful reconnect() calls.
};

struct CameraInfo {
  std::string backend;  // "aravis", "v4l2", "sim", ...
  std::string id;       // What the camera was opened with.
  std::string vendor;
  std::string model;
  std::string serial;
  std::string address;  // IP address, USB path or device node, as the backend knows it.
};

// A camera opened by its backend's factory (see drivers/registry.h). Not thread-safe: one thread
// drives a camera; only the disconnect callback may run on a backend's own thread.
class Camera {
 public:
  using DisconnectCallback = std::function<void(const DeviceError&)>;

  virtual ~Camera() = default;
  Camera(const Camera&) = delete;
  Camera& operator=(const Camera&) = delete;

  virtual CameraInfo info() const = 0;

  // Applies a whole configuration; only while stopped. Throws DeviceError(kConfig) naming the
  // setting the camera refused.
  virtual void configure(const CameraConfig& config) = 0;
  virtual CameraConfig config() const = 0;
  // Frame size in pixels after configure().
  virtual cv::Size frame_size() const = 0;

  virtual void start() = 0;
  virtual void stop() = 0;
  virtual bool started() const = 0;

  // The next frame, waiting at most `timeout`. Throws DeviceError with kTimeout, kDroppedFrame
  // (the frame came incomplete: counted in statistics().failed) or kDisconnected.
  virtual Frame grab(std::chrono::milliseconds timeout) = 0;
  // Discards frames already received; returns how many.
  virtual int drain() = 0;

  virtual void software_trigger() = 0;

  virtual CameraStatistics statistics() const = 0;

  // Disconnect event, polled or pushed. The callback may run on a backend thread, so it must only
  // record or signal; it is called at most once per connection.
  virtual bool disconnected() const = 0;
  virtual void set_disconnect_callback(DisconnectCallback callback) = 0;

  // Opens the device again after a disconnect, retrying with a growing delay until `timeout`,
  // then re-applies the configuration and restarts streaming if it was started. Throws
  // DeviceError(kDisconnected) if the device is still gone at the deadline.
  virtual void reconnect(std::chrono::milliseconds timeout) = 0;

 protected:
  Camera() = default;
};

// Bytes per pixel of a format as delivered in Frame::image.
int bytes_per_pixel(PixelFormat format);
// The OpenCV type of Frame::image for a format.
int cv_type(PixelFormat format);
// Significant bits of a sample: 8, 12 or 16 (a Mono12 sample is 0..4095 in 16 bits).
int bit_depth(PixelFormat format);

}  // namespace station::drivers
