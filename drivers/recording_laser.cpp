// RecordingLaser: records switching in memory; the emergency path only touches atomics.
#include "drivers/recording_laser.h"

#include <utility>

namespace station::drivers {

RecordingLaser::RecordingLaser(std::string name) : name_(std::move(name)) {}

RecordingLaser::~RecordingLaser() {
  try {
    off();
  } catch (...) {
    state_.store(LaserState::kOff);
  }
}

void RecordingLaser::on() {
  std::lock_guard lock(mutex_);
  if (fail_on_) {
    DeviceError error = std::move(*fail_on_);
    fail_on_.reset();
    throw error;
  }
  state_.store(LaserState::kOn);
  events_.push_back({LaserState::kOn, std::chrono::steady_clock::now()});
}

void RecordingLaser::off() {
  std::lock_guard lock(mutex_);
  if (fail_off_) {
    DeviceError error = std::move(*fail_off_);
    fail_off_.reset();
    throw error;
  }
  state_.store(LaserState::kOff);
  events_.push_back({LaserState::kOff, std::chrono::steady_clock::now()});
}

LaserState RecordingLaser::state() const { return state_.load(); }

std::string RecordingLaser::description() const { return "recording:" + name_; }

void RecordingLaser::fail_next_on(DeviceError error) {
  std::lock_guard lock(mutex_);
  fail_on_ = std::move(error);
}

void RecordingLaser::fail_next_off(DeviceError error) {
  std::lock_guard lock(mutex_);
  fail_off_ = std::move(error);
}

std::vector<RecordingLaser::Event> RecordingLaser::events() const {
  std::lock_guard lock(mutex_);
  return events_;
}

std::chrono::nanoseconds RecordingLaser::on_time() const {
  std::lock_guard lock(mutex_);
  std::chrono::nanoseconds total{0};
  bool lit = false;
  std::chrono::steady_clock::time_point since{};
  for (const Event& e : events_) {
    if (e.state == LaserState::kOn && !lit) {
      lit = true;
      since = e.time;
    } else if (e.state == LaserState::kOff && lit) {
      total += e.time - since;
      lit = false;
    }
  }
  if (lit) total += std::chrono::steady_clock::now() - since;
  return total;
}

void RecordingLaser::emergency_off(void* context) noexcept {
  auto* self = static_cast<RecordingLaser*>(context);
  self->state_.store(LaserState::kOff);
  self->emergency_offs_.fetch_add(1);
}

}  // namespace station::drivers
