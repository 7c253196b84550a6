// SimLaser: the simulator's line laser, a RecordingLaser whose light the sim cameras see.
#pragma once

#include <atomic>
#include <memory>
#include <string>

#include "drivers/laser.h"
#include "drivers/laser_safety.h"
#include "drivers/recording_laser.h"

namespace station::sim {

// The laser's light as the sim cameras of one simulated station see it at the moment they are
// triggered. Shared by the laser that switches it and every camera that looks at the scene.
// Lock-free, so that the laser's emergency switch-off may clear it from a signal handler.
class LaserLight {
 public:
  drivers::LaserState state() const { return state_.load(); }
  void set(drivers::LaserState state) noexcept { state_.store(state); }

 private:
  std::atomic<drivers::LaserState> state_{drivers::LaserState::kOff};
};

// The side channel to cameras in other processes (station-fake-camera --laser-state-file): a
// file whose first byte is '1' while the laser is on and '0' while it is off. A missing, empty or
// unreadable file reads as off, so a camera started before the laser shows the dark scene.
drivers::LaserState read_laser_state_file(const std::string& path);

struct SimLaserOptions {
  std::string name = "sim";  // For description() and logs.
  // Also mirror the state into this file (see read_laser_state_file); empty: no file.
  std::string state_file;
};

// A laser that switches a LaserLight (and optionally its state file) and records every switching
// like drivers::RecordingLaser, whose events(), on_time() and fail_next_on/off() it keeps. It is
// off at construction, after destruction, and after the process-wide laser safety has run (the
// emergency path clears the light and writes '0' into the file, both async-signal-safe).
class SimLaser final : public drivers::RecordingLaser {
 public:
  // Throws drivers::DeviceError(kIo) if the state file cannot be created.
  explicit SimLaser(std::shared_ptr<LaserLight> light, SimLaserOptions options = {});
  ~SimLaser() override;

  // The recording laser switches first, so an injected failure leaves the light as it was.
  void on() override;
  void off() override;
  std::string description() const override;

  const std::shared_ptr<LaserLight>& light() const { return light_; }

 private:
  static void emergency_off(void* context) noexcept;
  void write_state(drivers::LaserState state);

  std::shared_ptr<LaserLight> light_;
  SimLaserOptions options_;
  int state_fd_ = -1;
  drivers::LaserSafetyRegistration safety_{&SimLaser::emergency_off, this};  // Last: goes first.
};

}  // namespace station::sim
