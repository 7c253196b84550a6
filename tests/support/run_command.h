// Runs a shell command for a test, with a time limit, and keeps its exit status, standard output
// and standard error apart.
#pragma once

#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <string>

#include <gtest/gtest.h>

#include "tests/support/files.h"

namespace station::test_support {

struct CommandResult {
  int status = -1;  // exit status; -1 when killed (by the time limit too: `timeout` exits 124)
  std::string out, err;
};

// `s` quoted for /bin/sh.
inline std::string shell_quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

// Runs `command` under /bin/sh, for at most `timeout` (coreutils timeout, then SIGKILL). stderr
// goes through a file of its own, so that commands may run from several threads and test
// processes at once.
inline CommandResult run_command(const std::string& command,
                                 std::chrono::seconds timeout = std::chrono::seconds(120)) {
  static std::atomic<int> counter{0};
  const std::string err_file = (std::filesystem::path(::testing::TempDir()) /
                                ("station_command_err_" + std::to_string(::getpid()) + "_" +
                                 std::to_string(counter++) + ".txt"))
                                   .string();
  const std::string line = "timeout -k 5 " + std::to_string(timeout.count()) + " sh -c " +
                           shell_quote(command) + " 2>" + shell_quote(err_file);
  CommandResult r;
  FILE* p = ::popen(line.c_str(), "r");
  if (!p) return r;
  char buf[4096];
  while (const std::size_t k = std::fread(buf, 1, sizeof buf, p)) r.out.append(buf, k);
  const int st = ::pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  r.err = read_text(err_file);
  std::filesystem::remove(err_file);
  return r;
}

inline std::string describe(const CommandResult& r) {
  return "exit " + std::to_string(r.status) + "\n--- stdout\n" + r.out + "--- stderr\n" + r.err;
}

}  // namespace station::test_support
