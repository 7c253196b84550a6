// PlcLink: the register image, the handshake's edges and the status word.
#include "daemon/plc_link.h"

#include <stdexcept>
#include <string>

namespace station::daemon {

namespace {

bool in_control(int address, int count) {
  return count >= 1 && address >= kControlAddress &&
         address + count <= kControlAddress + kControlCount;
}

bool in_status(int address, int count) {
  return count >= 1 && address >= kStatusAddress &&
         address + count <= kStatusAddress + kStatusCount;
}

std::string range_text(int address, int count) {
  return std::to_string(address) + ".." + std::to_string(address + count - 1) + " (" +
         std::to_string(count) + " registers)";
}

}  // namespace

PlcLink::PlcLink(FloatWordOrder order) : order_(order) {
  encode_no_result(order_, status_.data() + (kResultAddress - kStatusAddress));
  refresh_status_word();
}

void PlcLink::set_trigger_handler(TriggerHandler h) {
  std::lock_guard lock(mutex_);
  on_trigger_ = std::move(h);
}

void PlcLink::set_clear_fault_handler(ClearFaultHandler h) {
  std::lock_guard lock(mutex_);
  on_clear_fault_ = std::move(h);
}

void PlcLink::set_station(StationState state, bool calibrated, FaultCode fault) {
  std::lock_guard lock(mutex_);
  state_ = state;
  calibrated_ = calibrated;
  fault_ = fault;
  status_[reg::kFaultCode - kStatusAddress] = static_cast<std::uint16_t>(fault);
  refresh_status_word();
}

void PlcLink::begin_measurement() {
  std::lock_guard lock(mutex_);
  busy_ = true;
  result_valid_ = false;
  result_pass_ = false;
  result_one_camera_ = false;
  refresh_status_word();
}

void PlcLink::publish(const measure::Result& r, std::uint32_t part_id) {
  std::lock_guard lock(mutex_);
  encode_result(r, part_id, order_, status_.data() + (kResultAddress - kStatusAddress));
  result_valid_ = true;
  result_pass_ = r.decision == measure::Decision::kPass;
  result_one_camera_ = r.valid() && r.cameras_used == 1;
  busy_ = false;
  ++counters_.results;
  refresh_status_word();
}

void PlcLink::end_measurement() {
  std::lock_guard lock(mutex_);
  busy_ = false;
  refresh_status_word();
}

void PlcLink::tick_heartbeat() {
  std::lock_guard lock(mutex_);
  auto& heartbeat = status_[reg::kHeartbeat - kStatusAddress];
  heartbeat = static_cast<std::uint16_t>(heartbeat + 1);
}

std::uint32_t PlcLink::part_id() const {
  std::lock_guard lock(mutex_);
  return get_u32(&control_[reg::kPartId]);
}

PlcCounters PlcLink::counters() const {
  std::lock_guard lock(mutex_);
  return counters_;
}

std::array<std::uint16_t, kStatusCount> PlcLink::status_block() const {
  std::lock_guard lock(mutex_);
  return status_;
}

void PlcLink::read_registers(int address, int count, std::uint16_t* out) const {
  std::lock_guard lock(mutex_);
  if (in_control(address, count)) {
    for (int i = 0; i < count; ++i) out[i] = control_[address - kControlAddress + i];
  } else if (in_status(address, count)) {
    for (int i = 0; i < count; ++i) out[i] = status_[address - kStatusAddress + i];
  } else {
    throw std::out_of_range("PLC read of registers " + range_text(address, count) +
                            ": only 0..2 and 100..117 exist");
  }
}

void PlcLink::write_control(int address, const std::uint16_t* values, int count) {
  std::lock_guard lock(mutex_);
  if (!in_control(address, count)) {
    throw std::out_of_range("PLC write of registers " + range_text(address, count) +
                            ": only the control block 0..2 is writable");
  }
  const std::uint16_t before = control_[reg::kControlWord];
  for (int i = 0; i < count; ++i) control_[address - kControlAddress + i] = values[i];
  const std::uint16_t after = control_[reg::kControlWord];
  const auto rising = static_cast<std::uint16_t>(after & ~before);
  const auto falling = static_cast<std::uint16_t>(before & ~after);

  if (rising & control_bits::kClearFault) {
    ++counters_.fault_clears;
    if (on_clear_fault_) {
      try {
        on_clear_fault_();
      } catch (...) {
        // The station logs its own failures; a PLC write must not fail because of them.
      }
    }
  }
  if (rising & control_bits::kResultAck) {
    ++counters_.result_acks;
    result_valid_ = false;
    result_pass_ = false;  // pass and one camera are only ever shown beside a valid result
    result_one_camera_ = false;
  }
  if (falling & control_bits::kTrigger) trigger_ack_ = false;
  if (rising & control_bits::kTrigger) {
    const bool ready =
        (after & control_bits::kTriggerEnable) && station_ready() && !busy_ && !trigger_ack_;
    bool started = false;
    if (ready && on_trigger_) {
      try {
        started = on_trigger_(get_u32(&control_[reg::kPartId]));
      } catch (...) {
        started = false;
      }
    }
    if (started) {
      ++counters_.triggers;
      trigger_ack_ = true;
      busy_ = true;
      result_valid_ = false;
      result_pass_ = false;
      result_one_camera_ = false;
    } else {
      // Never queued: the PLC sees no trigger ack and must try again when trigger ready is on.
      ++counters_.refused_triggers;
    }
  }
  refresh_status_word();
}

bool PlcLink::station_ready() const {
  return state_ == StationState::kReady && calibrated_ && fault_ == FaultCode::kNone;
}

void PlcLink::refresh_status_word() {
  const bool enable = control_[reg::kControlWord] & control_bits::kTriggerEnable;
  const bool busy = busy_ || state_ == StationState::kBusy;
  std::uint16_t word = 0;
  if (state_ != StationState::kStarting) word |= status_bits::kOnline;
  if (enable && station_ready() && !busy && !trigger_ack_) word |= status_bits::kTriggerReady;
  if (trigger_ack_) word |= status_bits::kTriggerAck;
  if (busy) word |= status_bits::kBusy;
  if (result_valid_) word |= status_bits::kResultValid;
  if (result_valid_ && result_pass_) word |= status_bits::kResultPass;
  if (result_valid_ && result_one_camera_) word |= status_bits::kResultOneCamera;
  if (state_ == StationState::kFault || fault_ != FaultCode::kNone) word |= status_bits::kFault;
  if (calibrated_) word |= status_bits::kCalibrated;
  status_[reg::kStatusWord - kStatusAddress] = word;
}

}  // namespace station::daemon
