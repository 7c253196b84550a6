// Every exception type of the project is a station::Error with its own code, and keeps its
// message: a caller can catch the base and branch on the code (daemon/stationctl_main.cpp).
#include <gtest/gtest.h>

#include <string>

#include "calib/error.h"
#include "calib/target_detect.h"
#include "core/error.h"
#include "daemon/command.h"
#include "daemon/config.h"
#include "daemon/control_socket.h"
#include "daemon/modbus_server.h"
#include "daemon/result_store.h"
#include "drivers/error.h"
#include "measure/error.h"
#include "sim/error.h"

namespace station {
namespace {

// Thrown as `thrown`, caught as station::Error: the code and the message.
template <typename E>
void expect_error(const E& thrown, ErrorCode code, const std::string& message) {
  try {
    throw thrown;
  } catch (const Error& e) {
    EXPECT_EQ(e.code(), code) << to_string(e.code());
    EXPECT_EQ(std::string(e.what()), message);
    return;
  }
  ADD_FAILURE() << "not caught as station::Error";
}

TEST(Error, ModuleErrorsAreStationErrorsWithTheirCode) {
  expect_error(calib::CalibError("points.csv: too few points"), ErrorCode::kCalib,
               "points.csv: too few points");
  expect_error(measure::MeasureError("left.png: not a Mono image"), ErrorCode::kMeasure,
               "left.png: not a Mono image");
  expect_error(sim::SimError("rig.yaml: no cameras"), ErrorCode::kSim, "rig.yaml: no cameras");
  expect_error(calib::TargetDetectionError(calib::DetectionFailure::kNoTarget, "left: no target",
                                           calib::DetectionResult{}, cv::Mat()),
               ErrorCode::kCalib, "left: no target");
}

TEST(Error, DeviceErrorKeepsItsKindAndDevice) {
  const drivers::DeviceError error(drivers::ErrorKind::kTimeout, "sim:left", "no frame in 1000 ms");
  expect_error(error, ErrorCode::kDevice, "sim:left: no frame in 1000 ms");
  try {
    throw error;
  } catch (const Error& e) {
    const auto* device = dynamic_cast<const drivers::DeviceError*>(&e);
    ASSERT_NE(device, nullptr);
    EXPECT_EQ(device->kind(), drivers::ErrorKind::kTimeout);
    EXPECT_EQ(device->device(), "sim:left");
  }
}

TEST(Error, DaemonErrorsAreStationErrorsWithTheirCode) {
  expect_error(daemon::ConfigError("a.toml:1:1: bad"), ErrorCode::kConfig, "a.toml:1:1: bad");
  expect_error(daemon::StoreError("results.db: locked"), ErrorCode::kStore, "results.db: locked");
  expect_error(daemon::PlcError("Modbus TCP: port in use"), ErrorCode::kPlc,
               "Modbus TCP: port in use");
  expect_error(daemon::ControlError("cannot connect"), ErrorCode::kControl, "cannot connect");
  expect_error(daemon::UsageError("--nominal 'x'"), ErrorCode::kUsage, "--nominal 'x'");
}

TEST(Error, CodesHaveDistinctNames) {
  const ErrorCode codes[] = {ErrorCode::kCalib,  ErrorCode::kMeasure, ErrorCode::kSim,
                             ErrorCode::kDevice, ErrorCode::kConfig,  ErrorCode::kStore,
                             ErrorCode::kPlc,    ErrorCode::kControl, ErrorCode::kUsage};
  for (ErrorCode a : codes) {
    EXPECT_NE(to_string(a), "unknown");
    for (ErrorCode b : codes) {
      if (a != b) {
        EXPECT_NE(to_string(a), to_string(b));
      }
    }
  }
}

}  // namespace
}  // namespace station
