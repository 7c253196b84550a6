// GpiodLaser: the line laser's enable on a GPIO output line.
#pragma once

#include <atomic>
#include <memory>
#include <string>

#include "drivers/gpiod/gpiod_line.h"
#include "drivers/laser.h"
#include "drivers/laser_safety.h"

namespace station::drivers::gpiod {

class GpiodLaser final : public Laser {
 public:
  explicit GpiodLaser(const LineSpec& spec);
  ~GpiodLaser() override;

  void on() override;
  void off() override;
  LaserState state() const override { return state_.load(); }
  std::string description() const override { return line_.description(); }

 private:
  static void emergency_off(void* context) noexcept;

  GpioOutputLine line_;
  std::atomic<LaserState> state_{LaserState::kOff};
  LaserSafetyRegistration safety_{&GpiodLaser::emergency_off, this};  // Last: goes first.
};

}  // namespace station::drivers::gpiod
