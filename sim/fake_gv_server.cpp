// FakeGvServer: ArvGvFakeCamera with a fill-pattern callback that exposes the rendered view.
#include "sim/fake_gv_server.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <arv.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <utility>

#include "sim/error.h"
#include "sim/seed.h"
#include "sim/sensor.h"
#include "sim/sim_laser.h"

namespace station::sim {
namespace {

constexpr std::uint16_t kGvcpPort = 3956;
// GigE Vision bootstrap register SCPS0 (stream channel 0 packet size); Aravis keeps its name in a
// private header.
constexpr std::uint32_t kStreamChannelPacketSize = 0x0d04;
constexpr std::uint32_t kCurrentIpAddress = 0x0024;      // Bootstrap: the discovery ack's IP.
constexpr std::uint32_t kGvcpCapability = 0x0934;        // Bootstrap: GVCP capabilities.
constexpr std::uint32_t kCapabilityPacketResend = 1u << 2;
constexpr std::size_t kServedHistory = 512;
constexpr std::size_t kSerialCapacity = 16;  // Bytes of the bootstrap serial number field.

// The registers a client may write, restored by reset_settings().
constexpr std::uint32_t kClientRegisters[] = {
    ARV_FAKE_CAMERA_REGISTER_WIDTH,
    ARV_FAKE_CAMERA_REGISTER_HEIGHT,
    ARV_FAKE_CAMERA_REGISTER_X_OFFSET,
    ARV_FAKE_CAMERA_REGISTER_Y_OFFSET,
    ARV_FAKE_CAMERA_REGISTER_BINNING_HORIZONTAL,
    ARV_FAKE_CAMERA_REGISTER_BINNING_VERTICAL,
    ARV_FAKE_CAMERA_REGISTER_PIXEL_FORMAT,
    ARV_FAKE_CAMERA_REGISTER_ACQUISITION_MODE,
    ARV_FAKE_CAMERA_REGISTER_ACQUISITION_FRAME_PERIOD_US,
    ARV_FAKE_CAMERA_REGISTER_TRIGGER_MODE,
    ARV_FAKE_CAMERA_REGISTER_TRIGGER_SOURCE,
    ARV_FAKE_CAMERA_REGISTER_TRIGGER_ACTIVATION,
    ARV_FAKE_CAMERA_REGISTER_EXPOSURE_TIME_US,
    ARV_FAKE_CAMERA_REGISTER_GAIN_RAW,
    ARV_FAKE_CAMERA_REGISTER_GAIN_MODE,
    kStreamChannelPacketSize,
};

sockaddr_in gvcp_address(const std::string& address) {
  sockaddr_in sa{};
  sa.sin_family = AF_INET;
  sa.sin_port = htons(kGvcpPort);
  if (inet_pton(AF_INET, address.c_str(), &sa.sin_addr) != 1) {
    throw SimError("fake camera address '" + address +
                   "' is not an IPv4 address (give one of this host's, e.g. 127.0.0.1)");
  }
  return sa;
}

ArvFakeCamera* fake_of(ArvGvFakeCamera* camera) {
  return arv_gv_fake_camera_get_fake_camera(camera);
}

}  // namespace

bool gvcp_port_bound(const std::string& address) {
  const sockaddr_in sa = gvcp_address(address);
  const int fd = ::socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  if (fd < 0) throw SimError(std::string("socket(): ") + std::strerror(errno));
  const int rc = ::bind(fd, reinterpret_cast<const sockaddr*>(&sa), sizeof sa);
  const int error = errno;
  ::close(fd);
  if (rc == 0) return false;
  if (error == EADDRINUSE) return true;
  if (error == EADDRNOTAVAIL) {
    throw SimError("fake camera address " + address +
                   " is not an address of this host (in a private network namespace: "
                   "ip addr add " +
                   address + "/8 dev lo)");
  }
  throw SimError("cannot check UDP port 3956 on " + address + ": " + std::strerror(error));
}

void FakeGvServer::GObjectUnref::operator()(ArvGvFakeCamera* camera) const {
  // Finalizing stops the camera's thread (joined) and closes its sockets.
  if (camera != nullptr) g_object_unref(camera);
}

FakeGvServer::FakeGvServer(FakeGvServerConfig config, std::shared_ptr<const RenderedScene> view)
    : config_(std::move(config)), view_(std::move(view)), noise_scale_(config_.noise_scale) {
  if (config_.serial.empty() || config_.serial.size() >= kSerialCapacity) {
    throw SimError("fake camera serial '" + config_.serial + "': give 1 to " +
                   std::to_string(kSerialCapacity - 1) + " characters");
  }
  if (!(config_.trigger_tick_hz >= 1.0 && config_.trigger_tick_hz <= 1000.0)) {
    throw SimError("fake camera trigger tick " + std::to_string(config_.trigger_tick_hz) +
                   " Hz: give 1 to 1000 Hz");
  }
  if (!(config_.gvsp_lost_ratio >= 0.0 && config_.gvsp_lost_ratio <= 1.0)) {
    throw SimError("fake camera GVSP loss ratio must be in [0, 1]");
  }
  gvcp_address(config_.address);  // Validates the form now, not at start().
  if (relayed()) {
    gvcp_address(config_.camera_address);
    if (config_.camera_address == config_.address) {
      throw SimError("fake camera " + config_.serial + ": camera_address " +
                     config_.camera_address +
                     " must differ from address (the relay answers there; give another address "
                     "of this host, e.g. 127.0.1.1)");
    }
  }
  if (!view_) view_ = render_view(config_.scene, config_.camera);
  radiance_off_ = view_->ambient;
  radiance_on_ = view_->laser.empty() ? view_->ambient : cv::Mat(view_->ambient + view_->laser);
  // The first exposure in a process costs ten times the next (OpenCV's lazy set-up): paid here
  // rather than inside the first frame a client waits for.
  expose_radiance(radiance_off_, view_->sensor, 0, config_.noise_scale);
}

FakeGvServer::~FakeGvServer() { stop(); }

void FakeGvServer::start() {
  if (camera_) return;
  // ArvGvFakeCamera reports itself running even when its GVCP socket could not be bound, so the
  // addresses are checked here, where the error can still name the cause.
  const std::string& camera_address = relayed() ? config_.camera_address : config_.address;
  for (const std::string* address : {&std::as_const(config_.address), &camera_address}) {
    if (gvcp_port_bound(*address)) {
      throw SimError("UDP port 3956 on " + *address +
                     " is taken: another GigE Vision camera or program listens there (stop it, "
                     "or give this fake camera another address)");
    }
  }
  ArvGvFakeCamera* camera =
      arv_gv_fake_camera_new_full(camera_address.c_str(), config_.serial.c_str(), nullptr);
  camera_.reset(camera);
  if (camera == nullptr || !arv_gv_fake_camera_is_running(camera) ||
      !gvcp_port_bound(camera_address)) {
    camera_.reset();
    throw SimError("the fake camera " + config_.serial + " could not listen on " + camera_address +
                   ":3956 (is the address on an interface that is up?)");
  }
  ArvFakeCamera* fake = fake_of(camera);
  // A sensor of the rig camera's size, showing the whole of it at the rig's exposure.
  const cv::Size size = sensor_size();
  arv_fake_camera_write_register(fake, ARV_FAKE_CAMERA_REGISTER_SENSOR_WIDTH, size.width);
  arv_fake_camera_write_register(fake, ARV_FAKE_CAMERA_REGISTER_SENSOR_HEIGHT, size.height);
  arv_fake_camera_write_register(fake, ARV_FAKE_CAMERA_REGISTER_WIDTH, size.width);
  arv_fake_camera_write_register(fake, ARV_FAKE_CAMERA_REGISTER_HEIGHT, size.height);
  arv_fake_camera_write_register(fake, ARV_FAKE_CAMERA_REGISTER_EXPOSURE_TIME_US,
                                 static_cast<guint32>(std::lround(view_->sensor.exposure_us)));
  arv_fake_camera_set_trigger_frequency(fake, config_.trigger_tick_hz);
  arv_fake_camera_set_fill_pattern(fake, &FakeGvServer::fill_pattern, this);
  if (relayed()) {
    // The camera answers discovery broadcasts itself: with the public address in its current-IP
    // register, a client that finds it by serial talks to the relay (Aravis takes the device's
    // address from the ack's payload, not from its source).
    const sockaddr_in public_address = gvcp_address(config_.address);
    arv_fake_camera_write_memory(fake, kCurrentIpAddress, 4, &public_address.sin_addr.s_addr);
    guint32 capability = 0;
    arv_fake_camera_read_register(fake, kGvcpCapability, &capability);
    capability = config_.packet_resend ? capability | kCapabilityPacketResend
                                       : capability & ~kCapabilityPacketResend;
    arv_fake_camera_write_register(fake, kGvcpCapability, capability);
    g_object_set(camera, "gvsp-lost-ratio", 0.0, nullptr);
    GvRelayConfig relay;
    relay.public_address = config_.address;
    relay.camera_address = config_.camera_address;
    relay.lost_ratio = config_.gvsp_lost_ratio;
    relay.loss_seed = derive_seed(config_.scene.seed, "gvsp-loss/" + config_.serial);
    relay.answer_resend = config_.packet_resend;
    try {
      relay_ = std::make_unique<GvRelay>(relay);
    } catch (...) {
      camera_.reset();
      throw;
    }
  } else {
    g_object_set(camera, "gvsp-lost-ratio", config_.gvsp_lost_ratio, nullptr);
  }
  power_on_registers_.clear();
  for (const std::uint32_t address : kClientRegisters) {
    guint32 value = 0;
    arv_fake_camera_read_register(fake, address, &value);
    power_on_registers_.emplace_back(address, value);
  }
}

void FakeGvServer::stop() {
  relay_.reset();  // First: from now on the control port answers "port unreachable".
  camera_.reset();
}

void FakeGvServer::reset_settings() {
  if (!camera_) return;
  ArvFakeCamera* fake = fake_of(camera_.get());
  for (const auto& [address, value] : power_on_registers_) {
    arv_fake_camera_write_register(fake, address, value);
  }
  set_gvsp_lost_ratio(config_.gvsp_lost_ratio);
}

FakeGvSettings FakeGvServer::settings() const {
  FakeGvSettings settings;
  if (!camera_) return settings;
  ArvFakeCamera* fake = fake_of(camera_.get());
  guint32 x = 0, y = 0, w = 0, h = 0, trigger = 0;
  arv_fake_camera_read_register(fake, ARV_FAKE_CAMERA_REGISTER_X_OFFSET, &x);
  arv_fake_camera_read_register(fake, ARV_FAKE_CAMERA_REGISTER_Y_OFFSET, &y);
  arv_fake_camera_read_register(fake, ARV_FAKE_CAMERA_REGISTER_WIDTH, &w);
  arv_fake_camera_read_register(fake, ARV_FAKE_CAMERA_REGISTER_HEIGHT, &h);
  arv_fake_camera_read_register(fake, ARV_FAKE_CAMERA_REGISTER_PIXEL_FORMAT,
                                &settings.pixel_format);
  arv_fake_camera_read_register(fake, ARV_FAKE_CAMERA_REGISTER_EXPOSURE_TIME_US,
                                &settings.exposure_us);
  arv_fake_camera_read_register(fake, ARV_FAKE_CAMERA_REGISTER_GAIN_RAW, &settings.gain_raw);
  arv_fake_camera_read_register(fake, ARV_FAKE_CAMERA_REGISTER_TRIGGER_MODE, &trigger);
  settings.roi =
      cv::Rect(static_cast<int>(x), static_cast<int>(y), static_cast<int>(w), static_cast<int>(h));
  settings.trigger_on = trigger != 0;
  return settings;
}

void FakeGvServer::set_gvsp_lost_ratio(double ratio) {
  if (!(ratio >= 0.0 && ratio <= 1.0)) throw SimError("GVSP loss ratio must be in [0, 1]");
  if (relay_) {
    relay_->set_lost_ratio(ratio);
  } else if (camera_) {
    g_object_set(camera_.get(), "gvsp-lost-ratio", ratio, nullptr);
  }
}

GvRelayStatistics FakeGvServer::relay_statistics() const {
  return relay_ ? relay_->statistics() : GvRelayStatistics{};
}

drivers::LaserState FakeGvServer::laser_state() const {
  return config_.laser_state_file.empty() ? laser_state_.load()
                                          : read_laser_state_file(config_.laser_state_file);
}

std::optional<ServedFrame> FakeGvServer::served_frame(std::uint64_t frame_id) const {
  if (frame_id == 0) return std::nullopt;
  const std::uint64_t wire_id = (frame_id - 1) % 0xffff + 1;
  std::lock_guard lock(served_mutex_);
  for (auto it = served_.rbegin(); it != served_.rend(); ++it) {
    if (it->gv_frame_id == wire_id) return *it;
  }
  return std::nullopt;
}

void FakeGvServer::fill_pattern(ArvBuffer* buffer, void* self, std::uint32_t exposure_us,
                                std::uint32_t gain_raw, std::uint32_t pixel_format) {
  static_cast<FakeGvServer*>(self)->fill(buffer, exposure_us, gain_raw, pixel_format);
}

void FakeGvServer::fill(ArvBuffer* buffer, std::uint32_t exposure_us, std::uint32_t gain_raw,
                        std::uint32_t pixel_format) noexcept {
  // Runs on the fake camera's thread, between its trigger check and the GVSP packets, for every
  // frame it sends.
  try {
    const int bytes = pixel_format == ARV_PIXEL_FORMAT_MONO_8    ? 1
                      : pixel_format == ARV_PIXEL_FORMAT_MONO_16 ? 2
                                                                 : 0;
    const cv::Rect roi(arv_buffer_get_image_x(buffer), arv_buffer_get_image_y(buffer),
                       arv_buffer_get_image_width(buffer), arv_buffer_get_image_height(buffer));
    size_t size = 0;
    // The buffer owns its memory (ArvGvFakeCamera allocates it); only the getter is const.
    auto* data = static_cast<std::uint8_t*>(const_cast<void*>(arv_buffer_get_data(buffer, &size)));
    if (data == nullptr || roi.width <= 0 || roi.height <= 0) return;
    const std::size_t payload = static_cast<std::size_t>(roi.area()) * (bytes > 0 ? bytes : 1);
    if (bytes == 0 || (roi & cv::Rect(cv::Point(), sensor_size())) != roi) {
      if (bytes == 0 && !reported_bad_format_.exchange(true)) {
        std::fprintf(stderr,
                     "<4>fake camera %s: pixel format 0x%08x is not served (use Mono8 or "
                     "Mono16); sending black frames\n",
                     config_.serial.c_str(), pixel_format);
      }
      std::memset(data, 0, payload);
      return;
    }
    ServedFrame served;
    served.gv_frame_id = arv_buffer_get_frame_id(buffer);
    served.n = frames_served_.fetch_add(1) + 1;
    served.seed = frame_seed(config_.scene.seed, config_.camera, served.n);
    served.noise_scale = noise_scale_.load();
    served.laser = laser_state();
    served.roi = roi;
    served.exposure_us = exposure_us;
    served.gain_raw = gain_raw;
    served.pixel_format = pixel_format;

    SensorModel sensor = view_->sensor;
    const int bits = bytes * 8;
    sensor.read_noise_dn = view_->sensor.read_noise_dn * ((1 << bits) - 1) /
                           static_cast<double>(view_->sensor.max_dn());
    sensor.bit_depth = bits;
    sensor.exposure_us = exposure_us;
    sensor.gain = view_->sensor.gain * std::pow(10.0, gain_raw / 20.0);
    const cv::Mat& radiance =
        served.laser == drivers::LaserState::kOn ? radiance_on_ : radiance_off_;
    const cv::Mat image = expose_radiance(radiance(roi), sensor, served.seed, served.noise_scale);
    const std::size_t row_bytes = static_cast<std::size_t>(roi.width) * bytes;
    for (int y = 0; y < image.rows; ++y) std::memcpy(data + y * row_bytes, image.ptr(y), row_bytes);

    std::lock_guard lock(served_mutex_);
    served_.push_back(served);
    if (served_.size() > kServedHistory) served_.pop_front();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "<3>fake camera %s: frame not rendered: %s\n", config_.serial.c_str(),
                 e.what());
  }
}

}  // namespace station::sim
