// stationctl's online commands: they talk to a running stationd over its control socket.
#pragma once

#include <chrono>
#include <ostream>
#include <string>

#include <nlohmann/json.hpp>

#include "daemon/command.h"

namespace station::daemon {

// How long stationctl waits for stationd's reply to a job: a measurement of up to 64 profiles, a
// calibration, a snapshot, a reload that reopens the devices (each waits for the job before it).
inline constexpr std::chrono::seconds kJobReplyTimeout{150};

// The control socket's measure request (docs/operations.md), with the part id if not empty.
nlohmann::json measure_request(const std::string& part_id);

// $STATIOND_SOCKET if set, else /run/stationd/control.sock (the unit's RuntimeDirectory).
std::string default_control_socket();

// `stationctl status|snapshot|reload`.
Command add_status_command(CLI::App& parent);
Command add_snapshot_command(CLI::App& parent);
Command add_reload_command(CLI::App& parent);

// The online forms of `measure` (no --calib/--images) and `calibrate` (no --points/--images).
// Exit status: 0 done, 3 a measurement without a valid result, 1 the daemon refused or failed
// (its reason printed), 2 bad options.
int run_online_measure(const std::string& socket, const std::string& part_id, bool json,
                       std::ostream& out, std::ostream& err);
int run_online_calibrate(const std::string& socket, bool dry_run, bool force, bool json,
                         std::ostream& out, std::ostream& err);

}  // namespace station::daemon
