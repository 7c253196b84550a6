// Checks of the control socket's requests (daemon/control_request.h).
#include "daemon/control_request.h"

namespace station::daemon {

std::variant<ControlRequest, std::string> check_control_request(const nlohmann::json& request) {
  if (!request.is_object() || !request.contains("command") || !request["command"].is_string()) {
    return std::string(
        "a request is a JSON object with a \"command\" string: status, measure, calibrate, "
        "snapshot or reload");
  }
  ControlRequest checked;
  checked.args = request;
  const std::string command = request["command"].get<std::string>();
  if (command == "status") return checked;
  if (command == "measure") {
    checked.command = ControlCommand::kMeasure;
    if (request.contains("part_id")) {
      if (!request["part_id"].is_string() || request["part_id"].get<std::string>().size() > 64) {
        return std::string("part_id must be a string of at most 64 characters");
      }
      checked.part_id = request["part_id"].get<std::string>();
    }
    return checked;
  }
  // The commands that change something: their options first, then the name.
  for (const char* key : {"dry_run", "force"}) {
    if (request.contains(key) && !request[key].is_boolean()) {
      return std::string(key) + " must be true or false";
    }
  }
  if (request.contains("dir") && !request["dir"].is_string()) {
    return std::string("dir must be a string: the directory stationd writes the frames into");
  }
  if (command == "calibrate") {
    checked.command = ControlCommand::kCalibrate;
  } else if (command == "snapshot") {
    checked.command = ControlCommand::kSnapshot;
  } else if (command == "reload") {
    checked.command = ControlCommand::kReload;
  } else {
    return "unknown command '" + command + "'; known: status, measure, calibrate, snapshot, reload";
  }
  return checked;
}

}  // namespace station::daemon
