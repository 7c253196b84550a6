// The "v4l2" camera backend factory.
#include "drivers/v4l2/v4l2_backend.h"

#include <memory>

#include "drivers/registry.h"
#include "drivers/v4l2/v4l2_camera.h"

namespace station::drivers::v4l2 {

void register_backend() {
  register_camera_backend("v4l2", [](const std::string& id, const BackendOptions& options) {
    return std::make_unique<V4l2Camera>(id, parse_options(options));
  });
}

STATION_REGISTER_BACKEND(register_backend);

}  // namespace station::drivers::v4l2
