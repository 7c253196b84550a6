// A stationctl subcommand as main sees it: its CLI11 node, what running it does, the exit codes.
#pragma once

#include <functional>
#include <ostream>
#include <stdexcept>

namespace CLI {
class App;
}  // namespace CLI

namespace station::daemon {

// Exit statuses of stationctl. Scripts on the line only need to tell these three apart.
inline constexpr int kExitOk = 0;
inline constexpr int kExitFailure = 1;  // unexpected: a bug or the system, not the input
inline constexpr int kExitUsage = 2;    // the user can fix it: options, files, data

// An option value the user got wrong; main prints it and exits with kExitUsage. Errors in data
// and files come as calib::CalibError and get the same treatment.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// One subcommand. Each command file has an add_<name>_command(CLI::App&) that declares the
// options on a new subcommand and returns this; main runs the one that was parsed.
struct Command {
  CLI::App* app = nullptr;  // owned by the parent App
  std::function<int(std::ostream& out, std::ostream& err)> run;
};

}  // namespace station::daemon
