// RecordingLaser: a Laser that drives nothing and records every switching, for tests and the sim.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "drivers/error.h"
#include "drivers/laser.h"
#include "drivers/laser_safety.h"

namespace station::drivers {

class RecordingLaser : public Laser {
 public:
  struct Event {
    LaserState state;
    std::chrono::steady_clock::time_point time;
  };

  explicit RecordingLaser(std::string name = "recording");
  ~RecordingLaser() override;

  void on() override;
  void off() override;
  LaserState state() const override;
  std::string description() const override;

  // The next on() (or off()) throws this error instead of switching, once.
  void fail_next_on(DeviceError error);
  void fail_next_off(DeviceError error);

  std::vector<Event> events() const;
  // Time spent on, summed over completed on/off intervals and the current one.
  std::chrono::nanoseconds on_time() const;
  // How often the process-wide safety switched it off.
  int emergency_offs() const { return emergency_offs_.load(); }

 private:
  static void emergency_off(void* context) noexcept;

  std::string name_;
  mutable std::mutex mutex_;
  std::vector<Event> events_;
  std::optional<DeviceError> fail_on_;
  std::optional<DeviceError> fail_off_;
  std::atomic<LaserState> state_{LaserState::kOff};
  std::atomic<int> emergency_offs_{0};
  LaserSafetyRegistration safety_{&RecordingLaser::emergency_off, this};  // Last: goes first.
};

}  // namespace station::drivers
