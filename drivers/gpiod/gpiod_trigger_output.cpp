// GpiodTriggerOutput: active, hold for the pulse width, inactive.
#include "drivers/gpiod/gpiod_trigger_output.h"

#include <thread>

namespace station::drivers::gpiod {

void GpiodTriggerOutput::pulse(std::chrono::microseconds width) {
  line_.set(true);
  // Cameras latch on the edge; the width only has to exceed their input filter (a few us).
  std::this_thread::sleep_for(width);
  line_.set(false);
}

}  // namespace station::drivers::gpiod
