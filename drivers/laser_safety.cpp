// Process-wide laser safety: a lock-free table of emergency switch-offs and the hooks that run it.
#include "drivers/laser_safety.h"

#include <array>
#include <atomic>
#include <csignal>
#include <cstdlib>
#include <exception>
#include <mutex>

namespace station::drivers {
namespace {

// Besides the backend registry this is the only process-wide state of the drivers: a signal
// handler cannot reach anything else. Fixed size and lock-free so the handler may read it.
constexpr int kMaxLasers = 32;
std::array<std::atomic<const LaserSafetyRegistration*>, kMaxLasers> g_slots{};

constexpr std::array<int, 15> kSignals = {SIGTERM, SIGINT,  SIGHUP,  SIGQUIT, SIGPIPE,
                                          SIGALRM, SIGUSR1, SIGUSR2, SIGXCPU, SIGXFSZ,
                                          SIGABRT, SIGSEGV, SIGBUS,  SIGFPE,  SIGILL};
struct sigaction g_previous[NSIG];
std::terminate_handler g_previous_terminate = nullptr;
std::once_flag g_install_once;

void on_signal(int signo, siginfo_t* info, void* ucontext) {
  switch_off_all_lasers();
  const struct sigaction& previous = g_previous[signo];
  if ((previous.sa_flags & SA_SIGINFO) != 0 && previous.sa_sigaction != nullptr) {
    previous.sa_sigaction(signo, info, ucontext);
    return;
  }
  if (previous.sa_handler == SIG_IGN) return;
  if (previous.sa_handler == SIG_DFL) {
    // Die of the same signal so that the parent (systemd, a shell) sees the true cause.
    struct sigaction dfl = {};
    dfl.sa_handler = SIG_DFL;
    sigemptyset(&dfl.sa_mask);
    sigaction(signo, &dfl, nullptr);
    raise(signo);
    return;
  }
  previous.sa_handler(signo);
}

void on_exit_hook() { switch_off_all_lasers(); }

[[noreturn]] void on_terminate() {
  switch_off_all_lasers();
  if (g_previous_terminate != nullptr) g_previous_terminate();
  std::abort();
}

void install_once() {
  for (int signo : kSignals) {
    struct sigaction current = {};
    if (sigaction(signo, nullptr, &current) != 0) continue;
    // Leave signals the program handles or ignores to the program (see the header).
    if ((current.sa_flags & SA_SIGINFO) != 0 || current.sa_handler != SIG_DFL) continue;
    g_previous[signo] = current;
    struct sigaction ours = {};
    ours.sa_sigaction = on_signal;
    ours.sa_flags = SA_SIGINFO | SA_RESTART;
    sigemptyset(&ours.sa_mask);
    sigaction(signo, &ours, nullptr);
  }
  std::atexit(on_exit_hook);
  std::at_quick_exit(on_exit_hook);
  g_previous_terminate = std::set_terminate(on_terminate);
}

}  // namespace

LaserSafetyRegistration::LaserSafetyRegistration(EmergencyOffFn off, void* context)
    : off_(off), context_(context) {
  install_laser_safety();
  for (int i = 0; i < kMaxLasers; ++i) {
    const LaserSafetyRegistration* expected = nullptr;
    if (g_slots[i].compare_exchange_strong(expected, this)) {
      slot_ = i;
      return;
    }
  }
  // More lasers than a station has: a programming error, not a condition to run with.
  std::abort();
}

LaserSafetyRegistration::~LaserSafetyRegistration() {
  if (slot_ >= 0) g_slots[slot_].store(nullptr);
}

void install_laser_safety() { std::call_once(g_install_once, install_once); }

int switch_off_all_lasers() noexcept {
  int count = 0;
  for (auto& slot : g_slots) {
    const LaserSafetyRegistration* registration = slot.load();
    if (registration != nullptr) {
      registration->off()(registration->context());
      ++count;
    }
  }
  return count;
}

int registered_laser_count() noexcept {
  int count = 0;
  for (auto& slot : g_slots) count += slot.load() != nullptr ? 1 : 0;
  return count;
}

}  // namespace station::drivers
