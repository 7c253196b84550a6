// GpiodTriggerOutput: the cameras' hardware trigger pulse on a GPIO output line.
#pragma once

#include <string>

#include "drivers/gpiod/gpiod_line.h"
#include "drivers/trigger_output.h"

namespace station::drivers::gpiod {

class GpiodTriggerOutput final : public TriggerOutput {
 public:
  explicit GpiodTriggerOutput(const LineSpec& spec) : line_(spec) {}

  void pulse(std::chrono::microseconds width) override;
  std::string description() const override { return line_.description(); }

 private:
  GpioOutputLine line_;
};

}  // namespace station::drivers::gpiod
