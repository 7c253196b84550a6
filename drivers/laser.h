// Laser: the interface of the line laser's switch (libgpiod backend, the simulator's laser, tests).
#pragma once

#include <string>
#include <string_view>

namespace station::drivers {

enum class LaserState { kOff, kOn };

std::string_view to_string(LaserState state);

// A switched laser. Implementations turn the laser off in their destructor and register with the
// process-wide safety (drivers/laser_safety.h) so that it is also switched off when the process
// dies of a signal, exits or terminates.
class Laser {
 public:
  virtual ~Laser() = default;
  Laser(const Laser&) = delete;
  Laser& operator=(const Laser&) = delete;

  // Throw DeviceError if the output cannot be driven.
  virtual void on() = 0;
  virtual void off() = 0;
  virtual LaserState state() const = 0;
  // "gpiod:gpiochip0:17 (active-low)", for logs and status.
  virtual std::string description() const = 0;

 protected:
  Laser() = default;
};

// Turns the laser off when it goes out of scope, on every way out of a block: normal return,
// exception, early return. off() errors in the destructor are swallowed since a destructor must
// not throw; the laser's own destructor and the process-wide safety are the next lines of defence.
class LaserOffGuard {
 public:
  explicit LaserOffGuard(Laser& laser) : laser_(laser) {}
  ~LaserOffGuard();
  LaserOffGuard(const LaserOffGuard&) = delete;
  LaserOffGuard& operator=(const LaserOffGuard&) = delete;

 private:
  Laser& laser_;
};

}  // namespace station::drivers
