// FakeGvServer: a fake GigE Vision camera (Aravis's ArvGvFakeCamera) serving rendered frames.
#pragma once

#include <atomic>
#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <opencv2/core.hpp>

#include "drivers/laser.h"
#include "sim/gv_relay.h"
#include "sim/render.h"
#include "sim/sim_camera.h"

// Aravis types, kept out of the header's includes so that users do not need GLib's headers.
typedef struct _ArvGvFakeCamera ArvGvFakeCamera;
typedef struct _ArvBuffer ArvBuffer;

namespace station::sim {

struct FakeGvServerConfig {
  // An IPv4 address of this host; the camera answers GVCP on its UDP port 3956. Two cameras need
  // two addresses (127.0.0.1 and 127.0.0.2 in a private network namespace).
  std::string address = "127.0.0.1";
  std::string serial = "SIMGV-LEFT";  // At most 15 characters (GigE Vision bootstrap field).
  std::string camera = "left";        // Which camera of the rig it is: "left" or "right".
  SimSceneSpec scene;
  double noise_scale = 1.0;  // 0: every frame is the noise-free exposure, byte for byte.
  // The laser's side channel: the file a SimLaser mirrors its state into (sim/sim_laser.h),
  // read at every frame. Empty: the state set with set_laser_state().
  std::string laser_state_file;
  // Where ArvGvFakeCamera itself listens when the server relays (another IPv4 address of this
  // host, e.g. 127.0.1.1; see GvRelay): the relay answers on `address` and honours PACKETRESEND.
  // Empty: ArvGvFakeCamera answers on `address` directly and cannot resend.
  std::string camera_address;
  // Fraction of GVSP packets lost. With a relay it is the relay's loss, which resends make good
  // (deterministic: the PRNG is seeded from scene.seed and the serial); without one it is
  // ArvGvFakeCamera's gvsp-lost-ratio, packets that stay lost.
  double gvsp_lost_ratio = 0.0;
  // With a relay: whether it answers PACKETRESEND (false: a camera that cannot resend).
  bool packet_resend = true;
  // How often the camera looks for a software trigger (ArvFakeCamera's trigger frequency): a
  // trigger waits up to one tick. Aravis's default is 25 Hz; the tick also spins the camera's
  // thread for up to a millisecond, so faster costs CPU.
  double trigger_tick_hz = 100.0;
};

// What the camera did for one frame it sent, looked up by the GigE Vision frame (block) id.
struct ServedFrame {
  std::uint64_t gv_frame_id = 0;  // 16-bit on the wire (GigE Vision 1.x), 1..65535.
  std::uint64_t n = 0;            // The server's n-th frame since construction, from 1.
  std::uint64_t seed = 0;         // frame_seed(scene.seed, camera, n): its noise.
  double noise_scale = 1.0;
  drivers::LaserState laser = drivers::LaserState::kOff;
  cv::Rect roi;
  std::uint32_t exposure_us = 0;
  std::uint32_t gain_raw = 0;      // The fake camera's GainRaw, taken as dB.
  std::uint32_t pixel_format = 0;  // PFNC code: Mono8 0x01080001, Mono16 0x01100007.
};

// The settings a client has written, as the camera holds them.
struct FakeGvSettings {
  cv::Rect roi;
  std::uint32_t pixel_format = 0;
  std::uint32_t exposure_us = 0;
  std::uint32_t gain_raw = 0;
  bool trigger_on = false;  // TriggerMode On (software trigger) rather than free run.
};

// A GigE Vision camera on this host for tests, benchmarks and demos without hardware: Aravis's
// ArvGvFakeCamera speaks real GVCP/GVSP (discovery, registers, streaming, software trigger), and
// its fill-pattern callback serves a fresh exposure of a view rendered once (render_view): with
// the laser's light as the side channel says at that frame, cropped to the client's ROI, at the
// client's exposure time (ExposureTimeAbs) and gain (GainRaw, taken as dB), in Mono8 or Mono16.
// The sensor is the rig camera's (1280 x 1024 for the paper rig). The n-th frame's noise is
// frame_seed(seed, camera, n), the sim backend's n-th exposure of the same view.
//
// ArvGvFakeCamera (Aravis 0.8.26) ignores GVCP PACKETRESEND (it logs "Unknown command" and has
// no hook for it: its command switch is static and the class is final). With a camera_address
// the server puts a GvRelay on `address` in front of it, which answers PACKETRESEND from a cache
// of the last frames' packets; without one, packets lost with gvsp_lost_ratio stay lost. It has
// no hardware trigger input; its frame ids are 16-bit. Settings written by a client stay until
// reset_settings() or a restart, as on a real camera.
class FakeGvServer {
 public:
  // Renders the view unless one is given (a few hundred ms); does not start serving.
  explicit FakeGvServer(FakeGvServerConfig config,
                        std::shared_ptr<const RenderedScene> view = nullptr);
  ~FakeGvServer();
  FakeGvServer(const FakeGvServer&) = delete;
  FakeGvServer& operator=(const FakeGvServer&) = delete;

  // Binds GVCP on the address and serves until stop(). Throws SimError when the address is not
  // this host's or its port 3956 is taken, naming the address and what to do.
  void start();
  // Closes the sockets and ends the camera's thread: to a client the camera is gone, like one
  // that lost power (its control port answers "port unreachable"). start() brings it back with
  // its power-on settings.
  void stop();
  bool running() const { return camera_ != nullptr; }
  bool relayed() const { return !config_.camera_address.empty(); }

  // Puts every setting a client can write (ROI, pixel format, exposure, gain, trigger,
  // acquisition mode, packet size) back to the power-on values. Call it while no client streams.
  void reset_settings();
  FakeGvSettings settings() const;
  void set_gvsp_lost_ratio(double ratio);
  // The relay's counters (zero without a relay); they start again at each start().
  GvRelayStatistics relay_statistics() const;
  // Scales the noise of the frames served from now on; 0 gives noise-free frames.
  void set_noise_scale(double scale) { noise_scale_.store(scale); }
  // The laser state used when no laser_state_file is configured.
  void set_laser_state(drivers::LaserState state) { laser_state_.store(state); }
  drivers::LaserState laser_state() const;

  std::uint64_t frames_served() const { return frames_served_.load(); }
  // The last frame served with this GigE Vision id, among the last 512. Takes the id as sent
  // (1..65535) or as a client extended it past the wrap (drivers::Frame::frame_id: the ids skip
  // 0, so each wrap adds 65535).
  std::optional<ServedFrame> served_frame(std::uint64_t frame_id) const;

  const FakeGvServerConfig& config() const { return config_; }
  const RenderedScene& view() const { return *view_; }
  cv::Size sensor_size() const { return view_->ambient.size(); }

 private:
  struct GObjectUnref {
    void operator()(ArvGvFakeCamera* camera) const;
  };
  static void fill_pattern(ArvBuffer* buffer, void* self, std::uint32_t exposure_us,
                           std::uint32_t gain_raw, std::uint32_t pixel_format);
  void fill(ArvBuffer* buffer, std::uint32_t exposure_us, std::uint32_t gain_raw,
            std::uint32_t pixel_format) noexcept;

  FakeGvServerConfig config_;
  std::shared_ptr<const RenderedScene> view_;
  cv::Mat radiance_on_;   // Ambient + laser, e-/us, the whole sensor.
  cv::Mat radiance_off_;  // Ambient.
  std::atomic<drivers::LaserState> laser_state_{drivers::LaserState::kOff};
  std::atomic<double> noise_scale_;
  std::atomic<std::uint64_t> frames_served_{0};
  std::atomic<bool> reported_bad_format_{false};
  mutable std::mutex served_mutex_;
  std::deque<ServedFrame> served_;
  std::vector<std::pair<std::uint32_t, std::uint32_t>> power_on_registers_;
  std::unique_ptr<ArvGvFakeCamera, GObjectUnref> camera_;  // Its thread calls fill().
  std::unique_ptr<GvRelay> relay_;  // Last: destroyed first, so clients lose the camera first.
};

// Whether UDP port 3956 (GVCP) of this host's IPv4 `address` is bound, by a fake camera of this
// process or another one: such a camera is ready as soon as it holds the port. Throws SimError if
// `address` is not an IPv4 address of this host.
bool gvcp_port_bound(const std::string& address);

}  // namespace station::sim
