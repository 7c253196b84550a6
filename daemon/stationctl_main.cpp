// stationctl: the maintenance and offline tool of the station; one file per subcommand.
#include <exception>
#include <iostream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

#include "calib/error.h"
#include "daemon/cmd_calibrate.h"
#include "daemon/cmd_history.h"
#include "daemon/cmd_measure.h"
#include "daemon/cmd_online.h"
#include "daemon/cmd_triangulate.h"
#include "daemon/command.h"
#include "daemon/control_socket.h"
#include "measure/error.h"

namespace {

using station::daemon::kExitFailure;
using station::daemon::kExitUsage;

int run(int argc, char** argv) {
  CLI::App app{
      "stationctl: talk to stationd (status, measure, calibrate, snapshot, reload, history), and "
      "calibrate, triangulate and measure offline from files",
      "stationctl"};
  app.set_version_flag("--version", STATION_VERSION);
  app.require_subcommand(1);
  app.footer(
      "Run 'stationctl <command> --help' for a command's options.\n"
      "Exit status: 0 done; 1 unexpected failure, or stationd refused; 2 bad options, files or\n"
      "data (the message names them); 3 measure: no valid result; 4 the result was printed and\n"
      "saved, but a side output (--overlay, --report) could not be written.");
  const std::vector<station::daemon::Command> commands = {
      station::daemon::add_calibrate_command(app), station::daemon::add_triangulate_command(app),
      station::daemon::add_measure_command(app),   station::daemon::add_history_command(app),
      station::daemon::add_status_command(app),    station::daemon::add_snapshot_command(app),
      station::daemon::add_reload_command(app),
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
  } catch (const station::calib::CalibError& e) {
    std::cerr << "stationctl: " << e.what() << "\n";
    return kExitUsage;
  } catch (const station::measure::MeasureError& e) {
    std::cerr << "stationctl: " << e.what() << "\n";
    return kExitUsage;
  } catch (const station::daemon::ControlError& e) {
    std::cerr << "stationctl: " << e.what() << "\n";
    return kExitFailure;
  } catch (const station::daemon::UsageError& e) {
    std::cerr << "stationctl: " << e.what() << "\n";
    return kExitUsage;
  } catch (const std::exception& e) {
    std::cerr << "stationctl: unexpected error: " << e.what() << "\n";
    return kExitFailure;
  } catch (...) {
    std::cerr << "stationctl: unexpected error of unknown type\n";
    return kExitFailure;
  }
}
