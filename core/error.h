// station::Error: the one base of the project's exceptions, with a code a program can branch on
// and a message (what()) a user can act on: it names the input, what is wrong and what to do.
#pragma once

#include <stdexcept>
#include <string>
#include <string_view>

namespace station {

// Which part of the station refused: one code per error type, so that a catch of station::Error
// can tell them apart without a cast. drivers::DeviceError says more through its ErrorKind.
enum class ErrorCode {
  kCalib,    // calib::CalibError: calibration data, files, degenerate points
  kMeasure,  // measure::MeasureError: images, options or settings of a measurement
  kSim,      // sim::SimError: rig files, simulator options, I/O
  kDevice,   // drivers::DeviceError: a camera, laser or trigger output
  kConfig,   // daemon::ConfigError: stationd's configuration file or a --set override
  kStore,    // daemon::StoreError: the result database
  kPlc,      // daemon::PlcError: the Modbus TCP or RTU server
  kControl,  // daemon::ControlError: the control socket, or stationd refused a request
  kUsage,    // daemon::UsageError: a stationctl option
};

constexpr std::string_view to_string(ErrorCode code) {
  switch (code) {
    case ErrorCode::kCalib:
      return "calib";
    case ErrorCode::kMeasure:
      return "measure";
    case ErrorCode::kSim:
      return "sim";
    case ErrorCode::kDevice:
      return "device";
    case ErrorCode::kConfig:
      return "config";
    case ErrorCode::kStore:
      return "store";
    case ErrorCode::kPlc:
      return "plc";
    case ErrorCode::kControl:
      return "control";
    case ErrorCode::kUsage:
      return "usage";
  }
  return "unknown";
}

class Error : public std::runtime_error {
 public:
  Error(ErrorCode code, const std::string& message) : std::runtime_error(message), code_(code) {}

  ErrorCode code() const noexcept { return code_; }

 private:
  ErrorCode code_;
};

}  // namespace station
