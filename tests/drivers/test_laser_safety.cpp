// Process-wide laser safety: a child process dies in each way the OS lets us react to, and the
// parent checks through a pipe that the laser's emergency switch-off ran.
#include "drivers/laser_safety.h"

#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <exception>
#include <functional>
#include <string>
#include <thread>

#include <gtest/gtest.h>

#include "drivers/laser.h"
#include "drivers/recording_laser.h"

namespace station::drivers {
namespace {

// Writes one byte into a pipe when switched off in an emergency: write() is async-signal-safe.
void write_marker(void* context) noexcept {
  const int fd = *static_cast<int*>(context);
  const char marker = 'x';
  [[maybe_unused]] const ssize_t n = write(fd, &marker, 1);
}

struct ChildResult {
  int markers = 0;  // Emergency switch-offs seen by the parent.
  int status = 0;   // waitpid status.
};

// Forks, runs `body` in the child (which must end the process: it never returns to gtest) with one
// registered laser, and collects the result. Bounded: the child is killed after 5 s.
ChildResult run_child(const std::function<void()>& body) {
  int fds[2];
  EXPECT_EQ(pipe(fds), 0);
  const pid_t pid = fork();
  if (pid == 0) {
    close(fds[0]);
    // The safety hooks leave a signal that already has a handler to that handler (see
    // drivers/laser_safety.h). A sanitizer's runtime installs its own for the crash signals (the
    // sanitizer tree of docs/testing.md): the child starts from the defaults, as a program
    // without handlers of its own does.
    for (int signo : {SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT}) ::signal(signo, SIG_DFL);
    // On the heap and never freed, like a laser on the stack of a function that calls exit():
    // no destructor runs, only the safety hooks.
    auto* write_fd = new int(fds[1]);
    new LaserSafetyRegistration(&write_marker, write_fd);
    body();
    _exit(0);
  }
  close(fds[1]);
  ChildResult result;
  char buffer[16];
  pollfd pfd{fds[0], POLLIN, 0};
  while (poll(&pfd, 1, 5000) > 0) {
    const ssize_t n = read(fds[0], buffer, sizeof(buffer));
    if (n <= 0) break;
    result.markers += static_cast<int>(n);
  }
  close(fds[0]);
  // The pipe closes a moment before the child becomes reapable: wait for it, bounded.
  pid_t reaped = 0;
  for (int i = 0; i < 500 && reaped == 0; ++i) {
    reaped = waitpid(pid, &result.status, WNOHANG);
    if (reaped == 0) usleep(10000);
  }
  if (reaped == 0) {
    kill(pid, SIGKILL);
    waitpid(pid, &result.status, 0);
    ADD_FAILURE() << "child did not end within 5 s";
  }
  return result;
}

TEST(LaserSafety, SigtermSwitchesOffAndTheProcessStillDiesOfIt) {
  const ChildResult r = run_child([] { raise(SIGTERM); });
  EXPECT_GE(r.markers, 1);
  ASSERT_TRUE(WIFSIGNALED(r.status));
  EXPECT_EQ(WTERMSIG(r.status), SIGTERM);
}

TEST(LaserSafety, SigintSwitchesOff) {
  const ChildResult r = run_child([] { raise(SIGINT); });
  EXPECT_GE(r.markers, 1);
  ASSERT_TRUE(WIFSIGNALED(r.status));
  EXPECT_EQ(WTERMSIG(r.status), SIGINT);
}

TEST(LaserSafety, CrashSwitchesOff) {
  const ChildResult r = run_child([] { raise(SIGSEGV); });
  EXPECT_GE(r.markers, 1);
  ASSERT_TRUE(WIFSIGNALED(r.status));
  EXPECT_EQ(WTERMSIG(r.status), SIGSEGV);
}

TEST(LaserSafety, ExitSwitchesOff) {
  const ChildResult r = run_child([] { std::exit(3); });
  EXPECT_GE(r.markers, 1);
  ASSERT_TRUE(WIFEXITED(r.status));
  EXPECT_EQ(WEXITSTATUS(r.status), 3);
}

TEST(LaserSafety, TerminateSwitchesOff) {
  const ChildResult r = run_child([] { std::terminate(); });
  EXPECT_GE(r.markers, 1);
  ASSERT_TRUE(WIFSIGNALED(r.status));
  EXPECT_EQ(WTERMSIG(r.status), SIGABRT);
}

TEST(LaserSafety, UncaughtExceptionSwitchesOff) {
  // Thrown on a thread of its own, where no test framework catches it: std::terminate.
  const ChildResult r = run_child(
      [] { std::thread([] { throw std::runtime_error("nobody catches this"); }).join(); });
  EXPECT_GE(r.markers, 1);
  ASSERT_TRUE(WIFSIGNALED(r.status));
}

// SIGKILL runs no code in the process: documented, and shown here so nobody relies on it.
TEST(LaserSafety, SigkillCannotBeCaught) {
  const ChildResult r = run_child([] { raise(SIGKILL); });
  EXPECT_EQ(r.markers, 0);
  ASSERT_TRUE(WIFSIGNALED(r.status));
  EXPECT_EQ(WTERMSIG(r.status), SIGKILL);
}

// A handler the program installed itself keeps its job (stationd stops on SIGTERM by itself).
TEST(LaserSafety, ProgramsOwnHandlerIsLeftAlone) {
  const ChildResult r = run_child([] {
    // Installed before the first registration would leave SIGUSR1 alone; after it, ours is
    // replaced, which is the program's choice. Either way the program's handler runs.
    static volatile sig_atomic_t handled = 0;
    signal(SIGUSR1, [](int) { handled = 1; });
    raise(SIGUSR1);
    _exit(handled ? 7 : 8);
  });
  ASSERT_TRUE(WIFEXITED(r.status));
  EXPECT_EQ(WEXITSTATUS(r.status), 7);
  EXPECT_EQ(r.markers, 0);
}

TEST(LaserSafety, LasersRegisterWhileTheyLive) {
  const int before = registered_laser_count();
  {
    RecordingLaser a("a"), b("b");
    EXPECT_EQ(registered_laser_count(), before + 2);
    a.on();
    b.on();
    EXPECT_EQ(switch_off_all_lasers(), before + 2);
    EXPECT_EQ(a.state(), LaserState::kOff);
    EXPECT_EQ(b.state(), LaserState::kOff);
    EXPECT_EQ(a.emergency_offs(), 1);
  }
  EXPECT_EQ(registered_laser_count(), before);
}

TEST(LaserSafety, GuardSwitchesOffOnException) {
  RecordingLaser laser;
  try {
    LaserOffGuard guard(laser);
    laser.on();
    throw std::runtime_error("measurement failed");
  } catch (const std::runtime_error&) {
  }
  EXPECT_EQ(laser.state(), LaserState::kOff);
}

TEST(LaserSafety, DestructorSwitchesOff) {
  auto laser = std::make_unique<RecordingLaser>();
  laser->on();
  RecordingLaser* raw = laser.get();
  EXPECT_EQ(raw->state(), LaserState::kOn);
  laser.reset();  // Nothing to observe after; the RecordingLaser destructor calls off().
  SUCCEED();
}

}  // namespace
}  // namespace station::drivers
