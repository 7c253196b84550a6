// ChildProcess: a program started for a test or benchmark, killed and reaped on scope exit.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <optional>
#include <string>
#include <vector>

namespace station::test_support {

class ChildProcess {
 public:
  // Starts argv[0] (a path, or a name looked up on PATH) with stdout and stderr sent to
  // `log_path` ("" = /dev/null). Throws std::runtime_error if it cannot be started.
  ChildProcess(const std::vector<std::string>& argv, const std::string& log_path = "");
  ~ChildProcess();  // SIGKILL and waitpid, so no test leaves a process behind.
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  pid_t pid() const { return pid_; }
  bool running();
  // Sends `signo` and waits at most `timeout` for the exit; returns the wait status if reaped.
  std::optional<int> kill(int signo, std::chrono::milliseconds timeout);

 private:
  pid_t pid_ = -1;
  std::optional<int> status_;
};

// The first executable called `name` on PATH, then in the given fallback directories; "" if none.
std::string find_program(const std::string& name,
                         const std::vector<std::string>& fallback_dirs = {"/usr/bin", "/usr/sbin"});

// Runs a program to completion (at most `timeout`, then SIGKILL); returns its exit code, or -1.
int run_program(const std::vector<std::string>& argv, std::chrono::milliseconds timeout);

}  // namespace station::test_support
