// The PLC register map: fault code names, the decision code and the result encoding.
#include "daemon/plc_registers.h"

#include <bit>
#include <cmath>

namespace station::daemon {

std::string_view to_string(FaultCode code) {
  switch (code) {
    case FaultCode::kNone:
      return "none";
    case FaultCode::kCameraDisconnected:
      return "camera-disconnected";
    case FaultCode::kCameraTimeout:
      return "camera-timeout";
    case FaultCode::kCaptureDesync:
      return "capture-desync";
    case FaultCode::kLaser:
      return "laser";
    case FaultCode::kResultStore:
      return "result-store";
    case FaultCode::kConfiguration:
      return "configuration";
    case FaultCode::kInternal:
      return "internal";
  }
  return "internal";
}

std::string_view remedy(FaultCode code) {
  switch (code) {
    case FaultCode::kNone:
      return "nothing to do";
    case FaultCode::kCameraDisconnected:
      return "check the camera's cable, power and network link (or USB port), then clear the "
             "fault";
    case FaultCode::kCameraTimeout:
      return "the camera is connected but sends no frames: check the trigger wiring and the "
             "exposure settings, then clear the fault";
    case FaultCode::kCaptureDesync:
      return "the two cameras' frames repeatedly did not belong together: check the trigger "
             "wiring to both cameras and the network load, then clear the fault";
    case FaultCode::kLaser:
      return "check the laser's power, its enable line and interlock, then clear the fault";
    case FaultCode::kResultStore:
      return "results cannot be saved: check free space and permissions of the state directory "
             "(/var/lib/stationd), then clear the fault";
    case FaultCode::kConfiguration:
      return "a device refused its settings: read the station's log for the setting, correct "
             "the configuration and reload";
    case FaultCode::kInternal:
      return "an internal error: save the station's log, restart the service and report it";
  }
  return "an internal error: save the station's log, restart the service and report it";
}

std::uint16_t decision_code(measure::Decision decision) {
  switch (decision) {
    case measure::Decision::kPass:
      return 1;
    case measure::Decision::kFailLow:
      return 2;
    case measure::Decision::kFailHigh:
      return 3;
    case measure::Decision::kInvalid:
      return 4;
  }
  return 4;
}

std::int32_t to_micrometres(double mm) {
  const double um = mm * 1000.0;
  // Checked before rounding: std::llround of a value beyond long long is unspecified, and a value
  // that rounds to INT32_MIN would read as the invalid marker.
  if (!(um > -2147483647.5 && um < 2147483647.5)) return kInvalidInt32;
  return static_cast<std::int32_t>(std::llround(um));
}

void put_u32(std::uint32_t value, std::uint16_t* two) {
  two[0] = static_cast<std::uint16_t>(value >> 16);
  two[1] = static_cast<std::uint16_t>(value & 0xFFFFu);
}

std::uint32_t get_u32(const std::uint16_t* two) {
  return (static_cast<std::uint32_t>(two[0]) << 16) | two[1];
}

void put_float(float value, FloatWordOrder order, std::uint16_t* two) {
  const auto bits = std::bit_cast<std::uint32_t>(value);
  const auto high = static_cast<std::uint16_t>(bits >> 16);
  const auto low = static_cast<std::uint16_t>(bits & 0xFFFFu);
  two[0] = order == FloatWordOrder::kABCD ? high : low;
  two[1] = order == FloatWordOrder::kABCD ? low : high;
}

float get_float(const std::uint16_t* two, FloatWordOrder order) {
  const std::uint16_t high = order == FloatWordOrder::kABCD ? two[0] : two[1];
  const std::uint16_t low = order == FloatWordOrder::kABCD ? two[1] : two[0];
  return std::bit_cast<float>((static_cast<std::uint32_t>(high) << 16) | low);
}

namespace {

std::uint16_t saturate_u16(double value) {
  if (!(value > 0.0)) return 0;  // also NaN
  if (value >= 65535.0) return 65535;
  return static_cast<std::uint16_t>(std::llround(value));
}

void put_i32(std::int32_t value, std::uint16_t* two) {
  put_u32(static_cast<std::uint32_t>(value), two);
}

}  // namespace

void encode_result(const measure::Result& r, std::uint32_t part_id, FloatWordOrder order,
                   std::uint16_t* regs103) {
  auto at = [regs103](int address) { return regs103 + (address - kResultAddress); };
  const bool valid = r.valid();
  const std::int32_t diameter_um = valid ? to_micrometres(r.diameter_mm) : kInvalidInt32;
  put_u32(static_cast<std::uint32_t>(r.measurement_id), at(reg::kMeasurementId));
  put_u32(part_id, at(reg::kResultPartId));
  put_i32(diameter_um, at(reg::kDiameterUm));
  put_i32(valid ? to_micrometres(r.uncertainty_mm) : kInvalidInt32, at(reg::kUncertaintyUm));
  *at(reg::kDecision) = decision_code(r.decision);
  // The float mirror is invalid exactly when the integer diameter is.
  const float diameter_f = diameter_um == kInvalidInt32 ? std::numeric_limits<float>::quiet_NaN()
                                                        : static_cast<float>(r.diameter_mm);
  put_float(diameter_f, order, at(reg::kDiameterMm));
  *at(reg::kPointsUsed) = saturate_u16(r.n_points);
  *at(reg::kCycleTime) = saturate_u16(r.cycle_time_ms * 10.0);
  put_i32(valid ? to_micrometres(r.major_axis_mm) : kInvalidInt32, at(reg::kMajorAxisUm));
}

void encode_no_result(FloatWordOrder order, std::uint16_t* regs103) {
  measure::Result none = measure::invalid_result("no result yet");
  encode_result(none, 0, order, regs103);
  regs103[reg::kDecision - kResultAddress] = kDecisionNone;
}

}  // namespace station::daemon
