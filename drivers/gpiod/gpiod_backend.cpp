// The "gpiod" laser and trigger-output factories.
#include "drivers/gpiod/gpiod_backend.h"

#include <memory>

#include "drivers/gpiod/gpiod_laser.h"
#include "drivers/gpiod/gpiod_trigger_output.h"
#include "drivers/registry.h"

namespace station::drivers::gpiod {

void register_backend() {
  register_laser_backend("gpiod", [](const std::string& args) {
    return std::make_unique<GpiodLaser>(parse_line_spec(args));
  });
  register_trigger_output_backend("gpiod", [](const std::string& args) {
    return std::make_unique<GpiodTriggerOutput>(parse_line_spec(args));
  });
}

STATION_REGISTER_BACKEND(register_backend);

}  // namespace station::drivers::gpiod
