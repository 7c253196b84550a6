// ModbusServer's answers: a checked request applied to the PLC link and answered from the
// register mapping, or refused with its exception.
#include <algorithm>
#include <exception>

#include "daemon/modbus_request.h"
#include "daemon/modbus_server_impl.h"
#include "daemon/plc_registers.h"

namespace station::daemon {

namespace {

using modbus::be16;
using modbus::Check;
using modbus::check_pdu;

}  // namespace

int ModbusServer::Impl::answer(modbus_t* ctx, const std::uint8_t* req, int req_length,
                               const std::uint8_t* pdu, int pdu_length, bool broadcast) {
  // A function code of 0x80 or above is the form of an exception response, never a request
  // (MODBUS Application Protocol 1.1b, 7). libmodbus 3.1.6 would refuse it with the code
  // (fc + 0x80) & 0xff, which reads as the answer to another function: it gets no answer.
  if (pdu[0] & 0x80) {
    count([](ModbusStats& s) { ++s.malformed; });
    return 0;
  }
  const Check check = check_pdu(pdu, pdu_length);
  if (check.malformed) count([](ModbusStats& s) { ++s.malformed; });
  if (check.exception != 0) {
    if (broadcast) return 0;  // nobody may answer a broadcast
    count([](ModbusStats& s) { ++s.exceptions; });
    return modbus_reply_exception(ctx, req, static_cast<unsigned>(check.exception));
  }
  if (broadcast && !check.write) return 0;
  try {
    // A write takes effect before its reply leaves: a PLC that reads after its write's answer
    // (or another client) sees the write's effect. The values come from the checked PDU: FC6
    // holds one value at byte 3, FC16 its values from byte 6 on, high byte first; a write lies
    // wholly inside the control block (check_pdu), so it holds at most kControlCount values.
    if (check.write && check.count >= 1 && check.count <= kControlCount) {
      std::uint16_t values[kControlCount] = {};
      const std::uint8_t* data = pdu[0] == MODBUS_FC_WRITE_SINGLE_REGISTER ? pdu + 3 : pdu + 6;
      for (int i = 0; i < check.count; ++i) values[i] = be16(data + 2 * i);
      link.write_control(check.address, values, check.count);
    }
    refresh_mapping();
    return modbus_reply(ctx, req, req_length, mapping);
  } catch (const std::exception& e) {
    log(std::string("Modbus: a request failed inside the station: ") + e.what());
    if (broadcast) return 0;
    count([](ModbusStats& s) { ++s.exceptions; });
    return modbus_reply_exception(ctx, req, MODBUS_EXCEPTION_SLAVE_OR_SERVER_FAILURE);
  }
}

void ModbusServer::Impl::refresh_mapping() {
  // Each block is copied in one locked call, so a read sees one consistent image.
  link.read_registers(kControlAddress, kControlCount, mapping->tab_registers + kControlAddress);
  link.read_registers(kStatusAddress, kStatusCount, mapping->tab_registers + kStatusAddress);
  std::copy_n(mapping->tab_registers + kStatusAddress, kStatusCount, mapping->tab_input_registers);
}

}  // namespace station::daemon
