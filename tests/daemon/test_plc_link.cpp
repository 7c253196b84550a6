// PlcLink and the register encoding: the handshake step by step, refusals, encoding, consistency.
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <limits>
#include <set>
#include <stdexcept>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "daemon/plc_link.h"
#include "daemon/plc_registers.h"

namespace station::daemon {
namespace {

using measure::Decision;
using measure::Result;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

// Index of a status register in status_block() / a read of 100..117.
constexpr int at(int address) { return address - kStatusAddress; }

// The example result of docs/register-map.md.
Result example_result() {
  Result r;
  r.diameter_mm = 101.417;
  r.uncertainty_mm = 0.0046;  // 4.6 um, rounds to 5
  r.major_axis_mm = 101.5;
  r.n_points = 812;
  r.cycle_time_ms = 123.44;  // 1234.4 tenths, rounds to 1234
  r.decision = Decision::kPass;
  r.measurement_id = 42;
  return r;
}

TEST(PlcRegisters, MicrometresRoundToNearestAndMarkInvalid) {
  EXPECT_EQ(to_micrometres(101.417), 101417);
  EXPECT_EQ(to_micrometres(12.3456), 12346);
  EXPECT_EQ(to_micrometres(12.3454), 12345);
  // 2.0625 and its half micrometre are exact in binary: llround rounds half away from zero.
  EXPECT_EQ(to_micrometres(2.0625), 2063);
  EXPECT_EQ(to_micrometres(-2.0625), -2063);
  EXPECT_EQ(to_micrometres(0.0), 0);
  EXPECT_EQ(to_micrometres(kNaN), kInvalidInt32);
  EXPECT_EQ(to_micrometres(kInf), kInvalidInt32);
  EXPECT_EQ(to_micrometres(-kInf), kInvalidInt32);
  EXPECT_EQ(to_micrometres(2147483.647), 2147483647);
  EXPECT_EQ(to_micrometres(-2147483.647), -2147483647);
  EXPECT_EQ(to_micrometres(2147483.648), kInvalidInt32);
  // Would round to INT32_MIN itself, which reads as invalid: so it is invalid.
  EXPECT_EQ(to_micrometres(-2147483.648), kInvalidInt32);
  EXPECT_EQ(to_micrometres(1e300), kInvalidInt32);
  EXPECT_EQ(kInvalidInt32, static_cast<std::int32_t>(0x80000000u));
}

TEST(PlcRegisters, FloatWordOrderIsByteExact) {
  std::uint16_t two[2];
  put_float(2.5f, FloatWordOrder::kABCD, two);
  EXPECT_EQ(two[0], 0x4020);
  EXPECT_EQ(two[1], 0x0000);
  put_float(2.5f, FloatWordOrder::kCDAB, two);
  EXPECT_EQ(two[0], 0x0000);
  EXPECT_EQ(two[1], 0x4020);
  put_float(101.417f, FloatWordOrder::kABCD, two);
  EXPECT_EQ(two[0], 0x42CA);
  EXPECT_EQ(two[1], 0xD581);
  EXPECT_EQ(get_float(two, FloatWordOrder::kABCD), 101.417f);
  put_float(101.417f, FloatWordOrder::kCDAB, two);
  EXPECT_EQ(two[0], 0xD581);
  EXPECT_EQ(two[1], 0x42CA);
  EXPECT_EQ(get_float(two, FloatWordOrder::kCDAB), 101.417f);
}

TEST(PlcRegisters, EncodesAResultInRegisters103To117) {
  std::uint16_t regs[kResultCount];
  ASSERT_EQ(kResultCount, 15);
  encode_result(example_result(), 1234567, FloatWordOrder::kABCD, regs);
  const std::vector<std::uint16_t> expected = {
      0x0000, 0x002A,  // 103-104 measurement id 42
      0x0012, 0xD687,  // 105-106 part id 1234567
      0x0001, 0x8C29,  // 107-108 diameter 101417 um
      0x0000, 0x0005,  // 109-110 uncertainty 5 um
      0x0001,          // 111 pass
      0x42CA, 0xD581,  // 112-113 101.417f, ABCD
      0x032C,          // 114 812 points
      0x04D2,          // 115 1234 tenths of a ms
      0x0001, 0x8C7C,  // 116-117 major axis 101500 um
  };
  EXPECT_EQ(std::vector<std::uint16_t>(regs, regs + kResultCount), expected);

  encode_result(example_result(), 1234567, FloatWordOrder::kCDAB, regs);
  EXPECT_EQ(regs[reg::kDiameterMm - kResultAddress], 0xD581);
  EXPECT_EQ(regs[reg::kDiameterMm - kResultAddress + 1], 0x42CA);
  // Only the float changes with the word order; the int32 values stay high word first.
  EXPECT_EQ(regs[reg::kDiameterUm - kResultAddress], 0x0001);
  EXPECT_EQ(regs[reg::kDiameterUm - kResultAddress + 1], 0x8C29);
}

TEST(PlcRegisters, NegativeValuesAreTwosComplementHighWordFirst) {
  Result r = example_result();
  r.diameter_mm = -1.5;
  r.decision = Decision::kFailLow;
  std::uint16_t regs[kResultCount];
  encode_result(r, 0, FloatWordOrder::kABCD, regs);
  EXPECT_EQ(regs[reg::kDiameterUm - kResultAddress], 0xFFFF);
  EXPECT_EQ(regs[reg::kDiameterUm - kResultAddress + 1], 0xFA24);  // -1500
  EXPECT_EQ(regs[reg::kDecision - kResultAddress], 2);
}

TEST(PlcRegisters, InvalidValuesUseTheInvalidConvention) {
  std::uint16_t regs[kResultCount];
  // A valid result whose uncertainty and major axis are unknown.
  Result r = example_result();
  r.uncertainty_mm = kNaN;
  r.major_axis_mm = kInf;
  encode_result(r, 7, FloatWordOrder::kABCD, regs);
  EXPECT_EQ(regs[reg::kDiameterUm - kResultAddress + 1], 0x8C29);
  EXPECT_EQ(regs[reg::kUncertaintyUm - kResultAddress], 0x8000);
  EXPECT_EQ(regs[reg::kUncertaintyUm - kResultAddress + 1], 0x0000);
  EXPECT_EQ(regs[reg::kMajorAxisUm - kResultAddress], 0x8000);
  EXPECT_EQ(regs[reg::kMajorAxisUm - kResultAddress + 1], 0x0000);

  // An invalid result shows no number that looks valid, even if a diameter was computed.
  r = example_result();
  r.decision = Decision::kInvalid;
  encode_result(r, 7, FloatWordOrder::kCDAB, regs);
  for (int a : {reg::kDiameterUm, reg::kUncertaintyUm, reg::kMajorAxisUm}) {
    EXPECT_EQ(regs[a - kResultAddress], 0x8000) << a;
    EXPECT_EQ(regs[a - kResultAddress + 1], 0x0000) << a;
  }
  EXPECT_EQ(regs[reg::kDecision - kResultAddress], 4);
  EXPECT_EQ(regs[reg::kDiameterMm - kResultAddress], 0x0000);  // quiet NaN 0x7FC00000, CDAB
  EXPECT_EQ(regs[reg::kDiameterMm - kResultAddress + 1], 0x7FC0);
  EXPECT_TRUE(
      std::isnan(get_float(&regs[reg::kDiameterMm - kResultAddress], FloatWordOrder::kCDAB)));
  EXPECT_EQ(regs[reg::kPointsUsed - kResultAddress], 812);  // still reported

  // A diameter beyond int32 micrometres is invalid in the float mirror too.
  r = example_result();
  r.diameter_mm = 3e6;
  encode_result(r, 7, FloatWordOrder::kABCD, regs);
  EXPECT_EQ(regs[reg::kDiameterUm - kResultAddress], 0x8000);
  EXPECT_EQ(regs[reg::kDiameterMm - kResultAddress], 0x7FC0);
}

TEST(PlcRegisters, CountsSaturateAndIdsKeepTheirLow32Bits) {
  std::uint16_t regs[kResultCount];
  Result r = example_result();
  r.n_points = 70000;
  r.cycle_time_ms = 7000.0;  // 70000 tenths
  r.measurement_id = 0x100000005ull;
  encode_result(r, 0xFFFFFFFFu, FloatWordOrder::kABCD, regs);
  EXPECT_EQ(regs[reg::kPointsUsed - kResultAddress], 65535);
  EXPECT_EQ(regs[reg::kCycleTime - kResultAddress], 65535);
  EXPECT_EQ(get_u32(&regs[reg::kMeasurementId - kResultAddress]), 5u);
  EXPECT_EQ(get_u32(&regs[reg::kResultPartId - kResultAddress]), 0xFFFFFFFFu);

  r.n_points = 65535;
  r.cycle_time_ms = 6553.4;
  encode_result(r, 0, FloatWordOrder::kABCD, regs);
  EXPECT_EQ(regs[reg::kPointsUsed - kResultAddress], 65535);
  EXPECT_EQ(regs[reg::kCycleTime - kResultAddress], 65534);

  r.n_points = -3;
  r.cycle_time_ms = kNaN;
  encode_result(r, 0, FloatWordOrder::kABCD, regs);
  EXPECT_EQ(regs[reg::kPointsUsed - kResultAddress], 0);
  EXPECT_EQ(regs[reg::kCycleTime - kResultAddress], 0);
}

TEST(PlcRegisters, NamesAndCodes) {
  EXPECT_EQ(decision_code(Decision::kPass), 1);
  EXPECT_EQ(decision_code(Decision::kFailLow), 2);
  EXPECT_EQ(decision_code(Decision::kFailHigh), 3);
  EXPECT_EQ(decision_code(Decision::kInvalid), 4);
  EXPECT_EQ(to_string(FaultCode::kNone), "none");
  EXPECT_EQ(to_string(FaultCode::kCameraDisconnected), "camera-disconnected");
  EXPECT_EQ(to_string(FaultCode::kCameraTimeout), "camera-timeout");
  EXPECT_EQ(to_string(FaultCode::kCaptureDesync), "capture-desync");
  EXPECT_EQ(to_string(FaultCode::kLaser), "laser");
  EXPECT_EQ(to_string(FaultCode::kResultStore), "result-store");
  EXPECT_EQ(to_string(FaultCode::kConfiguration), "configuration");
  EXPECT_EQ(to_string(FaultCode::kInternal), "internal");
  EXPECT_EQ(static_cast<int>(FaultCode::kInternal), 9);
  EXPECT_NE(remedy(FaultCode::kResultStore).find("state directory"), std::string_view::npos);
}

// A link with a station that accepts every trigger and records the part ids.
class Handshake : public ::testing::Test {
 protected:
  void SetUp() override {
    link.set_trigger_handler([this](std::uint32_t part) {
      parts.push_back(part);
      return accept;
    });
    link.set_clear_fault_handler([this] { ++clears; });
  }
  void write_word(std::uint16_t word) { link.write_control(reg::kControlWord, &word, 1); }
  std::uint16_t status() const { return link.status_block()[at(reg::kStatusWord)]; }

  PlcLink link;
  std::vector<std::uint32_t> parts;
  bool accept = true;
  int clears = 0;
};

TEST_F(Handshake, StepByStepAsInTheRegisterMap) {
  using namespace control_bits;
  // Starting: not online, and no result yet (id 0, invalid values, decision none).
  auto s = link.status_block();
  EXPECT_EQ(s[at(reg::kStatusWord)], 0x0000);
  EXPECT_EQ(get_u32(&s[at(reg::kMeasurementId)]), 0u);
  EXPECT_EQ(get_u32(&s[at(reg::kDiameterUm)]), 0x80000000u);
  EXPECT_EQ(s[at(reg::kDecision)], 0);
  EXPECT_EQ(s[at(reg::kDiameterMm)], 0x7FC0);

  link.set_station(StationState::kReady, true, FaultCode::kNone);
  EXPECT_EQ(status(), 0x0081);  // online, calibrated; trigger enable is off

  write_word(kTriggerEnable);
  EXPECT_EQ(status(), 0x0083);  // + trigger ready

  // Part id and trigger in one write of HR0-2.
  const std::uint16_t block[3] = {kTriggerEnable | kTrigger, 0x0012, 0xD687};
  link.write_control(0, block, 3);
  ASSERT_EQ(parts, std::vector<std::uint32_t>{1234567});
  EXPECT_EQ(link.part_id(), 1234567u);
  EXPECT_EQ(status(), 0x008D);  // online, trigger ack, busy, calibrated
  EXPECT_EQ(link.counters().triggers, 1u);

  link.publish(example_result(), 1234567);
  s = link.status_block();
  EXPECT_EQ(s[at(reg::kStatusWord)], 0x00B5);  // online, ack, valid, pass, calibrated
  EXPECT_EQ(get_u32(&s[at(reg::kMeasurementId)]), 42u);
  EXPECT_EQ(get_u32(&s[at(reg::kResultPartId)]), 1234567u);
  EXPECT_EQ(get_u32(&s[at(reg::kDiameterUm)]), 101417u);
  EXPECT_EQ(s[at(reg::kDecision)], 1);
  EXPECT_EQ(link.counters().results, 1u);

  write_word(kTriggerEnable);   // trigger back to 0
  EXPECT_EQ(status(), 0x00B3);  // ack off, trigger ready again, result still valid

  write_word(kTriggerEnable | kResultAck);
  EXPECT_EQ(status(), 0x0083);  // result valid and pass off
  EXPECT_EQ(link.counters().result_acks, 1u);
  // The result registers keep the last result.
  EXPECT_EQ(get_u32(&link.status_block()[at(reg::kMeasurementId)]), 42u);

  write_word(kTriggerEnable);
  EXPECT_EQ(status(), 0x0083);
  EXPECT_EQ(link.counters().refused_triggers, 0u);
}

TEST_F(Handshake, TriggersWhileNotReadyAreRefusedAndCountedNeverQueued) {
  using namespace control_bits;
  link.set_station(StationState::kReady, true, FaultCode::kNone);

  // Enable off.
  write_word(kTrigger);
  write_word(0);
  EXPECT_EQ(link.counters().refused_triggers, 1u);
  EXPECT_TRUE(parts.empty());
  EXPECT_EQ(status() & status_bits::kTriggerAck, 0);

  // Busy with a measurement started elsewhere.
  write_word(kTriggerEnable);
  link.begin_measurement();
  EXPECT_EQ(status(), 0x0089);  // online, busy, calibrated; not ready
  write_word(kTriggerEnable | kTrigger);
  write_word(kTriggerEnable);
  EXPECT_EQ(link.counters().refused_triggers, 2u);
  link.end_measurement();
  EXPECT_EQ(status(), 0x0083);
  EXPECT_TRUE(parts.empty());  // the refused trigger did not start anything later

  // Not calibrated.
  link.set_station(StationState::kNotCalibrated, false, FaultCode::kNone);
  EXPECT_EQ(status(), 0x0001);
  write_word(kTriggerEnable | kTrigger);
  write_word(kTriggerEnable);
  EXPECT_EQ(link.counters().refused_triggers, 3u);

  // Fault.
  link.set_station(StationState::kFault, true, FaultCode::kCameraTimeout);
  EXPECT_EQ(status(), 0x00C1);  // online, fault, calibrated
  EXPECT_EQ(link.status_block()[at(reg::kFaultCode)], 2);
  write_word(kTriggerEnable | kTrigger);
  write_word(kTriggerEnable);
  EXPECT_EQ(link.counters().refused_triggers, 4u);

  // Starting.
  link.set_station(StationState::kStarting, true, FaultCode::kNone);
  write_word(kTriggerEnable | kTrigger);
  write_word(kTriggerEnable);
  EXPECT_EQ(link.counters().refused_triggers, 5u);

  // The station itself refuses.
  link.set_station(StationState::kReady, true, FaultCode::kNone);
  accept = false;
  write_word(kTriggerEnable | kTrigger);
  EXPECT_EQ(parts.size(), 1u);
  EXPECT_EQ(status(), 0x0083);  // no ack, not busy, still ready
  write_word(kTriggerEnable);
  EXPECT_EQ(link.counters().refused_triggers, 6u);
  EXPECT_EQ(link.counters().triggers, 0u);

  // Holding the trigger high is not a new edge; a second trigger needs the first to drop.
  accept = true;
  write_word(kTriggerEnable | kTrigger);
  EXPECT_EQ(link.counters().triggers, 1u);
  link.publish(example_result(), 0);
  write_word(kTriggerEnable | kTrigger);
  EXPECT_EQ(link.counters().triggers, 1u);
  EXPECT_EQ(status() & status_bits::kTriggerReady, 0);  // ack still on
  EXPECT_EQ(link.counters().refused_triggers, 6u);
}

TEST_F(Handshake, ClearFaultOnItsRisingEdge) {
  using namespace control_bits;
  link.set_station(StationState::kFault, true, FaultCode::kLaser);
  EXPECT_EQ(link.status_block()[at(reg::kFaultCode)], 4);
  write_word(kClearFault);
  write_word(kClearFault);  // held: no second edge
  EXPECT_EQ(clears, 1);
  EXPECT_EQ(link.counters().fault_clears, 1u);
  write_word(0);
  write_word(kClearFault);
  EXPECT_EQ(clears, 2);
  // The station clears its fault from its own thread.
  link.set_station(StationState::kReady, true, FaultCode::kNone);
  EXPECT_EQ(link.status_block()[at(reg::kFaultCode)], 0);
  EXPECT_EQ(status() & status_bits::kFault, 0);
}

TEST_F(Handshake, BeginMeasurementClearsTheLastResult) {
  link.set_station(StationState::kReady, true, FaultCode::kNone);
  link.publish(example_result(), 1);
  EXPECT_EQ(status(), 0x00B1);  // online, valid, pass, calibrated
  link.begin_measurement();
  EXPECT_EQ(status(), 0x0089);
  Result fail = example_result();
  fail.decision = Decision::kFailHigh;
  link.publish(fail, 1);
  EXPECT_EQ(status(), 0x0091);  // valid without pass
  EXPECT_EQ(link.status_block()[at(reg::kDecision)], 3);
}

// A result from one camera through the laser plane (degraded, Result::cameras_used 1) turns bit 8
// on beside result valid; result ack, a new trigger and the next stereo result turn it off, and an
// invalid result never shows it.
TEST_F(Handshake, OneCameraResultsShowBitEight) {
  using namespace control_bits;
  link.set_station(StationState::kReady, true, FaultCode::kNone);
  Result degraded = example_result();
  degraded.cameras_used = 1;
  link.publish(degraded, 7);
  EXPECT_EQ(status(), 0x01B1);  // online, valid, pass, calibrated, one camera
  EXPECT_EQ(status_bits::kResultOneCamera, 0x0100);
  write_word(kTriggerEnable | kResultAck);
  EXPECT_EQ(status(), 0x0083);  // valid, pass and one camera off together

  link.publish(degraded, 8);
  EXPECT_EQ(status() & 0x0100, 0x0100);
  link.begin_measurement();
  EXPECT_EQ(status() & 0x0100, 0);

  link.publish(example_result(), 9);  // stereo
  EXPECT_EQ(status() & 0x0100, 0);

  Result invalid = degraded;
  invalid.decision = Decision::kInvalid;
  link.publish(invalid, 10);
  EXPECT_EQ(status() & 0x0110, 0x0010);  // valid without one camera

  // A new trigger clears it as it clears result valid.
  link.publish(degraded, 11);
  write_word(kTriggerEnable);
  const std::uint16_t block[3] = {kTriggerEnable | kTrigger, 0, 12};
  link.write_control(0, block, 3);
  EXPECT_EQ(status() & 0x0110, 0);
}

TEST(PlcLinkWordOrder, TheFloatFollowsTheConfiguredOrder) {
  PlcLink link(FloatWordOrder::kCDAB);
  EXPECT_EQ(link.status_block()[at(reg::kDiameterMm)], 0x0000);  // NaN before any result
  EXPECT_EQ(link.status_block()[at(reg::kDiameterMm) + 1], 0x7FC0);
  link.publish(example_result(), 0);
  EXPECT_EQ(link.status_block()[at(reg::kDiameterMm)], 0xD581);
  EXPECT_EQ(link.status_block()[at(reg::kDiameterMm) + 1], 0x42CA);
}

TEST(PlcLinkHeartbeat, CountsAndWraps) {
  PlcLink link;
  for (int i = 0; i < 65535; ++i) link.tick_heartbeat();
  EXPECT_EQ(link.status_block()[at(reg::kHeartbeat)], 0xFFFF);
  link.tick_heartbeat();
  EXPECT_EQ(link.status_block()[at(reg::kHeartbeat)], 0);
  link.tick_heartbeat();
  EXPECT_EQ(link.status_block()[at(reg::kHeartbeat)], 1);
}

TEST(PlcLinkRanges, RegistersOutsideTheMapThrow) {
  PlcLink link;
  std::uint16_t out[20] = {};
  const std::uint16_t one = 1;
  EXPECT_NO_THROW(link.read_registers(0, 3, out));
  EXPECT_NO_THROW(link.read_registers(100, 18, out));
  EXPECT_NO_THROW(link.read_registers(117, 1, out));
  EXPECT_THROW(link.read_registers(2, 2, out), std::out_of_range);
  EXPECT_THROW(link.read_registers(50, 1, out), std::out_of_range);
  EXPECT_THROW(link.read_registers(99, 2, out), std::out_of_range);
  EXPECT_THROW(link.read_registers(117, 2, out), std::out_of_range);
  EXPECT_THROW(link.read_registers(100, 0, out), std::out_of_range);
  EXPECT_THROW(link.write_control(100, &one, 1), std::out_of_range);
  EXPECT_THROW(link.write_control(3, &one, 1), std::out_of_range);
  EXPECT_THROW(link.write_control(-1, &one, 1), std::out_of_range);
  EXPECT_EQ(link.counters().triggers + link.counters().refused_triggers, 0u);
}

// Every field of result k encodes k; a reader of 100..117 in one call must never see two k.
TEST(PlcLinkConsistency, AReadNeverMixesTwoResults) {
  constexpr int kReads = 100000;
  constexpr int kCycle = 60000;  // k stays below the 16-bit fields' saturation
  constexpr std::size_t kDistinct = 100;
  PlcLink link;
  link.set_station(StationState::kReady, true, FaultCode::kNone);
  std::atomic<bool> done{false};
  std::thread publisher([&] {
    for (std::uint32_t i = 0; !done.load(std::memory_order_relaxed); ++i) {
      const std::uint32_t k = 1 + i % kCycle;
      Result r;
      r.measurement_id = k;
      r.diameter_mm = k / 1000.0;
      r.uncertainty_mm = k / 1000.0;
      r.major_axis_mm = k / 1000.0;
      r.n_points = static_cast<int>(k);
      r.cycle_time_ms = k / 10.0;
      r.decision = k % 2 ? Decision::kPass : Decision::kFailHigh;
      link.begin_measurement();
      link.publish(r, k);
    }
  });
  std::uint16_t regs[kStatusCount];
  // The reads start once the publisher runs (a thread can take a while to start on a busy CI).
  do {
    std::this_thread::yield();
    link.read_registers(kStatusAddress, kStatusCount, regs);
  } while (get_u32(&regs[at(reg::kMeasurementId)]) == 0);
  int mixed = 0;
  std::set<std::uint32_t> seen;
  // At least kReads reads, and on until kDistinct results were seen (or a generous deadline):
  // a busy CI machine can leave the publisher unscheduled for a whole burst of reads.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  for (int n = 0;
       n < kReads || (seen.size() < kDistinct && std::chrono::steady_clock::now() < deadline);
       ++n) {
    link.read_registers(kStatusAddress, kStatusCount, regs);
    const std::uint32_t k = get_u32(&regs[at(reg::kMeasurementId)]);
    seen.insert(k);
    const bool pass_bit = regs[at(reg::kStatusWord)] & status_bits::kResultPass;
    const bool valid_bit = regs[at(reg::kStatusWord)] & status_bits::kResultValid;
    const bool same =
        get_u32(&regs[at(reg::kResultPartId)]) == k && get_u32(&regs[at(reg::kDiameterUm)]) == k &&
        get_u32(&regs[at(reg::kUncertaintyUm)]) == k &&
        get_u32(&regs[at(reg::kMajorAxisUm)]) == k && regs[at(reg::kPointsUsed)] == k &&
        regs[at(reg::kCycleTime)] == k &&
        std::lround(get_float(&regs[at(reg::kDiameterMm)], FloatWordOrder::kABCD) * 1000.0) ==
            static_cast<long>(k) &&
        regs[at(reg::kDecision)] == (k % 2 ? 1 : 3) &&
        // The pass bit belongs to the same result, or is off between results.
        (!valid_bit || pass_bit == (k % 2 == 1));
    if (!same) ++mixed;
  }
  done = true;
  publisher.join();
  EXPECT_EQ(mixed, 0);
  // The publisher ran during the reads, or the test proved nothing.
  EXPECT_GE(seen.size(), kDistinct);
}

}  // namespace
}  // namespace station::daemon
