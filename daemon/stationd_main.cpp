// stationd: the inspection station as a service (systemd Type=notify) that a PLC drives over
// Modbus; see docs/operations.md and docs/register-map.md.
#include <pthread.h>
#include <signal.h>

#include <cstdio>
#include <exception>
#include <string>
#include <thread>
#include <vector>

#include <CLI/CLI.hpp>

#include "daemon/config.h"
#include "daemon/log.h"
#include "daemon/station.h"

namespace {

using station::daemon::Priority;

// Signals go to one thread that waits for them (sigwait), so that the handlers' work is ordinary
// code: SIGTERM and SIGINT stop the station, SIGHUP reloads.
void block_signals(sigset_t* set) {
  sigemptyset(set);
  sigaddset(set, SIGTERM);
  sigaddset(set, SIGINT);
  sigaddset(set, SIGHUP);
  pthread_sigmask(SIG_BLOCK, set, nullptr);
  // A PLC or stationctl that goes away mid-reply must not kill the daemon.
  signal(SIGPIPE, SIG_IGN);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"stationd: the stereo laser-line inspection station's service"};
  std::string config_path;
  std::vector<std::string> overrides;
  app.add_option("--config", config_path,
                 "configuration file (TOML), e.g. /etc/stationd/stationd.toml")
      ->required();
  app.add_option("--set", overrides,
                 "override one key, section.key=value (repeatable), e.g. --set plc.tcp_port=1502");
  app.set_version_flag("--version", std::string("stationd ") + STATION_VERSION);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : station::daemon::kStationExitConfig;
  }

  station::daemon::Config config;
  try {
    config = station::daemon::load_config(config_path, overrides);
  } catch (const std::exception& e) {
    station::daemon::log(Priority::kErr, std::string("stationd: ") + e.what());
    return station::daemon::kStationExitConfig;
  }

  sigset_t signals;
  block_signals(&signals);  // Before any thread starts: they all inherit the mask.

  std::unique_ptr<station::daemon::Station> station;
  try {
    station = std::make_unique<station::daemon::Station>(std::move(config), overrides);
  } catch (const std::exception& e) {
    station::daemon::log(Priority::kErr, std::string("stationd: cannot start: ") + e.what());
    return station::daemon::kStationExitFailure;
  }

  std::jthread signal_thread([&] {
    for (;;) {
      int signal_number = 0;
      if (sigwait(&signals, &signal_number) != 0) continue;
      if (signal_number == SIGHUP) {
        station->request_reload();
        continue;
      }
      station::daemon::log(Priority::kNotice, std::string("stationd: ") +
                                                  (signal_number == SIGINT ? "SIGINT" : "SIGTERM") +
                                                  ", stopping");
      station->request_stop();
      return;
    }
  });

  int status = station::daemon::kStationExitFailure;
  try {
    status = station->run();
  } catch (const std::exception& e) {
    station::daemon::log(Priority::kErr, std::string("stationd: ") + e.what());
  }
  // The loop ended by itself (an error) or by a signal; the signal thread may still wait.
  if (signal_thread.joinable()) {
    pthread_kill(signal_thread.native_handle(), SIGTERM);
    signal_thread.join();
  }
  station.reset();
  return status;
}
