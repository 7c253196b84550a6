// The "aravis" camera backend factory.
#include "drivers/aravis/aravis_backend.h"

#include <memory>

#include "drivers/aravis/aravis_camera.h"
#include "drivers/registry.h"

namespace station::drivers::aravis {

void register_backend() {
  register_camera_backend("aravis", [](const std::string& id, const BackendOptions& options) {
    return std::make_unique<AravisCamera>(id, parse_options(options));
  });
}

STATION_REGISTER_BACKEND(register_backend);

}  // namespace station::drivers::aravis
