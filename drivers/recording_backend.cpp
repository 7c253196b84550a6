// The "recording" laser backend: a laser that switches nothing, for dry runs and cycle tests.
#include <memory>
#include <string>

#include "drivers/recording_laser.h"
#include "drivers/registry.h"

namespace station::drivers {
namespace {

void register_recording_backend() {
  register_laser_backend("recording", [](const std::string& args) {
    return std::make_unique<RecordingLaser>(args.empty() ? "recording" : args);
  });
}

STATION_REGISTER_BACKEND(register_recording_backend);

}  // namespace
}  // namespace station::drivers
