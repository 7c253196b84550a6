// Shared by the daemon tests that run the stationctl and station-sim binaries: one command's exit
// status, standard output and standard error, and a scratch directory per test process.
#pragma once

#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>

#include <gtest/gtest.h>

namespace station::test_support {

struct CommandResult {
  int status = -1;  // the exit status; -1 if the command could not run or was killed
  std::string out, err;
};

// Runs `command` with /bin/sh; stderr goes through a file of this process (CTest runs test
// processes in parallel).
inline CommandResult run_command(const std::string& command) {
  const std::string err_file =
      ::testing::TempDir() + "/station_command_err_" + std::to_string(getpid()) + ".txt";
  FILE* p = popen((command + " 2>" + err_file).c_str(), "r");
  CommandResult r;
  if (!p) return r;
  char buf[4096];
  while (size_t k = fread(buf, 1, sizeof buf, p)) r.out.append(buf, k);
  const int st = pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  std::ifstream e(err_file);
  r.err.assign(std::istreambuf_iterator<char>(e), {});
  return r;
}

// A new directory under the system's temporary directory, named prefix_XXXXXX; empty on failure.
inline std::string make_temp_dir(const std::string& prefix) {
  std::string pattern = (std::filesystem::temp_directory_path() / (prefix + "_XXXXXX")).string();
  return mkdtemp(pattern.data()) ? pattern : std::string();
}

}  // namespace station::test_support
