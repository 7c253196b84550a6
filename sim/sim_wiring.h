// What joins the sim cameras of one simulated station: the hardware trigger line and its
// output, the scene switch, and the laser light they see.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <utility>

#include "drivers/trigger_output.h"
#include "sim/render_command.h"
#include "sim/sim_laser.h"

namespace station::sim {

// The hardware trigger line wired to the sim cameras' trigger inputs ("Line0"): each pulse starts
// one exposure on every started camera configured for TriggerMode::kHardware.
class TriggerLine {
 public:
  using Listener = std::function<void(std::int64_t time_ns)>;

  // Returns a handle for disconnect(). Listeners run on the pulsing thread and must be quick.
  std::uint64_t connect(Listener listener);
  void disconnect(std::uint64_t handle);
  // A rising edge at `time_ns` (CLOCK_MONOTONIC).
  void pulse(std::int64_t time_ns);
  std::uint64_t pulses() const;

 private:
  mutable std::mutex mutex_;
  std::map<std::uint64_t, Listener> listeners_;
  std::uint64_t next_handle_ = 1;
  std::uint64_t pulses_ = 0;
};

// A drivers::TriggerOutput that drives a TriggerLine: the cameras trigger on the rising edge,
// and the pulse lasts `width` like a GPIO pulse does.
class SimTriggerOutput final : public drivers::TriggerOutput {
 public:
  SimTriggerOutput(std::shared_ptr<TriggerLine> line, std::string name = "sim");
  void pulse(std::chrono::microseconds width) override;
  std::string description() const override { return "sim:" + name_; }
  const std::shared_ptr<TriggerLine>& line() const { return line_; }

 private:
  std::shared_ptr<TriggerLine> line_;
  std::string name_;
};

// Which scene the sim cameras of one station show (sim_backend.h's show_scene): the part, or the
// calibration target that a technician would put in its place. Until show() is first called each
// camera shows the scene of its own options.
class SceneSwitch {
 public:
  // A camera's preparation for `scene`: renders what it needs to show it (its views are then
  // kept). Runs on show()'s thread; may throw.
  using Preparer = std::function<void(SceneKind scene)>;

  // Prepares every connected camera for `scene`, the cameras in parallel, then switches, so that
  // an exposure triggered after the return shows `scene` without waiting for a render. Throws
  // SimError naming the camera that could not prepare; the scene shown is then unchanged.
  void show(SceneKind scene);
  std::optional<SceneKind> shown() const;

  // Returns a handle for disconnect(). A camera connected while show() runs is connected when it
  // has finished, and then finds the new scene in shown().
  std::uint64_t connect(std::string name, Preparer preparer);
  // Waits for a preparation of this camera that is running: none runs after the return.
  void disconnect(std::uint64_t handle);

 private:
  mutable std::mutex mutex_;    // shown_.
  std::mutex preparers_mutex_;  // preparers_ and next_handle_; held through show().
  std::optional<SceneKind> shown_;
  std::map<std::uint64_t, std::pair<std::string, Preparer>> preparers_;
  std::uint64_t next_handle_ = 1;
};

// What joins the sim cameras of one simulated station to the rest of it: the laser light they
// see, the trigger line on their inputs and the scene they show.
struct SimWiring {
  std::shared_ptr<LaserLight> light = std::make_shared<LaserLight>();
  std::shared_ptr<TriggerLine> trigger_line = std::make_shared<TriggerLine>();
  std::shared_ptr<SceneSwitch> scenes = std::make_shared<SceneSwitch>();
};

}  // namespace station::sim
