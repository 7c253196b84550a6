// PlcLink: the PLC's register image and the trigger / result handshake, behind one mutex.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <mutex>

#include "daemon/plc_registers.h"
#include "measure/result.h"

namespace station::daemon {

enum class StationState { kStarting, kNotCalibrated, kReady, kBusy, kFault };

struct PlcCounters {
  std::uint64_t triggers = 0;          // rising edges of the trigger bit that started a measurement
  std::uint64_t refused_triggers = 0;  // rising edges while not ready, or refused by the station
  std::uint64_t result_acks = 0;       // rising edges of the result ack bit
  std::uint64_t fault_clears = 0;      // rising edges of the clear fault bit
  std::uint64_t results = 0;           // results published
};

// The handshake of docs/register-map.md. The Modbus server calls read_registers and
// write_control; the station calls the rest. Every call takes the one mutex, so a PLC reading
// 100..117 in one request sees one result whole, never parts of two.
class PlcLink {
 public:
  // Called from the Modbus thread, with the link's mutex held, at an accepted rising edge of the
  // trigger bit; the station returns false if it cannot start (then it counts as refused). It
  // must not call back into the PlcLink. An exception from it counts as a refusal.
  using TriggerHandler = std::function<bool(std::uint32_t part_id)>;
  // Called the same way at a rising edge of the clear fault bit.
  using ClearFaultHandler = std::function<void()>;

  explicit PlcLink(FloatWordOrder order = FloatWordOrder::kABCD);

  void set_trigger_handler(TriggerHandler h);
  void set_clear_fault_handler(ClearFaultHandler h);

  // The station's side.
  // Online unless kStarting; ready for a trigger when kReady, calibrated and without a fault.
  void set_station(StationState state, bool calibrated, FaultCode fault);
  // A measurement started elsewhere (free run, stationctl): busy on, result valid and pass off.
  void begin_measurement();
  // One locked step: result registers, measurement id, result valid on, pass, busy off.
  void publish(const measure::Result& r, std::uint32_t part_id);
  // Busy off without a result (a failed start, shutdown).
  void end_measurement();
  void tick_heartbeat();
  std::uint32_t part_id() const;  // HR1-2 as the PLC wrote them
  PlcCounters counters() const;
  std::array<std::uint16_t, kStatusCount> status_block() const;  // 100..117

  // The Modbus side. A range lies wholly within 0..2 or wholly within 100..117; anything else
  // throws std::out_of_range (the server has checked already).
  void read_registers(int address, int count, std::uint16_t* out) const;
  // Within 0..2. Part id first, then the edges of the control word: clear fault, result ack,
  // trigger (so that one write of enable + trigger + part id starts a measurement of that part).
  void write_control(int address, const std::uint16_t* values, int count);

 private:
  bool station_ready() const;
  void refresh_status_word();

  mutable std::mutex mutex_;
  const FloatWordOrder order_;
  TriggerHandler on_trigger_;
  ClearFaultHandler on_clear_fault_;
  std::array<std::uint16_t, kControlCount> control_{};
  std::array<std::uint16_t, kStatusCount> status_{};
  StationState state_ = StationState::kStarting;
  bool calibrated_ = false;
  FaultCode fault_ = FaultCode::kNone;
  bool busy_ = false;
  bool trigger_ack_ = false;
  bool result_valid_ = false;
  bool result_pass_ = false;
  bool result_one_camera_ = false;  // the result was measured by one camera (degraded)
  PlcCounters counters_;
};

}  // namespace station::daemon
