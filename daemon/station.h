// The station: devices, calibration, the measurement cycle and its state, driven by the PLC
// link, a free-run timer and the control socket, and kept in the result store.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <future>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "calib/camera.h"
#include "calib/camera_covariance.h"
#include "calib/laser_plane.h"
#include "calib/world_frame.h"
#include "daemon/config.h"
#include "daemon/control_socket.h"
#include "daemon/modbus_server.h"
#include "daemon/notify.h"
#include "daemon/plc_link.h"
#include "daemon/result_store.h"
#include "drivers/camera.h"
#include "drivers/laser.h"
#include "drivers/stereo_capture.h"
#include "drivers/trigger_output.h"
#include "measure/pipeline.h"
#include "measure/result.h"

namespace station::daemon {

// What the measurement takes from the calibration file besides the two cameras.
struct MeasureCalibration {
  // Its world frame: the configured axis is mirrored into it when left-handed.
  calib::WorldFrame frame;
  // The laser sheet's plane, when the file has one (stationctl calibrate --laser).
  std::optional<calib::LaserPlane> laser_plane;
  // The cameras' covariances, when the file has them: their shares of the uncertainty budget.
  std::optional<calib::CameraCovariance> left_covariance, right_covariance;
};

std::string_view to_string(StationState state);  // "starting", "not-calibrated", ...

// Exit statuses of stationd.
inline constexpr int kStationExitOk = 0;
inline constexpr int kStationExitFailure = 1;  // a part the service cannot run without failed
inline constexpr int kStationExitConfig = 2;   // the configuration is wrong

class Station {
 public:
  // Opens what the service cannot run without: the result store, the PLC link (Modbus TCP and
  // RTU) and the control socket. Throws (StoreError, PlcError, ControlError) naming the part.
  // Devices and the calibration come up in run(), and their failures are states, not errors.
  // `overrides` are the --set items, applied again when the configuration is reloaded.
  explicit Station(Config config, std::vector<std::string> overrides = {});
  ~Station();
  Station(const Station&) = delete;
  Station& operator=(const Station&) = delete;

  // The station loop until request_stop(): opens the devices, loads the calibration, sends
  // READY=1, then measures on triggers; at the end the laser is off and every result stored.
  int run();
  // Thread-safe; from the signal thread.
  void request_stop();
  void request_reload();

  // The control socket's handler (public for tests); one JSON request, one reply.
  nlohmann::json handle_control(const nlohmann::json& request, const PeerCredentials& peer);

 private:
  enum class JobKind { kMeasure, kCalibrate, kSnapshot, kReload };
  struct Job {
    JobKind kind = JobKind::kMeasure;
    std::string source;  // "plc", "free-run", "stationctl"
    std::string part_id;
    std::uint32_t part_number = 0;
    nlohmann::json args;
    std::shared_ptr<std::promise<nlohmann::json>> reply;  // none for the PLC and free run
  };
  struct Devices;

  // PLC side (Modbus thread, link mutex held).
  bool on_plc_trigger(std::uint32_t part_id);
  void on_plc_clear_fault();
  // Control side: queue a job, wait for its reply.
  nlohmann::json submit(Job job, std::chrono::seconds timeout);

  void open_devices();
  void close_devices();
  void check_devices();
  void load_calibration_file();
  void apply_measure_config();
  void set_state(StationState state);
  void set_fault(FaultCode code, const std::string& message);
  void clear_fault();
  void publish_status();
  void tick(std::chrono::steady_clock::time_point now);
  void heartbeat_loop(std::stop_token stop);

  nlohmann::json run_job(Job& job);
  nlohmann::json measure(const Job& job);
  nlohmann::json calibrate(const Job& job);
  nlohmann::json snapshot(const Job& job);
  nlohmann::json reload();
  nlohmann::json status_json() const;

  Config config_;
  std::vector<std::string> overrides_;
  PlcLink link_;
  ResultStore store_;
  Notifier notifier_;
  std::unique_ptr<ModbusServer> modbus_;
  std::unique_ptr<ControlServer> control_;
  std::unique_ptr<Devices> devices_;

  measure::PipelineOptions pipeline_options_;
  std::unique_ptr<measure::Pipeline> pipeline_;
  std::optional<calib::Camera> left_camera_, right_camera_;
  // The calibration's world frame and laser plane, for the measurement's options.
  MeasureCalibration measure_calibration_;
  std::string calibration_created_;
  std::string calibration_problem_;

  // Shared with the PLC, control and signal threads, under mutex_.
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::optional<Job> job_;
  bool job_running_ = false;
  bool stop_ = false;
  bool reload_ = false;
  bool clear_fault_ = false;
  StationState state_ = StationState::kStarting;
  FaultCode fault_ = FaultCode::kNone;
  std::string fault_message_;
  std::optional<measure::Result> last_result_;
  std::uint64_t last_id_ = 0;
  std::uint64_t measurements_ = 0;
  std::uint64_t invalid_results_ = 0;
  std::uint64_t capture_failures_ = 0;
  std::uint64_t refused_requests_ = 0;
  std::chrono::steady_clock::time_point started_at_;

  // The loop's own bookkeeping.
  int consecutive_capture_failures_ = 0;
  std::chrono::steady_clock::time_point next_device_retry_{};
  std::chrono::steady_clock::time_point next_free_run_{};
  std::chrono::steady_clock::time_point next_watchdog_{};
  std::atomic<std::int64_t> loop_alive_ns_{0};  // the loop's last sign of life (heartbeat)
  std::jthread heartbeat_;
};

}  // namespace station::daemon
