// SimLaser: switches the shared light and its state file, records through RecordingLaser.
#include "sim/sim_laser.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <utility>

#include "drivers/error.h"

namespace station::sim {

drivers::LaserState read_laser_state_file(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return drivers::LaserState::kOff;
  char c = '0';
  const ssize_t n = ::pread(fd, &c, 1, 0);
  ::close(fd);
  return n == 1 && c == '1' ? drivers::LaserState::kOn : drivers::LaserState::kOff;
}

SimLaser::SimLaser(std::shared_ptr<LaserLight> light, SimLaserOptions options)
    : drivers::RecordingLaser(options.name),
      light_(light ? std::move(light) : std::make_shared<LaserLight>()),
      options_(std::move(options)) {
  light_->set(drivers::LaserState::kOff);
  if (!options_.state_file.empty()) {
    state_fd_ = ::open(options_.state_file.c_str(), O_WRONLY | O_CREAT | O_CLOEXEC, 0644);
    if (state_fd_ < 0) {
      throw drivers::DeviceError(drivers::ErrorKind::kIo, description(),
                                 "cannot create the laser state file " + options_.state_file +
                                     ": " + std::strerror(errno) +
                                     " (choose a writable path for state_file)");
    }
    write_state(drivers::LaserState::kOff);
  }
}

SimLaser::~SimLaser() {
  try {
    off();
  } catch (...) {
    // An injected off() failure must not leave the simulated light on after the laser is gone.
    light_->set(drivers::LaserState::kOff);
    if (state_fd_ >= 0) (void)!::pwrite(state_fd_, "0", 1, 0);
  }
  if (state_fd_ >= 0) ::close(state_fd_);
}

void SimLaser::on() {
  drivers::RecordingLaser::on();
  light_->set(drivers::LaserState::kOn);
  try {
    write_state(drivers::LaserState::kOn);
  } catch (...) {
    // Other processes' cameras would not see the light: report it switched off everywhere.
    light_->set(drivers::LaserState::kOff);
    drivers::RecordingLaser::off();
    throw;
  }
}

void SimLaser::off() {
  drivers::RecordingLaser::off();
  light_->set(drivers::LaserState::kOff);
  write_state(drivers::LaserState::kOff);
}

std::string SimLaser::description() const {
  return "sim:" + options_.name +
         (options_.state_file.empty() ? "" : " (state file " + options_.state_file + ")");
}

void SimLaser::write_state(drivers::LaserState state) {
  if (state_fd_ < 0) return;
  // One byte at offset 0: a reader sees either the old or the new state, never a torn one.
  const char c = state == drivers::LaserState::kOn ? '1' : '0';
  if (::pwrite(state_fd_, &c, 1, 0) != 1) {
    throw drivers::DeviceError(
        drivers::ErrorKind::kIo, description(),
        "cannot write the laser state file " + options_.state_file + ": " + std::strerror(errno));
  }
}

void SimLaser::emergency_off(void* context) noexcept {
  auto* self = static_cast<SimLaser*>(context);
  self->light_->set(drivers::LaserState::kOff);
  if (self->state_fd_ >= 0) (void)!::pwrite(self->state_fd_, "0", 1, 0);
}

}  // namespace station::sim
