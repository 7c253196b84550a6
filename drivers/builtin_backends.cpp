// The hardware backends each CMake option leaves out of a build.
#include "drivers/builtin_backends.h"

namespace station::drivers {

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
