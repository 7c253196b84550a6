// Modbus request checks: function code, length, quantity and address range.
#include "daemon/modbus_request.h"

#include <modbus/modbus.h>

#include "daemon/plc_registers.h"

namespace station::daemon::modbus {

namespace {

bool in_range(int address, int count, int first, int n) {
  return address >= first && address + count <= first + n;
}

}  // namespace

Check check_pdu(const std::uint8_t* pdu, int length) {
  Check c;
  const int function = pdu[0];
  switch (function) {
    case MODBUS_FC_READ_HOLDING_REGISTERS:
    case MODBUS_FC_READ_INPUT_REGISTERS: {
      if (length != 5) return {MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE, true};
      c.address = be16(pdu + 1);
      c.count = be16(pdu + 3);
      if (c.count < 1 || c.count > MODBUS_MAX_READ_REGISTERS) {
        return {MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE};
      }
      const bool control = function == MODBUS_FC_READ_HOLDING_REGISTERS &&
                           in_range(c.address, c.count, kControlAddress, kControlCount);
      if (!control && !in_range(c.address, c.count, kStatusAddress, kStatusCount)) {
        return {MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS};
      }
      return c;
    }
    case MODBUS_FC_WRITE_SINGLE_REGISTER: {
      if (length != 5) return {MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE, true};
      c.address = be16(pdu + 1);
      c.count = 1;
      c.write = true;
      if (!in_range(c.address, 1, kControlAddress, kControlCount)) {
        return {MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS};
      }
      return c;
    }
    case MODBUS_FC_WRITE_MULTIPLE_REGISTERS: {
      if (length < 6 || length != 6 + pdu[5]) return {MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE, true};
      c.address = be16(pdu + 1);
      c.count = be16(pdu + 3);
      c.write = true;
      if (c.count < 1 || c.count > MODBUS_MAX_WRITE_REGISTERS || pdu[5] != 2 * c.count) {
        return {MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE};
      }
      if (!in_range(c.address, c.count, kControlAddress, kControlCount)) {
        return {MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS};
      }
      return c;
    }
    default:
      // Coils, diagnostics and read/write multiple (23) among them: the map has only registers,
      // and 23 would write and read in one step that the handshake does not define.
      return {MODBUS_EXCEPTION_ILLEGAL_FUNCTION};
  }
}

}  // namespace station::daemon::modbus
