// The wiring of a simulated station: the trigger line and its output, and the scene switch.
#include "sim/sim_wiring.h"

#include <exception>
#include <thread>
#include <vector>

#include "drivers/camera.h"
#include "sim/error.h"
#include "sim/sim_views.h"

namespace station::sim {

std::uint64_t TriggerLine::connect(Listener listener) {
  std::lock_guard lock(mutex_);
  const std::uint64_t handle = next_handle_++;
  listeners_.emplace(handle, std::move(listener));
  return handle;
}

void TriggerLine::disconnect(std::uint64_t handle) {
  std::lock_guard lock(mutex_);
  listeners_.erase(handle);
}

void TriggerLine::pulse(std::int64_t time_ns) {
  // Listeners run under the line's lock, so that none runs after disconnect() has returned
  // (its camera may be gone by then). Cameras never call into the line while holding theirs.
  std::lock_guard lock(mutex_);
  ++pulses_;
  for (const auto& [handle, listener] : listeners_) listener(time_ns);
}

std::uint64_t TriggerLine::pulses() const {
  std::lock_guard lock(mutex_);
  return pulses_;
}

SimTriggerOutput::SimTriggerOutput(std::shared_ptr<TriggerLine> line, std::string name)
    : line_(line ? std::move(line) : std::make_shared<TriggerLine>()), name_(std::move(name)) {}

void SimTriggerOutput::pulse(std::chrono::microseconds width) {
  line_->pulse(drivers::monotonic_ns());
  if (width.count() > 0) std::this_thread::sleep_for(width);
}

void SceneSwitch::show(SceneKind scene) {
  std::lock_guard preparing(preparers_mutex_);
  std::vector<std::string> errors(preparers_.size());
  const auto prepare = [&](std::size_t i, const std::pair<std::string, Preparer>& camera) {
    try {
      camera.second(scene);
    } catch (const std::exception& e) {
      errors[i] = camera.first + ": " + e.what();
    } catch (...) {
      errors[i] = camera.first + ": unknown error";
    }
  };
  {
    // One thread per camera: a render takes a core for a few hundred ms, as opening does.
    std::vector<std::jthread> threads;
    std::size_t i = 0;
    for (const auto& [handle, camera] : preparers_) {
      if (preparers_.size() == 1) {
        prepare(i, camera);
      } else {
        threads.emplace_back(prepare, i, std::cref(camera));
      }
      ++i;
    }
  }
  std::string failed;
  for (const std::string& e : errors) {
    if (!e.empty()) failed += (failed.empty() ? "" : "; ") + e;
  }
  if (!failed.empty()) {
    throw SimError("the sim cameras cannot show the " + scene_name(scene) + " (" + failed +
                   "); the scene shown is unchanged");
  }
  std::lock_guard lock(mutex_);
  shown_ = scene;
}

std::optional<SceneKind> SceneSwitch::shown() const {
  std::lock_guard lock(mutex_);
  return shown_;
}

std::uint64_t SceneSwitch::connect(std::string name, Preparer preparer) {
  std::lock_guard lock(preparers_mutex_);
  const std::uint64_t handle = next_handle_++;
  preparers_.emplace(handle, std::make_pair(std::move(name), std::move(preparer)));
  return handle;
}

void SceneSwitch::disconnect(std::uint64_t handle) {
  std::lock_guard lock(preparers_mutex_);
  preparers_.erase(handle);
}

}  // namespace station::sim
