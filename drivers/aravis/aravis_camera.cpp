// AravisCamera: open, configure, stream buffers, statistics (connection supervision is in
// aravis_connection.cpp).
#include "drivers/aravis/aravis_camera.h"

#include <arv.h>
#include <time.h>
#include <atomic>
#include <chrono>
#include <functional>
#include <thread>

#include <algorithm>
#include <cstring>
#include <stdexcept>
#include <vector>

#include "drivers/aravis/aravis_error.h"
#include "drivers/aravis/gobject_ptr.h"
#include "drivers/aravis/gvcp_probe.h"
#include "drivers/backend_options.h"

namespace station::drivers::aravis {
namespace {

std::int64_t clock_ns(clockid_t clock) {
  timespec ts{};
  clock_gettime(clock, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

ArvPixelFormat to_arv(PixelFormat format) {
  switch (format) {
    case PixelFormat::kMono8:
      return ARV_PIXEL_FORMAT_MONO_8;
    case PixelFormat::kMono12:
      return ARV_PIXEL_FORMAT_MONO_12;
    case PixelFormat::kMono16:
      return ARV_PIXEL_FORMAT_MONO_16;
  }
  return ARV_PIXEL_FORMAT_MONO_8;
}

const char* status_name(ArvBufferStatus status) {
  switch (status) {
    case ARV_BUFFER_STATUS_SUCCESS:
      return "complete";
    case ARV_BUFFER_STATUS_CLEARED:
      return "cleared";
    case ARV_BUFFER_STATUS_TIMEOUT:
      return "timed out before all packets arrived";
    case ARV_BUFFER_STATUS_MISSING_PACKETS:
      return "packets missing after resends";
    case ARV_BUFFER_STATUS_WRONG_PACKET_ID:
      return "packet with a wrong id";
    case ARV_BUFFER_STATUS_SIZE_MISMATCH:
      return "image larger than the buffer";
    case ARV_BUFFER_STATUS_FILLING:
      return "still filling";
    case ARV_BUFFER_STATUS_ABORTED:
      return "aborted";
    default:
      return "unknown status";
  }
}

// "id (address), ..." of every camera Aravis discovers now, for "not found" messages.
std::string visible_cameras() {
  arv_update_device_list();
  std::string seen;
  for (unsigned i = 0; i < arv_get_n_devices(); ++i) {
    const char* device_id = arv_get_device_id(i);
    const char* address = arv_get_device_address(i);
    seen += std::string(seen.empty() ? "" : ", ") + (device_id ? device_id : "?") + " (" +
            (address ? address : "?") + ")";
  }
  return seen;
}

// Aravis's device list holds serials and addresses; ids may be any of them.
std::string resolve_device_id(const std::string& id, std::string* seen) {
  if (g_hostname_is_ip_address(id.c_str())) return id;
  arv_update_device_list();
  const unsigned n = arv_get_n_devices();
  for (unsigned i = 0; i < n; ++i) {
    const char* device_id = arv_get_device_id(i);
    const char* serial = arv_get_device_serial_nbr(i);
    const char* address = arv_get_device_address(i);
    const char* physical = arv_get_device_physical_id(i);
    if (seen != nullptr) {
      *seen += std::string(seen->empty() ? "" : ", ") + (device_id ? device_id : "?") + " (" +
               (address ? address : "?") + ")";
    }
    for (const char* candidate : {device_id, serial, address, physical}) {
      if (candidate != nullptr && id == candidate) return device_id;
    }
  }
  return id;
}

}  // namespace

AravisOptions parse_options(const BackendOptions& options) {
  const OptionReader r("aravis", options,
                       {"buffers", "packet_size", "packet_delay_ns", "packet_socket",
                        "socket_buffer", "packet_resend", "packet_timeout_ms", "frame_retention_ms",
                        "watchdog_ms", "reconnect_backoff_min_ms", "reconnect_backoff_max_ms"});
  // The reader checks the ranges, so the narrowing casts below cannot overflow.
  const auto whole = [&r](const char* key, std::int64_t min, std::int64_t max,
                          std::string_view word = {}) -> std::optional<int> {
    const auto v = r.integer(key, min, max, word);
    return v ? std::optional<int>(static_cast<int>(*v)) : std::nullopt;
  };
  AravisOptions o;
  if (const auto v = whole("buffers", 2, 256)) o.buffers = *v;
  if (r.is("packet_size", "auto")) o.packet_size = 0;
  if (const auto v = whole("packet_size", 576, 65000, "auto")) o.packet_size = *v;
  if (const auto v = r.integer("packet_delay_ns", 0, 1'000'000'000)) o.packet_delay_ns = *v;
  if (const auto v = r.flag("packet_socket", "auto")) {
    o.packet_socket = *v ? PacketSocket::kOn : PacketSocket::kOff;
  }
  if (const auto v = whole("socket_buffer", 65536, 1 << 30, "auto")) o.socket_buffer_bytes = *v;
  if (const auto v = r.flag("packet_resend")) o.packet_resend = *v;
  if (const auto v = whole("packet_timeout_ms", 1, 10000)) o.packet_timeout_ms = *v;
  if (const auto v = whole("frame_retention_ms", 1, 60000)) o.frame_retention_ms = *v;
  if (const auto v = whole("watchdog_ms", 0, 60000)) {
    o.watchdog_period = std::chrono::milliseconds(*v);
  }
  if (const auto v = whole("reconnect_backoff_min_ms", 1, 60000)) {
    o.reconnect_backoff_min = std::chrono::milliseconds(*v);
  }
  if (const auto v = whole("reconnect_backoff_max_ms", 1, 600000)) {
    o.reconnect_backoff_max = std::chrono::milliseconds(*v);
  }
  return o;
}

AravisCamera::AravisCamera(const std::string& id, const AravisOptions& options)
    : id_(id), device_name_("aravis:" + id), options_(options) {
  open_device();
}

AravisCamera::~AravisCamera() {
  stop_watchdog();
  try {
    if (started_ && !disconnected_) stop();
  } catch (...) {
    // The camera stops streaming by itself once our heartbeat stops.
  }
  destroy_stream();
  close_device();
}

void AravisCamera::fail(const void* gerror, const std::string& action) {
  throw to_device_error(static_cast<const GError*>(gerror), device_name_, action);
}

void AravisCamera::open_device() {
  std::string seen;
  const std::string resolved = resolve_device_id(id_, &seen);
  GErrorPtr error;
  camera_ = arv_camera_new(resolved.c_str(), error.out_param());
  if (camera_ == nullptr) {
    DeviceError mapped = to_device_error(error.get(), device_name_, "opening the camera");
    if (mapped.kind() == ErrorKind::kNotFound || mapped.kind() == ErrorKind::kDisconnected) {
      if (seen.empty()) seen = visible_cameras();
      throw DeviceError(ErrorKind::kNotFound, device_name_,
                        "no camera with IP address, serial or id '" + id_ +
                            "' answers; cameras seen: " + (seen.empty() ? "none" : seen) +
                            ". Check power, cable and that the camera's IP is in this host's "
                            "subnet (arv-tool-0.8 lists them)");
    }
    throw mapped;
  }
  // Refuse out-of-range values instead of letting the camera clamp them silently.
  arv_camera_set_range_check_policy(camera_, ARV_RANGE_CHECK_POLICY_ENABLE);
  is_gv_ = arv_camera_is_gv_device(camera_);

  info_ = {};
  info_.backend = "aravis";
  info_.id = id_;
  auto text = [&](const char* (*get)(ArvCamera*, GError**)) {
    GErrorPtr e;
    const char* value = get(camera_, e.out_param());
    return std::string(value != nullptr ? value : "");
  };
  info_.vendor = text(arv_camera_get_vendor_name);
  info_.model = text(arv_camera_get_model_name);
  info_.serial = text(arv_camera_get_device_serial_number);
  if (is_gv_) {
    ArvDevice* device = arv_camera_get_device(camera_);
    GSocketAddress* address = arv_gv_device_get_device_address(ARV_GV_DEVICE(device));
    if (address != nullptr) {
      GInetAddress* inet = g_inet_socket_address_get_address(G_INET_SOCKET_ADDRESS(address));
      gchar* s = g_inet_address_to_string(inet);
      info_.address = s;
      g_free(s);
    }
    if (options_.packet_socket == PacketSocket::kOff ||
        (options_.packet_socket == PacketSocket::kAuto && info_.address.rfind("127.", 0) == 0)) {
      arv_camera_gv_set_stream_options(camera_, ARV_GV_STREAM_OPTION_PACKET_SOCKET_DISABLED);
    }
  } else {
    info_.address = resolved;
  }
  disconnected_.store(false);
  control_lost_seen_.store(false);
  control_lost_handler_ = g_signal_connect(arv_camera_get_device(camera_), "control-lost",
                                           G_CALLBACK(&AravisCamera::on_control_lost), this);
  last_raw_id_.reset();
  start_watchdog();
}

namespace {

// Drops a reference from a thread of its own, 200 ms from now: long after a control-lost emission
// in progress has ended (its handlers set two flags and call the disconnect callback). `after`
// runs once it is dropped.
void unref_later(ArvCamera* camera, std::function<void()> after = {}) {
  std::thread([camera, after = std::move(after)] {
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    g_object_unref(camera);
    if (after) after();
  }).detach();
}

}  // namespace

void AravisCamera::close_device() {
  stop_watchdog();
  if (camera_ == nullptr) return;
  if (control_lost_handler_ != 0) {
    g_signal_handler_disconnect(arv_camera_get_device(camera_), control_lost_handler_);
    control_lost_handler_ = 0;
  }
  if (disconnected_.load() && !control_lost_seen_.load()) {
    // Our watchdog saw the camera go before Aravis's heartbeat thread gave up on it. When that
    // thread does, it emits control-lost holding a reference of its own; were ours dropped
    // meanwhile, the device would be finalised on that thread, which then joins itself (GLib
    // aborts: "Resource deadlock avoided"). So our reference goes to that signal, whose handler
    // releases it from a thread of its own once the emission is over.
    struct Pending {
      ArvCamera* camera;
      std::atomic<bool> released{false};
    };
    auto* pending = new Pending{camera_};  // Freed with the camera; leaked if never emitted.
    g_signal_connect(arv_camera_get_device(camera_), "control-lost",
                     G_CALLBACK(+[](void* /*device*/, void* data) {
                       auto* p = static_cast<Pending*>(data);
                       if (p->released.exchange(true)) return;
                       unref_later(p->camera, [p] { delete p; });
                     }),
                     pending);
    camera_ = nullptr;
    return;
  }
  if (control_lost_seen_.load()) {
    // Aravis's heartbeat thread emitted control-lost, and the emission may not be over: GLib holds
    // a reference to the device for it (the signal's instance value) until after the handlers
    // (ours sets control_lost_seen_ first, then runs the disconnect callback). Were ours the
    // last but that one, the device would be finalised on the heartbeat thread, which then joins
    // itself, as above. So ours is dropped from a thread of its own once that is over.
    unref_later(camera_);
    camera_ = nullptr;
    return;
  }
  g_object_unref(camera_);
  camera_ = nullptr;
}

std::string AravisCamera::transport() const { return is_gv_ ? "GigE Vision" : "USB3 Vision"; }

CameraInfo AravisCamera::info() const { return info_; }

void AravisCamera::configure(const CameraConfig& config) {
  if (started_) {
    throw DeviceError(ErrorKind::kConfig, device_name_,
                      "configure() while streaming: stop the camera first");
  }
  config_ = config;
  configured_ = true;
  apply_config();
}

void AravisCamera::apply_config() {
  GErrorPtr e;
  auto check = [&](const std::string& action) {
    if (e) fail(e.get(), action);
  };
  arv_camera_set_acquisition_mode(camera_, ARV_ACQUISITION_MODE_CONTINUOUS, e.out_param());
  check("setting AcquisitionMode to Continuous");

  // The region is relative to binned pixels: reset binning first for a known state, since the
  // camera keeps settings between clients.
  if (arv_camera_is_binning_available(camera_, nullptr)) {
    arv_camera_set_binning(camera_, 1, 1, e.out_param());
    check("setting binning to 1x1");
  }
  int sensor_w = 0, sensor_h = 0;
  arv_camera_get_sensor_size(camera_, &sensor_w, &sensor_h, e.out_param());
  check("reading the sensor size");
  Roi roi = config_.roi;
  if (roi.full_sensor()) roi = {0, 0, sensor_w, sensor_h};
  if (roi.x < 0 || roi.y < 0 || roi.x + roi.width > sensor_w || roi.y + roi.height > sensor_h) {
    throw DeviceError(ErrorKind::kConfig, device_name_,
                      "ROI " + std::to_string(roi.width) + "x" + std::to_string(roi.height) + "+" +
                          std::to_string(roi.x) + "+" + std::to_string(roi.y) +
                          " does not fit the " + std::to_string(sensor_w) + "x" +
                          std::to_string(sensor_h) + " sensor");
  }
  // Offsets first at 0 so that a larger width fits, then the size, then the offsets.
  arv_camera_set_region(camera_, 0, 0, roi.width, roi.height, e.out_param());
  check("setting the ROI size to " + std::to_string(roi.width) + "x" + std::to_string(roi.height));
  arv_camera_set_region(camera_, roi.x, roi.y, roi.width, roi.height, e.out_param());
  check("setting the ROI offset");
  int x = 0, y = 0, w = 0, h = 0;
  arv_camera_get_region(camera_, &x, &y, &w, &h, e.out_param());
  check("reading back the ROI");
  if (w != roi.width || h != roi.height) {
    throw DeviceError(ErrorKind::kConfig, device_name_,
                      "camera set the ROI to " + std::to_string(w) + "x" + std::to_string(h) +
                          " instead of " + std::to_string(roi.width) + "x" +
                          std::to_string(roi.height) +
                          ": choose sizes that are multiples of the camera's increment");
  }
  frame_size_ = cv::Size(w, h);

  arv_camera_set_pixel_format(camera_, to_arv(config_.pixel_format), e.out_param());
  check("setting PixelFormat to " + std::string(to_string(config_.pixel_format)));

  if (config_.exposure_us) {
    if (arv_camera_is_exposure_auto_available(camera_, nullptr)) {
      arv_camera_set_exposure_time_auto(camera_, ARV_AUTO_OFF, e.out_param());
      check("switching ExposureAuto off");
    }
    arv_camera_set_exposure_time(camera_, *config_.exposure_us, e.out_param());
    check("setting the exposure to " + std::to_string(*config_.exposure_us) + " us");
  }
  if (config_.gain_db) {
    if (arv_camera_is_gain_auto_available(camera_, nullptr)) {
      arv_camera_set_gain_auto(camera_, ARV_AUTO_OFF, e.out_param());
      check("switching GainAuto off");
    }
    // SFNC "Gain" is in dB; cameras with only "GainRaw" take it in their raw unit.
    arv_camera_set_gain(camera_, *config_.gain_db, e.out_param());
    check("setting the gain to " + std::to_string(*config_.gain_db));
  }

  switch (config_.trigger) {
    case TriggerMode::kFreeRun:
      arv_camera_clear_triggers(camera_, e.out_param());
      check("switching the triggers off (free run)");
      break;
    case TriggerMode::kSoftware:
      arv_camera_set_trigger(camera_, "Software", e.out_param());
      check("selecting the software trigger");
      break;
    case TriggerMode::kHardware:
      arv_camera_set_trigger(camera_, config_.trigger_line.c_str(), e.out_param());
      check("selecting hardware trigger input " + config_.trigger_line);
      break;
  }

  if (is_gv_ && options_.packet_size) {
    if (*options_.packet_size == 0) {
      arv_camera_gv_auto_packet_size(camera_, e.out_param());
      check("negotiating the GigE packet size");
    } else {
      arv_camera_gv_set_packet_size(camera_, *options_.packet_size, e.out_param());
      check("setting the GigE packet size to " + std::to_string(*options_.packet_size) +
            " bytes (it must fit the network's MTU)");
    }
  }
  if (is_gv_ && options_.packet_delay_ns) {
    arv_camera_gv_set_packet_delay(camera_, *options_.packet_delay_ns, e.out_param());
    check("setting the GigE inter-packet delay");
  }
}

void AravisCamera::create_stream() {
  GErrorPtr e;
  stream_ = arv_camera_create_stream(camera_, nullptr, nullptr, e.out_param());
  if (stream_ == nullptr) fail(e.get(), "creating the image stream");
  if (ARV_IS_GV_STREAM(stream_)) {
    g_object_set(stream_, "packet-resend",
                 options_.packet_resend ? ARV_GV_STREAM_PACKET_RESEND_ALWAYS
                                        : ARV_GV_STREAM_PACKET_RESEND_NEVER,
                 nullptr);
    if (options_.socket_buffer_bytes) {
      g_object_set(stream_, "socket-buffer", ARV_GV_STREAM_SOCKET_BUFFER_FIXED,
                   "socket-buffer-size", *options_.socket_buffer_bytes, nullptr);
    } else {
      g_object_set(stream_, "socket-buffer", ARV_GV_STREAM_SOCKET_BUFFER_AUTO, nullptr);
    }
    if (options_.packet_timeout_ms) {
      g_object_set(stream_, "packet-timeout",
                   static_cast<guint>(*options_.packet_timeout_ms * 1000), nullptr);
    }
    if (options_.frame_retention_ms) {
      g_object_set(stream_, "frame-retention",
                   static_cast<guint>(*options_.frame_retention_ms * 1000), nullptr);
    }
  }
  const guint payload = arv_camera_get_payload(camera_, e.out_param());
  if (e) fail(e.get(), "reading the payload size");
  for (int i = 0; i < options_.buffers; ++i) {
    arv_stream_push_buffer(stream_, arv_buffer_new_allocate(payload));
  }
}

void AravisCamera::destroy_stream() {
  if (stream_ == nullptr) return;
  CameraStatistics now = statistics();
  g_object_unref(stream_);  // Joins the stream thread and frees the buffers.
  stream_ = nullptr;
  base_ = now;
  timeouts_ = 0;
  failed_local_ = 0;
  // statistics() adds timeouts_ and failed_local_ on top of base_, which now has them.
}

void AravisCamera::start() {
  if (started_) return;
  if (!configured_) {
    throw DeviceError(ErrorKind::kConfig, device_name_, "start() before configure()");
  }
  if (disconnected_) {
    throw DeviceError(ErrorKind::kDisconnected, device_name_,
                      "cannot start: the camera is disconnected; reconnect first");
  }
  create_stream();
  GErrorPtr e;
  arv_camera_start_acquisition(camera_, e.out_param());
  if (e) {
    destroy_stream();
    fail(e.get(), "starting acquisition");
  }
  started_ = true;
}

void AravisCamera::stop() {
  if (!started_) return;
  started_ = false;
  GErrorPtr e;
  if (!disconnected_) arv_camera_stop_acquisition(camera_, e.out_param());
  destroy_stream();
  if (e) fail(e.get(), "stopping acquisition");
}

std::uint64_t AravisCamera::extend_frame_id(std::uint64_t raw) {
  // GigE Vision 1.x block ids are 16 bits and skip 0 when they wrap: make them monotonic.
  if (last_raw_id_ && raw<*last_raw_id_&& * last_raw_id_> 0xF000 && raw < 0x1000) {
    id_epoch_ += 0xFFFF;
  }
  last_raw_id_ = raw;
  return raw + id_epoch_;
}

Frame AravisCamera::grab(std::chrono::milliseconds timeout) {
  if (!started_ || stream_ == nullptr) {
    throw DeviceError(ErrorKind::kConfig, device_name_, "grab() while not started");
  }
  if (disconnected_) {
    throw DeviceError(ErrorKind::kDisconnected, device_name_,
                      "camera disconnected: check its cable, switch port and power");
  }
  ArvBuffer* buffer = arv_stream_timeout_pop_buffer(
      stream_, static_cast<guint64>(std::max<std::int64_t>(timeout.count(), 0)) * 1000);
  if (buffer == nullptr) {
    ++timeouts_;
    if (disconnected_) {
      throw DeviceError(ErrorKind::kDisconnected, device_name_,
                        "camera disconnected: check its cable, switch port and power");
    }
    throw DeviceError(ErrorKind::kTimeout, device_name_,
                      "no frame within " + std::to_string(timeout.count()) +
                          " ms: check that the camera is triggered (trigger mode " +
                          std::string(to_string(config_.trigger)) +
                          ") and that the exposure is shorter than the timeout");
  }
  // Give the buffer back to the pool on every way out.
  struct Requeue {
    ArvStream* stream;
    ArvBuffer* buffer;
    ~Requeue() { arv_stream_push_buffer(stream, buffer); }
  } requeue{stream_, buffer};

  const ArvBufferStatus status = arv_buffer_get_status(buffer);
  const std::uint64_t frame_id = extend_frame_id(arv_buffer_get_frame_id(buffer));
  if (status != ARV_BUFFER_STATUS_SUCCESS) {
    throw DeviceError(ErrorKind::kDroppedFrame, device_name_,
                      "frame " + std::to_string(frame_id) + " incomplete (" + status_name(status) +
                          "): check the network load, enable packet resend, raise the socket "
                          "buffer or the inter-packet delay");
  }
  const int width = arv_buffer_get_image_width(buffer);
  const int height = arv_buffer_get_image_height(buffer);
  const ArvPixelFormat format = arv_buffer_get_image_pixel_format(buffer);
  size_t size = 0;
  const void* data = arv_buffer_get_image_data(buffer, &size);
  PixelFormat pixel_format;
  if (format == ARV_PIXEL_FORMAT_MONO_8) {
    pixel_format = PixelFormat::kMono8;
  } else if (format == ARV_PIXEL_FORMAT_MONO_12) {
    pixel_format = PixelFormat::kMono12;
  } else if (format == ARV_PIXEL_FORMAT_MONO_16) {
    pixel_format = PixelFormat::kMono16;
  } else {
    ++failed_local_;
    throw DeviceError(ErrorKind::kConfig, device_name_,
                      "camera sent pixel format 0x" + std::to_string(format) + " instead of " +
                          std::string(to_string(config_.pixel_format)));
  }
  const size_t needed = static_cast<size_t>(width) * height * bytes_per_pixel(pixel_format);
  if (data == nullptr || size < needed) {
    ++failed_local_;
    throw DeviceError(ErrorKind::kDroppedFrame, device_name_,
                      "frame " + std::to_string(frame_id) + " holds " + std::to_string(size) +
                          " bytes, " + std::to_string(needed) + " expected");
  }
  Frame frame;
  frame.pixel_format = pixel_format;
  frame.frame_id = frame_id;
  frame.image = cv::Mat(height, width, cv_type(pixel_format));
  std::memcpy(frame.image.data, data, needed);
  frame.camera_timestamp_ns = static_cast<std::int64_t>(arv_buffer_get_timestamp(buffer));
  // Aravis stamps the frame with g_get_real_time(); move it onto CLOCK_MONOTONIC, which does not
  // jump when NTP steps the wall clock.
  const std::int64_t system_ns = static_cast<std::int64_t>(arv_buffer_get_system_timestamp(buffer));
  const std::int64_t offset = clock_ns(CLOCK_REALTIME) - clock_ns(CLOCK_MONOTONIC);
  frame.host_timestamp_ns = system_ns != 0 ? system_ns - offset : monotonic_ns();
  return frame;
}

int AravisCamera::drain() {
  if (stream_ == nullptr) return 0;
  int count = 0;
  while (ArvBuffer* buffer = arv_stream_try_pop_buffer(stream_)) {
    arv_stream_push_buffer(stream_, buffer);
    ++count;
  }
  return count;
}

void AravisCamera::software_trigger() {
  if (disconnected_) {
    throw DeviceError(ErrorKind::kDisconnected, device_name_,
                      "camera disconnected: check its cable, switch port and power");
  }
  GErrorPtr e;
  arv_camera_software_trigger(camera_, e.out_param());
  if (e) {
    DeviceError error = to_device_error(e.get(), device_name_, "sending the software trigger");
    if (error.kind() == ErrorKind::kDisconnected) report_disconnect(error.what());
    throw error;
  }
}

CameraStatistics AravisCamera::statistics() const {
  CameraStatistics s = base_;
  s.timeouts += timeouts_;
  s.failed += failed_local_;
  if (stream_ != nullptr) {
    guint64 completed = 0, failures = 0, underruns = 0;
    arv_stream_get_statistics(stream_, &completed, &failures, &underruns);
    s.completed += completed;
    s.failed += failures;
    s.underruns += underruns;
    if (ARV_IS_GV_STREAM(stream_)) {
      guint64 resent = 0, missing = 0;
      arv_gv_stream_get_statistics(ARV_GV_STREAM(stream_), &resent, &missing);
      s.resent_packets += resent;
      s.missing_packets += missing;
      s.resend_requests += arv_stream_get_info_uint64_by_name(stream_, "n_resend_requests");
    }
  }
  return s;
}

}  // namespace station::drivers::aravis
