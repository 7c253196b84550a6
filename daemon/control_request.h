// The control socket's requests as stationd understands them (docs/operations.md lists them):
// checked once here, for the station and for the control fuzz target (fuzz/fuzz_control.cpp).
#pragma once

#include <string>
#include <variant>

#include <nlohmann/json.hpp>

namespace station::daemon {

enum class ControlCommand { kStatus, kMeasure, kCalibrate, kSnapshot, kReload };

struct ControlRequest {
  ControlCommand command = ControlCommand::kStatus;
  std::string part_id;  // measure: the part id given, or empty
  nlohmann::json args;  // the request as sent (calibrate's dry_run and force, snapshot's dir)
};

// The request, or the message that says what is wrong with it and what is accepted: not an
// object with a "command" string, a part_id that is not a string of at most 64 characters,
// dry_run or force not a boolean, dir not a string, an unknown command.
std::variant<ControlRequest, std::string> check_control_request(const nlohmann::json& request);

}  // namespace station::daemon
