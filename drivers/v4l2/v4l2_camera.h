// V4l2Camera: a camera behind a Linux /dev/video* node, mmap streaming.
#pragma once

#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "drivers/camera.h"
#include "drivers/registry.h"

namespace station::drivers::v4l2 {

struct V4l2Options {
  int buffers = 4;
  std::chrono::milliseconds reconnect_backoff_min{100};
  std::chrono::milliseconds reconnect_backoff_max{1000};
};

V4l2Options parse_options(const BackendOptions& options);

// V4L2 devices have no standard trigger input. TriggerMode::kSoftware is emulated: the camera
// streams, and grab() after software_trigger() returns the first frame the kernel stamped after
// the trigger. TriggerMode::kHardware is refused. Good for set-up and tests, not for a moving part.
class V4l2Camera final : public Camera {
 public:
  // path: "/dev/video0", or "video0". Throws DeviceError(kNotFound / kPermission / kUnsupported)
  // naming the path.
  V4l2Camera(const std::string& path, const V4l2Options& options);
  ~V4l2Camera() override;

  CameraInfo info() const override { return info_; }
  void configure(const CameraConfig& config) override;
  CameraConfig config() const override { return config_; }
  cv::Size frame_size() const override { return {width_, height_}; }
  void start() override;
  void stop() override;
  bool started() const override { return started_; }
  Frame grab(std::chrono::milliseconds timeout) override;
  int drain() override;
  void software_trigger() override;
  CameraStatistics statistics() const override { return statistics_; }
  bool disconnected() const override { return disconnected_; }
  void set_disconnect_callback(DisconnectCallback callback) override;
  void reconnect(std::chrono::milliseconds timeout) override;

  std::uint32_t fourcc() const { return fourcc_; }

 private:
  struct Mapping {
    void* address = nullptr;
    std::size_t length = 0;
  };

  void open_device();
  void close_device();
  void apply_config();
  void set_control(std::uint32_t id, std::int32_t value, const std::string& what);
  void unmap_buffers();
  [[noreturn]] void lost(const std::string& why);
  [[noreturn]] void sys_fail(const std::string& action);

  std::string path_;
  std::string device_name_;
  V4l2Options options_;
  CameraInfo info_;
  CameraConfig config_;
  bool configured_ = false;
  int fd_ = -1;
  std::vector<Mapping> mappings_;
  std::uint32_t fourcc_ = 0;
  int width_ = 0;
  int height_ = 0;
  int bytes_per_line_ = 0;
  bool started_ = false;
  bool disconnected_ = false;
  DisconnectCallback callback_;
  CameraStatistics statistics_;
  std::optional<std::uint32_t> last_sequence_;
  std::uint64_t sequence_epoch_ = 0;
  std::optional<std::int64_t> trigger_after_ns_;
};

}  // namespace station::drivers::v4l2
