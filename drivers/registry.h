// Registry of device backends by name: the daemon and tools open devices from config strings.
#pragma once

#include <functional>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "drivers/camera.h"
#include "drivers/laser.h"
#include "drivers/trigger_output.h"

namespace station::drivers {

// Backend-specific settings as key=value strings, e.g. for Aravis "packet_size=8192",
// "packet_socket=off", "socket_buffer=auto" (see docs/drivers.md for every key). Unknown keys
// are refused by the backend so that a typo in a config file does not go unnoticed.
using BackendOptions = std::map<std::string, std::string, std::less<>>;

// "a=1,b=2" -> {a: 1, b: 2}. Throws DeviceError(kConfig) on an item without '='.
BackendOptions parse_backend_options(std::string_view text);

using CameraFactory =
    std::function<std::unique_ptr<Camera>(const std::string& id, const BackendOptions& options)>;
// Receives the part of the spec after "<backend>:" ("gpiochip0:17:active-low"), or "".
using LaserFactory = std::function<std::unique_ptr<Laser>(const std::string& args)>;
using TriggerOutputFactory = std::function<std::unique_ptr<TriggerOutput>(const std::string& args)>;

// Registering a name again replaces the earlier backend (a test may put a double in its place).
// The built-in backends (aravis, v4l2, gpiod, recording, sim) register themselves when the
// program starts, each from its own file (STATION_REGISTER_BACKEND below), in every program that
// links the CMake target station::backends.
void register_camera_backend(const std::string& name, CameraFactory factory);
void register_laser_backend(const std::string& name, LaserFactory factory);
void register_trigger_output_backend(const std::string& name, TriggerOutputFactory factory);

std::vector<std::string> camera_backends();
std::vector<std::string> laser_backends();
std::vector<std::string> trigger_output_backends();

// Throws DeviceError(kNotFound) for an unknown backend (naming the ones built in, and saying when
// a known backend was left out of this build) and whatever the backend throws.
std::unique_ptr<Camera> open_camera(std::string_view backend, const std::string& id,
                                    const BackendOptions& options = {});
// spec: "<backend>[:<args>]", e.g. "gpiod:gpiochip0:17", "gpiod:/dev/gpiochip1:4:active-low",
// "sim", "recording".
std::unique_ptr<Laser> open_laser(std::string_view spec);
std::unique_ptr<TriggerOutput> open_trigger_output(std::string_view spec);

// Runs a backend's registration function when the program starts. A backend's own file holds
//   STATION_REGISTER_BACKEND(register_backend);
// The files with registrars are built as object libraries and linked whole through
// station::backends (CMakeLists.txt), so that no linker drops a registrar nobody calls.
struct BackendRegistrar {
  explicit BackendRegistrar(void (*registration)()) { registration(); }
};

}  // namespace station::drivers

#define STATION_REGISTER_BACKEND(registration) \
  static const ::station::drivers::BackendRegistrar station_backend_registrar { registration }
