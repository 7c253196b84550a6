// The checks of a Modbus request's PDU against the register map, before libmodbus sees it.
#pragma once

#include <cstdint>

namespace station::daemon::modbus {

// What a request asks for once it passed the checks, or the exception it gets.
struct Check {
  int exception = 0;       // 0 = answer it with modbus_reply
  bool malformed = false;  // its length does not fit its function code
  bool write = false;
  int address = 0;
  int count = 0;
};

inline int be16(const std::uint8_t* p) { return (p[0] << 8) | p[1]; }

// Every check is made here so that libmodbus 3.1.6 only ever sees requests it handles well: it
// trusts the byte counts of a request, and its own quantity errors sleep and flush the line.
Check check_pdu(const std::uint8_t* pdu, int length);

}  // namespace station::daemon::modbus
