// GpiodLaser: on/off through the line; off again in the destructor and from the safety hooks.
#include "drivers/gpiod/gpiod_laser.h"

namespace station::drivers::gpiod {

GpiodLaser::GpiodLaser(const LineSpec& spec) : line_(spec) {}

GpiodLaser::~GpiodLaser() {
  line_.set_inactive_noexcept();
  state_.store(LaserState::kOff);
}

void GpiodLaser::on() {
  line_.set(true);
  state_.store(LaserState::kOn);
}

void GpiodLaser::off() {
  // The state changes only once the line did, so that a failed ioctl never reports "off".
  line_.set(false);
  state_.store(LaserState::kOff);
}

void GpiodLaser::emergency_off(void* context) noexcept {
  auto* self = static_cast<GpiodLaser*>(context);
  self->line_.set_inactive_noexcept();
  self->state_.store(LaserState::kOff);
}

}  // namespace station::drivers::gpiod
