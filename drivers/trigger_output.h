// TriggerOutput: a digital output that sends the cameras' hardware trigger pulse.
#pragma once

#include <chrono>
#include <string>

namespace station::drivers {

// One pulse starts one exposure on every camera wired to the output (both cameras' trigger inputs
// on one line, so that they start within the opto-coupler's delay of each other).
class TriggerOutput {
 public:
  virtual ~TriggerOutput() = default;
  TriggerOutput(const TriggerOutput&) = delete;
  TriggerOutput& operator=(const TriggerOutput&) = delete;

  // Drives the output active for `width`, then inactive. Throws DeviceError.
  virtual void pulse(std::chrono::microseconds width) = 0;
  virtual std::string description() const = 0;

 protected:
  TriggerOutput() = default;
};

}  // namespace station::drivers
