// check_control_request: what the control socket accepts, and the message for what it does not.
#include <string>
#include <variant>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "daemon/control_request.h"

namespace station::daemon {
namespace {

using nlohmann::json;

std::string problem(const json& request) {
  const auto checked = check_control_request(request);
  const auto* message = std::get_if<std::string>(&checked);
  return message ? *message : std::string();
}

ControlRequest accepted(const json& request) {
  const auto checked = check_control_request(request);
  if (const auto* message = std::get_if<std::string>(&checked)) {
    ADD_FAILURE() << request.dump() << " refused: " << *message;
    return {};
  }
  return std::get<ControlRequest>(checked);
}

TEST(ControlRequest, EachCommandIsRecognisedWithItsOptions) {
  EXPECT_EQ(accepted({{"command", "status"}}).command, ControlCommand::kStatus);
  const ControlRequest measure = accepted({{"command", "measure"}, {"part_id", "A-17"}});
  EXPECT_EQ(measure.command, ControlCommand::kMeasure);
  EXPECT_EQ(measure.part_id, "A-17");
  EXPECT_EQ(accepted({{"command", "measure"}}).part_id, "");
  const ControlRequest calibrate =
      accepted({{"command", "calibrate"}, {"dry_run", true}, {"force", false}});
  EXPECT_EQ(calibrate.command, ControlCommand::kCalibrate);
  EXPECT_EQ(calibrate.args.value("dry_run", false), true);
  const ControlRequest snapshot = accepted({{"command", "snapshot"}, {"dir", "/tmp/frames"}});
  EXPECT_EQ(snapshot.command, ControlCommand::kSnapshot);
  EXPECT_EQ(snapshot.args["dir"], "/tmp/frames");
  EXPECT_EQ(accepted({{"command", "reload"}}).command, ControlCommand::kReload);
}

TEST(ControlRequest, WhatIsWrongIsNamed) {
  const std::string shape = "a request is a JSON object with a \"command\" string";
  for (const json& bad : {json(nullptr), json::array({"status"}), json("status"),
                          json{{"cmd", "status"}}, json{{"command", 3}}}) {
    EXPECT_NE(problem(bad).find(shape), std::string::npos) << bad.dump();
  }
  EXPECT_EQ(problem({{"command", "measure"}, {"part_id", 17}}),
            "part_id must be a string of at most 64 characters");
  EXPECT_EQ(problem({{"command", "measure"}, {"part_id", std::string(65, 'x')}}),
            "part_id must be a string of at most 64 characters");
  EXPECT_EQ(problem({{"command", "measure"}, {"part_id", std::string(64, 'x')}}), "");
  EXPECT_EQ(problem({{"command", "calibrate"}, {"dry_run", "yes"}}),
            "dry_run must be true or false");
  EXPECT_EQ(problem({{"command", "calibrate"}, {"force", 1}}), "force must be true or false");
  EXPECT_EQ(problem({{"command", "snapshot"}, {"dir", 5}}),
            "dir must be a string: the directory stationd writes the frames into");
  EXPECT_EQ(problem({{"command", "explode"}}),
            "unknown command 'explode'; known: status, measure, calibrate, snapshot, reload");
  // The options of the commands that change something are checked before the name, so that a
  // misspelt command with a bad option is told about the option first, as before.
  EXPECT_EQ(problem({{"command", "explode"}, {"force", "no"}}), "force must be true or false");
  // status and measure take no such options: they are not checked there.
  EXPECT_EQ(problem({{"command", "status"}, {"force", "no"}}), "");
  EXPECT_EQ(problem({{"command", "measure"}, {"dir", 5}}), "");
}

}  // namespace
}  // namespace station::daemon
