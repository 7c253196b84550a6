// Registry of device backends: name -> factory tables, filled by each backend's registrar.
#include "drivers/registry.h"

#include <mutex>
#include <utility>

#include "drivers/builtin_backends.h"
#include "drivers/error.h"

namespace station::drivers {
namespace {

// The one piece of global state the project allows: which backends exist.
struct Registry {
  std::mutex mutex;
  std::map<std::string, CameraFactory, std::less<>> cameras;
  std::map<std::string, LaserFactory, std::less<>> lasers;
  std::map<std::string, TriggerOutputFactory, std::less<>> trigger_outputs;
};

Registry& registry() {
  static Registry instance;
  return instance;
}

template <typename Map>
std::vector<std::string> names(const Map& map) {
  std::vector<std::string> result;
  for (const auto& [name, factory] : map) result.push_back(name);
  return result;
}

std::string join(const std::vector<std::string>& items) {
  std::string result;
  for (const auto& item : items) result += (result.empty() ? "" : ", ") + item;
  return result.empty() ? "none" : result;
}

[[noreturn]] void unknown_backend(std::string_view what, std::string_view name,
                                  const std::vector<std::string>& known) {
  std::string message = "unknown " + std::string(what) + " backend '" + std::string(name) + "'";
  if (std::string_view option = disabled_backend_option(name); !option.empty()) {
    message += ": this build was configured without it (rebuild with -D" + std::string(option) +
               "=ON and the library it needs installed)";
  } else {
    message += "; this build has: " + join(known);
  }
  throw DeviceError(ErrorKind::kNotFound, "", message);
}

std::pair<std::string, std::string> split_spec(std::string_view spec) {
  const auto colon = spec.find(':');
  if (colon == std::string_view::npos) return {std::string(spec), ""};
  return {std::string(spec.substr(0, colon)), std::string(spec.substr(colon + 1))};
}

}  // namespace

BackendOptions parse_backend_options(std::string_view text) {
  BackendOptions options;
  while (!text.empty()) {
    const auto comma = text.find(',');
    std::string_view item = text.substr(0, comma);
    text = comma == std::string_view::npos ? std::string_view() : text.substr(comma + 1);
    if (item.empty()) continue;
    const auto eq = item.find('=');
    if (eq == std::string_view::npos || eq == 0) {
      throw DeviceError(ErrorKind::kConfig, "",
                        "backend option '" + std::string(item) + "' is not of the form key=value");
    }
    options[std::string(item.substr(0, eq))] = std::string(item.substr(eq + 1));
  }
  return options;
}

void register_camera_backend(const std::string& name, CameraFactory factory) {
  Registry& r = registry();
  std::lock_guard lock(r.mutex);
  r.cameras[name] = std::move(factory);
}

void register_laser_backend(const std::string& name, LaserFactory factory) {
  Registry& r = registry();
  std::lock_guard lock(r.mutex);
  r.lasers[name] = std::move(factory);
}

void register_trigger_output_backend(const std::string& name, TriggerOutputFactory factory) {
  Registry& r = registry();
  std::lock_guard lock(r.mutex);
  r.trigger_outputs[name] = std::move(factory);
}

std::vector<std::string> camera_backends() {
  std::lock_guard lock(registry().mutex);
  return names(registry().cameras);
}

std::vector<std::string> laser_backends() {
  std::lock_guard lock(registry().mutex);
  return names(registry().lasers);
}

std::vector<std::string> trigger_output_backends() {
  std::lock_guard lock(registry().mutex);
  return names(registry().trigger_outputs);
}

std::unique_ptr<Camera> open_camera(std::string_view backend, const std::string& id,
                                    const BackendOptions& options) {
  CameraFactory factory;
  {
    Registry& r = registry();
    std::lock_guard lock(r.mutex);
    auto it = r.cameras.find(backend);
    if (it == r.cameras.end()) unknown_backend("camera", backend, names(r.cameras));
    factory = it->second;
  }
  // Outside the lock: opening a camera can take seconds and may register nothing.
  return factory(id, options);
}

std::unique_ptr<Laser> open_laser(std::string_view spec) {
  auto [name, args] = split_spec(spec);
  LaserFactory factory;
  {
    Registry& r = registry();
    std::lock_guard lock(r.mutex);
    auto it = r.lasers.find(name);
    if (it == r.lasers.end()) unknown_backend("laser", name, names(r.lasers));
    factory = it->second;
  }
  return factory(args);
}

std::unique_ptr<TriggerOutput> open_trigger_output(std::string_view spec) {
  auto [name, args] = split_spec(spec);
  TriggerOutputFactory factory;
  {
    Registry& r = registry();
    std::lock_guard lock(r.mutex);
    auto it = r.trigger_outputs.find(name);
    if (it == r.trigger_outputs.end())
      unknown_backend("trigger output", name, names(r.trigger_outputs));
    factory = it->second;
  }
  return factory(args);
}

}  // namespace station::drivers
