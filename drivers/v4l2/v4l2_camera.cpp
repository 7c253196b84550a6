// V4l2Camera: VIDIOC_* ioctls, mmap buffers, kernel timestamps, reconnect by reopening the node.
#include "drivers/v4l2/v4l2_camera.h"

#include <fcntl.h>
#include <linux/videodev2.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <limits>
#include <thread>

#include "drivers/backend_options.h"
#include "drivers/v4l2/pixel_convert.h"

namespace station::drivers::v4l2 {
namespace {

int xioctl(int fd, unsigned long request, void* arg) {
  int r;
  do {
    r = ioctl(fd, request, arg);
  } while (r == -1 && errno == EINTR);
  return r;
}

bool is_gone(int err) { return err == ENODEV || err == ENXIO || err == EIO; }

std::string normalise_path(const std::string& path) {
  return path.find('/') == std::string::npos ? "/dev/" + path : path;
}

}  // namespace

V4l2Options parse_options(const BackendOptions& options) {
  const OptionReader r("v4l2", options,
                       {"buffers", "reconnect_backoff_min_ms", "reconnect_backoff_max_ms"});
  constexpr std::int64_t kIntMax = std::numeric_limits<int>::max();
  V4l2Options o;
  if (const auto v = r.integer("buffers", 2, 32)) o.buffers = static_cast<int>(*v);
  if (const auto v = r.integer("reconnect_backoff_min_ms", 1, kIntMax)) {
    o.reconnect_backoff_min = std::chrono::milliseconds(*v);
  }
  if (const auto v = r.integer("reconnect_backoff_max_ms", 1, kIntMax)) {
    o.reconnect_backoff_max = std::chrono::milliseconds(*v);
  }
  return o;
}

V4l2Camera::V4l2Camera(const std::string& path, const V4l2Options& options)
    : path_(normalise_path(path)), device_name_("v4l2:" + path_), options_(options) {
  open_device();
}

V4l2Camera::~V4l2Camera() {
  try {
    stop();
  } catch (...) {
    // Closing the fd below stops streaming in the kernel anyway.
  }
  close_device();
}

void V4l2Camera::sys_fail(const std::string& action) {
  const int err = errno;
  if (is_gone(err)) lost(action + " failed: " + std::strerror(err));
  throw DeviceError(ErrorKind::kIo, device_name_, action + " failed: " + std::strerror(err));
}

void V4l2Camera::lost(const std::string& why) {
  if (!disconnected_) {
    disconnected_ = true;
    DeviceError error(ErrorKind::kDisconnected, device_name_,
                      why + "; check the USB cable and port (reconnect pending)");
    if (callback_) callback_(error);
  }
  throw DeviceError(ErrorKind::kDisconnected, device_name_, why + "; check the USB cable and port");
}

void V4l2Camera::open_device() {
  fd_ = ::open(path_.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
  if (fd_ < 0) {
    const int err = errno;
    if (err == ENOENT || err == ENODEV || err == ENXIO) {
      throw DeviceError(ErrorKind::kNotFound, device_name_,
                        "no video device at " + path_ +
                            ": check that the camera is plugged in and which node it got "
                            "(v4l2-ctl --list-devices)");
    }
    if (err == EACCES || err == EPERM) {
      throw DeviceError(
          ErrorKind::kPermission, device_name_,
          "no permission to open " + path_ + ": add the service user to group 'video'");
    }
    if (err == EBUSY) {
      throw DeviceError(ErrorKind::kBusy, device_name_,
                        path_ + " is in use by another program: close it");
    }
    throw DeviceError(ErrorKind::kIo, device_name_,
                      "opening " + path_ + " failed: " + std::strerror(err));
  }
  v4l2_capability cap{};
  if (xioctl(fd_, VIDIOC_QUERYCAP, &cap) != 0) {
    const int err = errno;
    close_device();
    throw DeviceError(
        ErrorKind::kUnsupported, device_name_,
        path_ + " is not a V4L2 device (VIDIOC_QUERYCAP: " + std::strerror(err) + ")");
  }
  const std::uint32_t caps =
      (cap.capabilities & V4L2_CAP_DEVICE_CAPS) != 0 ? cap.device_caps : cap.capabilities;
  if ((caps & V4L2_CAP_VIDEO_CAPTURE) == 0 || (caps & V4L2_CAP_STREAMING) == 0) {
    close_device();
    throw DeviceError(ErrorKind::kUnsupported, device_name_,
                      path_ +
                          " cannot stream video capture (it may be the camera's metadata "
                          "node: try the node before or after it)");
  }
  info_ = {};
  info_.backend = "v4l2";
  info_.id = path_;
  info_.vendor = reinterpret_cast<const char*>(cap.driver);
  info_.model = reinterpret_cast<const char*>(cap.card);
  info_.serial = reinterpret_cast<const char*>(cap.bus_info);
  info_.address = path_;
  disconnected_ = false;
  last_sequence_.reset();
}

void V4l2Camera::close_device() {
  unmap_buffers();
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

void V4l2Camera::unmap_buffers() {
  for (const Mapping& m : mappings_) munmap(m.address, m.length);
  mappings_.clear();
}

void V4l2Camera::configure(const CameraConfig& config) {
  if (started_) {
    throw DeviceError(ErrorKind::kConfig, device_name_,
                      "configure() while streaming: stop the camera first");
  }
  if (config.trigger == TriggerMode::kHardware) {
    throw DeviceError(ErrorKind::kUnsupported, device_name_,
                      "V4L2 cameras have no standard hardware trigger: use the aravis backend "
                      "for triggered cameras, or software/free-run mode");
  }
  if (config.roi.x != 0 || config.roi.y != 0) {
    throw DeviceError(ErrorKind::kUnsupported, device_name_,
                      "ROI offsets are not supported on V4L2: give a size only");
  }
  config_ = config;
  configured_ = true;
  apply_config();
}

void V4l2Camera::apply_config() {
  // Formats the device offers, in its order of preference.
  std::vector<std::uint32_t> offered;
  for (std::uint32_t i = 0;; ++i) {
    v4l2_fmtdesc desc{};
    desc.index = i;
    desc.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    if (xioctl(fd_, VIDIOC_ENUM_FMT, &desc) != 0) break;
    offered.push_back(desc.pixelformat);
  }
  std::vector<std::uint32_t> wanted;
  switch (config_.pixel_format) {
    case PixelFormat::kMono8:
      wanted = {V4L2_PIX_FMT_GREY, V4L2_PIX_FMT_YUYV};
      break;
    case PixelFormat::kMono12:
      wanted = {V4L2_PIX_FMT_Y12};
      break;
    case PixelFormat::kMono16:
      wanted = {V4L2_PIX_FMT_Y16};
      break;
  }
  std::uint32_t chosen = 0;
  for (std::uint32_t w : wanted) {
    for (std::uint32_t o : offered) {
      if (o == w && chosen == 0) chosen = w;
    }
  }
  if (chosen == 0) {
    std::string list;
    for (std::uint32_t o : offered) list += (list.empty() ? "" : ", ") + fourcc_name(o);
    throw DeviceError(ErrorKind::kConfig, device_name_,
                      std::string(to_string(config_.pixel_format)) +
                          " needs a GREY/YUYV (Mono8), Y12 or Y16 format; the device offers: " +
                          (list.empty() ? "nothing" : list));
  }
  v4l2_format fmt{};
  fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (xioctl(fd_, VIDIOC_G_FMT, &fmt) != 0) sys_fail("VIDIOC_G_FMT");
  fmt.fmt.pix.pixelformat = chosen;
  fmt.fmt.pix.field = V4L2_FIELD_NONE;
  if (!config_.roi.full_sensor()) {
    fmt.fmt.pix.width = static_cast<std::uint32_t>(config_.roi.width);
    fmt.fmt.pix.height = static_cast<std::uint32_t>(config_.roi.height);
  }
  if (xioctl(fd_, VIDIOC_S_FMT, &fmt) != 0) sys_fail("setting the format (VIDIOC_S_FMT)");
  if (fmt.fmt.pix.pixelformat != chosen ||
      (!config_.roi.full_sensor() &&
       (static_cast<int>(fmt.fmt.pix.width) != config_.roi.width ||
        static_cast<int>(fmt.fmt.pix.height) != config_.roi.height))) {
    throw DeviceError(ErrorKind::kConfig, device_name_,
                      "device chose " + fourcc_name(fmt.fmt.pix.pixelformat) + " " +
                          std::to_string(fmt.fmt.pix.width) + "x" +
                          std::to_string(fmt.fmt.pix.height) + " instead of the requested " +
                          fourcc_name(chosen) + " " + std::to_string(config_.roi.width) + "x" +
                          std::to_string(config_.roi.height) +
                          " (v4l2-ctl --list-formats-ext lists its sizes)");
  }
  fourcc_ = fmt.fmt.pix.pixelformat;
  width_ = static_cast<int>(fmt.fmt.pix.width);
  height_ = static_cast<int>(fmt.fmt.pix.height);
  bytes_per_line_ = static_cast<int>(fmt.fmt.pix.bytesperline);

  if (config_.exposure_us) {
    set_control(V4L2_CID_EXPOSURE_AUTO, V4L2_EXPOSURE_MANUAL, "manual exposure");
    // V4L2_CID_EXPOSURE_ABSOLUTE counts 100 us units.
    const auto units = static_cast<std::int32_t>(*config_.exposure_us / 100.0 + 0.5);
    set_control(V4L2_CID_EXPOSURE_ABSOLUTE, std::max(units, 1), "exposure");
  }
  if (config_.gain_db) {
    // V4L2_CID_GAIN has no unit; drivers take their own scale (documented in docs/drivers.md).
    set_control(V4L2_CID_GAIN, static_cast<std::int32_t>(*config_.gain_db), "gain");
  }
}

void V4l2Camera::set_control(std::uint32_t id, std::int32_t value, const std::string& what) {
  v4l2_control control{};
  control.id = id;
  control.value = value;
  if (xioctl(fd_, VIDIOC_S_CTRL, &control) != 0) {
    const int err = errno;
    if (is_gone(err)) lost("setting " + what + " failed");
    throw DeviceError(err == EINVAL ? ErrorKind::kUnsupported : ErrorKind::kConfig, device_name_,
                      "setting " + what + " to " + std::to_string(value) +
                          " failed: " + std::strerror(err) +
                          " (v4l2-ctl --list-ctrls shows the device's controls and ranges)");
  }
}

void V4l2Camera::start() {
  if (started_) return;
  if (!configured_)
    throw DeviceError(ErrorKind::kConfig, device_name_, "start() before configure()");
  v4l2_requestbuffers request{};
  request.count = static_cast<std::uint32_t>(options_.buffers);
  request.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  request.memory = V4L2_MEMORY_MMAP;
  if (xioctl(fd_, VIDIOC_REQBUFS, &request) != 0) sys_fail("requesting buffers (VIDIOC_REQBUFS)");
  if (request.count < 2) {
    throw DeviceError(ErrorKind::kIo, device_name_, "the driver granted fewer than 2 buffers");
  }
  for (std::uint32_t i = 0; i < request.count; ++i) {
    v4l2_buffer buf{};
    buf.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    buf.memory = V4L2_MEMORY_MMAP;
    buf.index = i;
    if (xioctl(fd_, VIDIOC_QUERYBUF, &buf) != 0) sys_fail("VIDIOC_QUERYBUF");
    void* address =
        mmap(nullptr, buf.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd_, buf.m.offset);
    if (address == MAP_FAILED) sys_fail("mapping a buffer");
    mappings_.push_back({address, buf.length});
    if (xioctl(fd_, VIDIOC_QBUF, &buf) != 0) sys_fail("VIDIOC_QBUF");
  }
  int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (xioctl(fd_, VIDIOC_STREAMON, &type) != 0) sys_fail("VIDIOC_STREAMON");
  started_ = true;
}

void V4l2Camera::stop() {
  if (!started_) return;
  started_ = false;
  int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  xioctl(fd_, VIDIOC_STREAMOFF, &type);
  unmap_buffers();
  v4l2_requestbuffers request{};
  request.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  request.memory = V4L2_MEMORY_MMAP;
  xioctl(fd_, VIDIOC_REQBUFS, &request);  // count 0 frees the kernel's buffers.
}

Frame V4l2Camera::grab(std::chrono::milliseconds timeout) {
  if (!started_) throw DeviceError(ErrorKind::kConfig, device_name_, "grab() while not started");
  if (disconnected_) lost("device disconnected");
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (true) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    pollfd pfd{fd_, POLLIN, 0};
    const int ready = poll(&pfd, 1, static_cast<int>(std::max<std::int64_t>(left.count(), 0)));
    if (ready < 0 && errno == EINTR) continue;
    if (ready < 0) sys_fail("poll");
    if (ready == 0) {
      ++statistics_.timeouts;
      throw DeviceError(ErrorKind::kTimeout, device_name_,
                        "no frame within " + std::to_string(timeout.count()) + " ms");
    }
    if ((pfd.revents & (POLLERR | POLLHUP)) != 0 && (pfd.revents & POLLIN) == 0) {
      lost("the device reported an error (unplugged?)");
    }
    v4l2_buffer buf{};
    buf.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    buf.memory = V4L2_MEMORY_MMAP;
    if (xioctl(fd_, VIDIOC_DQBUF, &buf) != 0) {
      if (errno == EAGAIN) continue;
      sys_fail("VIDIOC_DQBUF");
    }
    // Back to the driver on every way out of this iteration.
    struct Requeue {
      int fd;
      v4l2_buffer* buf;
      ~Requeue() { xioctl(fd, VIDIOC_QBUF, buf); }
    } requeue{fd_, &buf};

    // Sequence gaps are frames the driver dropped for want of a free buffer.
    std::uint64_t sequence = buf.sequence;
    if (last_sequence_) {
      if (buf.sequence < *last_sequence_) sequence_epoch_ += 1ULL << 32;
      if (buf.sequence > *last_sequence_ + 1)
        statistics_.underruns += buf.sequence - *last_sequence_ - 1;
    }
    last_sequence_ = buf.sequence;
    sequence += sequence_epoch_;

    const std::int64_t stamp_ns = static_cast<std::int64_t>(buf.timestamp.tv_sec) * 1'000'000'000 +
                                  static_cast<std::int64_t>(buf.timestamp.tv_usec) * 1000;
    const bool monotonic =
        (buf.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
    const std::int64_t host_ns = monotonic && stamp_ns != 0 ? stamp_ns : monotonic_ns();
    if (trigger_after_ns_ && host_ns < *trigger_after_ns_) continue;  // Exposed before trigger.

    if ((buf.flags & V4L2_BUF_FLAG_ERROR) != 0) {
      ++statistics_.failed;
      throw DeviceError(ErrorKind::kDroppedFrame, device_name_,
                        "the driver flagged frame " + std::to_string(sequence) + " as corrupt");
    }
    if (buf.index >= mappings_.size()) {
      throw DeviceError(ErrorKind::kIo, device_name_, "driver returned an unknown buffer index");
    }
    Frame frame;
    try {
      frame.image = convert_to_gray(fourcc_, mappings_[buf.index].address, buf.bytesused, width_,
                                    height_, bytes_per_line_);
    } catch (const DeviceError& e) {
      ++statistics_.failed;
      throw DeviceError(e.kind(), device_name_, e.what());
    }
    frame.pixel_format = pixel_format_of(fourcc_);
    frame.frame_id = sequence;
    frame.host_timestamp_ns = host_ns;
    frame.camera_timestamp_ns = monotonic ? stamp_ns : 0;
    ++statistics_.completed;
    trigger_after_ns_.reset();
    return frame;
  }
}

int V4l2Camera::drain() {
  if (!started_) return 0;
  int count = 0;
  while (true) {
    v4l2_buffer buf{};
    buf.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    buf.memory = V4L2_MEMORY_MMAP;
    if (xioctl(fd_, VIDIOC_DQBUF, &buf) != 0) break;
    xioctl(fd_, VIDIOC_QBUF, &buf);
    ++count;
  }
  return count;
}

void V4l2Camera::software_trigger() {
  if (config_.trigger != TriggerMode::kSoftware) {
    throw DeviceError(
        ErrorKind::kConfig, device_name_,
        "software_trigger() while the trigger mode is " + std::string(to_string(config_.trigger)));
  }
  trigger_after_ns_ = monotonic_ns();
}

void V4l2Camera::set_disconnect_callback(DisconnectCallback callback) {
  callback_ = std::move(callback);
}

void V4l2Camera::reconnect(std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  const bool restart = started_;
  try {
    stop();
  } catch (...) {
  }
  close_device();
  auto backoff = options_.reconnect_backoff_min;
  std::string last_error;
  while (true) {
    try {
      open_device();
      if (configured_) apply_config();
      if (restart) start();
      ++statistics_.reconnects;
      return;
    } catch (const DeviceError& e) {
      last_error = e.what();
      close_device();
    }
    const auto now = std::chrono::steady_clock::now();
    if (now >= deadline) break;
    std::this_thread::sleep_for(
        std::min<std::chrono::steady_clock::duration>(backoff, deadline - now));
    backoff = std::min(backoff * 2, options_.reconnect_backoff_max);
  }
  disconnected_ = true;
  throw DeviceError(ErrorKind::kDisconnected, device_name_,
                    "still unreachable after " + std::to_string(timeout.count()) +
                        " ms of reconnect attempts; last error: " + last_error);
}

}  // namespace station::drivers::v4l2
