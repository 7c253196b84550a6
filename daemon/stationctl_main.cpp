// stationctl: the maintenance and offline tool of the station; one file per subcommand.
#include <exception>
#include <iostream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

#include "core/error.h"
#include "daemon/cmd_calibrate.h"
#include "daemon/cmd_history.h"
#include "daemon/cmd_measure.h"
#include "daemon/cmd_online.h"
#include "daemon/cmd_study.h"
#include "daemon/cmd_triangulate.h"
#include "daemon/command.h"

namespace {

using station::ErrorCode;
using station::daemon::kExitFailure;
using station::daemon::kExitUsage;

// The exit status of an error that reached main (docs/operations.md, "Exit codes"): the user's
// options, files and data give 2, stationd's refusal 1; -1 for the other codes, which are
// reported as unexpected (1), as any other exception.
int exit_status(ErrorCode code) {
  switch (code) {
    case ErrorCode::kCalib:
    case ErrorCode::kMeasure:
    case ErrorCode::kUsage:
      return kExitUsage;
    case ErrorCode::kControl:
      return kExitFailure;
    case ErrorCode::kSim:
    case ErrorCode::kDevice:
    case ErrorCode::kConfig:
    case ErrorCode::kStore:
    case ErrorCode::kPlc:
      break;
  }
  return -1;
}

int run(int argc, char** argv) {
  CLI::App app{
      "stationctl: talk to stationd (status, measure, calibrate, snapshot, reload, history, "
      "study), and calibrate, triangulate, measure and study offline from files",
      "stationctl"};
  app.set_version_flag("--version", STATION_VERSION);
  app.require_subcommand(1);
  app.footer(
      "Run 'stationctl <command> --help' for a command's options.\n"
      "Exit status: 0 done; 1 unexpected failure, or stationd refused; 2 bad options, files or\n"
      "data (the message names them); 3 measure, study: no valid result; 4 the result was\n"
      "printed and saved, but a side output (--overlay, --report, study's charts) could not be\n"
      "written; 5 study: the gauge is not capable (Cg, Cgk or resolution below the limit).");
  const std::vector<station::daemon::Command> commands = {
      station::daemon::add_calibrate_command(app), station::daemon::add_triangulate_command(app),
      station::daemon::add_measure_command(app),   station::daemon::add_history_command(app),
      station::daemon::add_status_command(app),    station::daemon::add_snapshot_command(app),
      station::daemon::add_reload_command(app),    station::daemon::add_study_command(app),
  };

  // CLI11 reports an unknown command as "a subcommand is required"; name it instead.
  if (argc > 1 && argv[1][0] != '-') {
    std::string names;
    bool known = false;
    for (const auto& command : commands) {
      known = known || command.app->get_name() == argv[1];
      names += (names.empty() ? "" : ", ") + command.app->get_name();
    }
    if (!known) {
      std::cerr << "stationctl: unknown command '" << argv[1] << "'; choose one of " << names
                << " (see stationctl --help)\n";
      return kExitUsage;
    }
  }

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    // --help and --version arrive as "errors" with exit code 0; CLI11 prints them to stdout.
    if (e.get_exit_code() == 0) return app.exit(e);
    // Scripts rely on 2 for every usage error, whatever CLI11's own code for it is.
    std::cerr << "stationctl: " << e.what() << " (see stationctl --help)\n";
    return kExitUsage;
  }

  for (const auto& command : commands) {
    if (command.app->parsed()) return command.run(std::cout, std::cerr);
  }
  std::cerr << "stationctl: no command given (see stationctl --help)\n";
  return kExitUsage;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    return run(argc, argv);
  } catch (const station::Error& e) {
    const int status = exit_status(e.code());
    std::cerr << "stationctl: " << (status < 0 ? "unexpected error: " : "") << e.what() << "\n";
    return status < 0 ? kExitFailure : status;
  } catch (const std::exception& e) {
    std::cerr << "stationctl: unexpected error: " << e.what() << "\n";
    return kExitFailure;
  } catch (...) {
    std::cerr << "stationctl: unexpected error of unknown type\n";
    return kExitFailure;
  }
}
