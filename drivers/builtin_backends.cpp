// Built-in backends: each hardware backend is compiled only when its CMake option is on.
#include "drivers/builtin_backends.h"

#include <memory>
#include <string>

#include "drivers/error.h"
#include "drivers/recording_laser.h"
#include "drivers/registry.h"

#if STATION_DRIVERS_WITH_ARAVIS
#include "drivers/aravis/aravis_backend.h"
#endif
#if STATION_DRIVERS_WITH_V4L2
#include "drivers/v4l2/v4l2_backend.h"
#endif
#if STATION_DRIVERS_WITH_GPIOD
#include "drivers/gpiod/gpiod_backend.h"
#endif

namespace station::drivers {

void register_builtin_backends() {
  // A laser that switches nothing: dry runs of station-capture and tests of the cycle logic.
  register_laser_backend("recording", [](const std::string& args) {
    return std::make_unique<RecordingLaser>(args.empty() ? "recording" : args);
  });
#if STATION_DRIVERS_WITH_ARAVIS
  aravis::register_backend();
#endif
#if STATION_DRIVERS_WITH_V4L2
  v4l2::register_backend();
#endif
#if STATION_DRIVERS_WITH_GPIOD
  gpiod::register_backend();
#endif
}

std::string_view disabled_backend_option(std::string_view name) {
#if !STATION_DRIVERS_WITH_ARAVIS
  if (name == "aravis") return "STATION_WITH_ARAVIS";
#endif
#if !STATION_DRIVERS_WITH_V4L2
  if (name == "v4l2") return "STATION_WITH_V4L2";
#endif
#if !STATION_DRIVERS_WITH_GPIOD
  if (name == "gpiod") return "STATION_WITH_GPIOD";
#endif
  (void)name;
  return {};
}

}  // namespace station::drivers
