// The PLC register map (docs/register-map.md): addresses, bits, fault codes and result encoding.
#pragma once

#include <cstdint>
#include <limits>
#include <string_view>

#include "measure/result.h"

namespace station::daemon {

// 0-based protocol addresses. The PLC writes the control block; the station writes the status
// block, readable as holding registers (FC 3) and as input registers (FC 4).
inline constexpr int kControlAddress = 0, kControlCount = 3, kStatusAddress = 100,
                     kStatusCount = 18;

// One name per register, so that code and docs/register-map.md say the same thing.
namespace reg {
inline constexpr int kControlWord = 0;      // control bits
inline constexpr int kPartId = 1;           // uint32, high word first (1-2)
inline constexpr int kStatusWord = 100;     // status bits
inline constexpr int kHeartbeat = 101;      // +1 each second, wraps
inline constexpr int kFaultCode = 102;      // FaultCode
inline constexpr int kMeasurementId = 103;  // uint32 (103-104)
inline constexpr int kResultPartId = 105;   // uint32 (105-106), the part id of this result
inline constexpr int kDiameterUm = 107;     // int32 (107-108)
inline constexpr int kUncertaintyUm = 109;  // int32 (109-110)
inline constexpr int kDecision = 111;       // decision_code()
inline constexpr int kDiameterMm = 112;     // float32 (112-113), FloatWordOrder
inline constexpr int kPointsUsed = 114;     // saturating at 65535
inline constexpr int kCycleTime = 115;      // 0.1 ms, saturating at 65535
inline constexpr int kMajorAxisUm = 116;    // int32 (116-117)
}  // namespace reg

// The first register that encode_result writes and how many it writes (103..117).
inline constexpr int kResultAddress = reg::kMeasurementId;
inline constexpr int kResultCount = kStatusAddress + kStatusCount - kResultAddress;

namespace control_bits {
inline constexpr std::uint16_t kTriggerEnable = 1 << 0, kTrigger = 1 << 1, kResultAck = 1 << 2,
                               kClearFault = 1 << 3;
}  // namespace control_bits

namespace status_bits {
inline constexpr std::uint16_t kOnline = 1 << 0, kTriggerReady = 1 << 1, kTriggerAck = 1 << 2,
                               kBusy = 1 << 3, kResultValid = 1 << 4, kResultPass = 1 << 5,
                               kFault = 1 << 6, kCalibrated = 1 << 7, kResultOneCamera = 1 << 8;
}  // namespace status_bits

enum class FaultCode : std::uint16_t {
  kNone = 0,
  kCameraDisconnected = 1,
  kCameraTimeout = 2,  // no frames
  kCaptureDesync = 3,  // repeated
  kLaser = 4,
  kResultStore = 5,    // cannot commit
  kConfiguration = 6,  // a device refused its settings
  kInternal = 9,
};

// "none", "camera-disconnected", "camera-timeout", "capture-desync", "laser", "result-store",
// "configuration", "internal".
std::string_view to_string(FaultCode code);
// What a technician does about it, in one sentence (for logs and stationctl status).
std::string_view remedy(FaultCode code);

// Register 111: 0 none (no result yet), 1 pass, 2 fail low, 3 fail high, 4 invalid.
inline constexpr std::uint16_t kDecisionNone = 0;
std::uint16_t decision_code(measure::Decision decision);

// Word order of the float32 mirror: ABCD puts the high word first, CDAB the low word first.
enum class FloatWordOrder { kABCD, kCDAB };

// The Gocator convention for a 32-bit value that is not a valid measurement.
inline constexpr std::int32_t kInvalidInt32 = std::numeric_limits<std::int32_t>::min();

// mm to um rounded to nearest (std::llround); kInvalidInt32 for NaN, infinity or a value whose
// rounded micrometres do not fit in an int32 other than kInvalidInt32 itself.
std::int32_t to_micrometres(double mm);

// 32-bit values in two registers, high word first.
void put_u32(std::uint32_t value, std::uint16_t* two);
std::uint32_t get_u32(const std::uint16_t* two);
// A float32 in two registers in the given word order.
void put_float(float value, FloatWordOrder order, std::uint16_t* two);
float get_float(const std::uint16_t* two, FloatWordOrder order);

// Writes registers 103..117 (kResultCount values) for a result; part_id is the numeric part id
// echoed. An invalid result (decision invalid) shows no number that looks valid: its diameter,
// uncertainty and major axis are 0x80000000 and its float diameter NaN.
void encode_result(const measure::Result& r, std::uint32_t part_id, FloatWordOrder order,
                   std::uint16_t* regs103);

// The result registers before the first result: id 0, part 0, every measured value invalid,
// decision 0 (none).
void encode_no_result(FloatWordOrder order, std::uint16_t* regs103);

}  // namespace station::daemon
