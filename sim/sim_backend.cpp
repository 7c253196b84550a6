// The "sim" backend: factories that share one wiring per simulated station and a view cache.
#include "sim/sim_backend.h"

#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include "drivers/backend_options.h"
#include "drivers/error.h"
#include "drivers/registry.h"
#include "sim/error.h"
#include "sim/sim_camera.h"
#include "sim/sim_laser.h"

namespace station::sim {
namespace {

using drivers::DeviceError;
using drivers::ErrorKind;

// What the registered factories and show_scene share; it lives as long as the registry holds
// the factories.
struct BackendState {
  std::mutex mutex;
  std::map<std::string, SimWiring> stations;
  // Two stations of two cameras, each with its cylinder pool and its target.
  ViewCache views{8};

  SimWiring wiring(const std::string& station) {
    std::lock_guard lock(mutex);
    // Created on first use, with its own light, trigger line and scene switch.
    return stations[station];
  }
};

// The backend's one state, made on first use: by register_backend or by show_scene.
std::shared_ptr<BackendState> backend_state() {
  static const auto state = std::make_shared<BackendState>();
  return state;
}

// "station=NAME,state_file=PATH,..." after "sim:"; `known` lists the keys this device takes.
drivers::OptionReader parse_args(const std::string& what, const std::string& args,
                                 std::vector<std::string> known) {
  return drivers::OptionReader("sim " + what, drivers::parse_backend_options(args),
                               std::move(known));
}

}  // namespace

void register_backend() {
  static std::once_flag once;
  std::call_once(once, [] {
    auto state = backend_state();
    drivers::register_camera_backend(
        "sim",
        [state](const std::string& id,
                const drivers::BackendOptions& options) -> std::unique_ptr<drivers::Camera> {
          SimCameraOptions o = parse_sim_camera_options(id, options);
          std::shared_ptr<const ViewPool> pool;
          try {
            pool = state->views.get(o.scene, o.camera);
          } catch (const std::exception& e) {
            // A bad rig file is a configuration error of this camera, reported as the drivers do.
            throw DeviceError(ErrorKind::kConfig, "sim:" + id, e.what());
          }
          const SimWiring wiring = state->wiring(o.station);
          // The other scene (the target for a calibration) comes from the same cache.
          ViewRenderer render = [state](const SimSceneSpec& spec, const std::string& camera) {
            return state->views.get(spec, camera);
          };
          return std::make_unique<SimCameraDevice>(id, std::move(o), wiring, std::move(pool),
                                                   std::move(render));
        });
    drivers::register_laser_backend("sim", [state](const std::string& args) {
      const auto options = parse_args("laser", args, {"station", "state_file", "name"});
      const std::string station = options.text("station").value_or("default");
      SimLaserOptions o;
      o.name = options.text("name").value_or(station);
      o.state_file = options.text("state_file").value_or("");
      return std::make_unique<SimLaser>(state->wiring(station).light, o);
    });
    drivers::register_trigger_output_backend("sim", [state](const std::string& args) {
      const auto options = parse_args("trigger output", args, {"station"});
      const std::string station = options.text("station").value_or("default");
      return std::make_unique<SimTriggerOutput>(state->wiring(station).trigger_line, station);
    });
  });
}

void show_scene(const std::string& station, SceneKind scene) {
  backend_state()->wiring(station).scenes->show(scene);
}

SceneKind shown_scene(const std::string& station) {
  return backend_state()->wiring(station).scenes->shown().value_or(SceneKind::kCylinder);
}

STATION_REGISTER_BACKEND(register_backend);

}  // namespace station::sim
