// Process-wide laser safety: switch every laser off when the process dies of a signal or exits.
#pragma once

namespace station::drivers {

// What the OS lets a process react to, and so what this covers:
//  - signals whose default action ends the process and that the program has not taken over
//    (SIGTERM, SIGINT, SIGHUP, SIGQUIT, SIGPIPE, SIGALRM, SIGUSR1, SIGUSR2, SIGXCPU, SIGXFSZ) and
//    crashes (SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT): every laser is switched off, then the
//    previous disposition runs, so the process still dies of that signal;
//  - exit() and return from main() (atexit), quick_exit() (at_quick_exit), std::terminate().
// Not covered, because no code runs: SIGKILL (also the OOM killer and systemd's final kill),
// SIGSTOP, _exit(), a kernel panic or power loss. There the laser driver hardware must fail safe:
// wire the laser enable so that a released or unpowered GPIO line means "off" (libgpiod releases
// the line when the process dies; with the line's default state chosen to be off, SIGKILL is safe
// too). A signal the program already handles, ignores or blocks (e.g. stationd's SIGTERM through
// signalfd) is left to the program, whose orderly shutdown destroys the lasers.

// Called with interrupts of any kind possible: must be async-signal-safe (no locks, no
// allocation; a write() or ioctl() is fine).
using EmergencyOffFn = void (*)(void* context) noexcept;

// Registers one laser's emergency switch-off for as long as it lives. Lasers hold one as their
// last member so that it is unregistered before the hardware handle goes.
class LaserSafetyRegistration {
 public:
  LaserSafetyRegistration(EmergencyOffFn off, void* context);
  ~LaserSafetyRegistration();
  LaserSafetyRegistration(const LaserSafetyRegistration&) = delete;
  LaserSafetyRegistration& operator=(const LaserSafetyRegistration&) = delete;

  EmergencyOffFn off() const { return off_; }
  void* context() const { return context_; }

 private:
  EmergencyOffFn off_;
  void* context_;
  int slot_ = -1;
};

// Installs the signal handlers, atexit, at_quick_exit and terminate hooks; idempotent and
// thread-safe. Every LaserSafetyRegistration calls it.
void install_laser_safety();

// Switches every registered laser off now; async-signal-safe. Returns how many were called.
int switch_off_all_lasers() noexcept;

// Registered lasers at the moment (for status and tests).
int registered_laser_count() noexcept;

}  // namespace station::drivers
