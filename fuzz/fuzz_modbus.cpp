// Fuzz target: the Modbus request path of stationd's PLC link: daemon::modbus::check_pdu, then
// libmodbus's modbus_reply (or modbus_reply_exception) on the daemon's register mapping, as
// ModbusServer does (daemon/modbus_connections.cpp frames, daemon/modbus_reply.cpp answers).
//
// Input: the first byte picks the transport, the rest is what a client sends:
//   even: Modbus TCP, a byte stream of MBAP frames, cut as ModbusServer cuts a client's stream
//         (a bad MBAP header ends the connection);
//   odd:  one Modbus RTU frame without its CRC (unit id, then the PDU), as modbus_receive hands
//         it over once the CRC checked out (the target appends two bytes in the CRC's place).
// Each reply is read back from the other end of a socket pair and checked: a request that
// check_pdu accepts gets libmodbus's normal answer, never an exception, and a refused one gets
// the exception check_pdu named.
#include <fcntl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <modbus/modbus.h>

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "daemon/modbus_request.h"
#include "daemon/plc_link.h"
#include "daemon/plc_registers.h"
#include "fuzz/fuzz_support.h"

namespace {

using station::daemon::PlcLink;
using station::daemon::modbus::be16;
using station::daemon::modbus::Check;
using station::fuzz::fail;
namespace d = station::daemon;

// As daemon/modbus_server_impl.h has them.
constexpr int kMbapLength = 7;
constexpr int kMinMbapLengthField = 2;
constexpr int kMaxMbapLengthField = MODBUS_TCP_MAX_ADU_LENGTH - kMbapLength + 1;
constexpr int kRtuOverhead = 3;
constexpr int kUnitId = 1;
constexpr int kTcpBroadcastUnit = 0xFF;

struct Server {
  PlcLink link;
  modbus_mapping_t* mapping = nullptr;
  modbus_t* tcp = nullptr;
  modbus_t* rtu = nullptr;
  int fds[2] = {-1, -1};  // [0]: the server's end, [1]: the client's, where replies arrive

  Server() {
    // The station's side of the handshake, so that writes to the control word reach its edges.
    link.set_station(d::StationState::kReady, true, d::FaultCode::kNone);
    link.set_trigger_handler([](std::uint32_t) { return true; });
    link.set_clear_fault_handler([] {});
    // The mapping of ModbusServer's constructor (daemon/modbus_server.cpp).
    mapping = modbus_mapping_new_start_address(0, 0, 0, 0, 0, d::kStatusAddress + d::kStatusCount,
                                               d::kStatusAddress, d::kStatusCount);
    tcp = modbus_new_tcp("127.0.0.1", 1502);  // never connected: it only frames replies
    rtu = modbus_new_rtu("/dev/null", 19200, 'E', 8, 1);
    if (!mapping || !tcp || !rtu) fail("libmodbus could not allocate its context or mapping");
    modbus_set_slave(rtu, kUnitId);
    if (::socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0, fds) != 0)
      fail("socketpair failed");
    modbus_set_socket(tcp, fds[0]);
    modbus_set_socket(rtu, fds[0]);
  }

  // What the client end has received since the last call.
  std::vector<std::uint8_t> take_reply() const {
    std::vector<std::uint8_t> out;
    std::uint8_t buffer[1024];
    for (;;) {
      const ssize_t n = ::recv(fds[1], buffer, sizeof buffer, 0);
      if (n <= 0) break;
      out.insert(out.end(), buffer, buffer + n);
    }
    return out;
  }

  // ModbusServer::Impl::answer and refresh_mapping (daemon/modbus_reply.cpp).
  int answer(modbus_t* ctx, const std::uint8_t* req, int req_length, const std::uint8_t* pdu,
             int pdu_length, bool broadcast, Check& check) {
    check = station::daemon::modbus::check_pdu(pdu, pdu_length);
    if (check.exception != 0) {
      if (broadcast) return 0;
      return modbus_reply_exception(ctx, req, static_cast<unsigned>(check.exception));
    }
    if (broadcast && !check.write) return 0;
    if (check.write && check.count >= 1 && check.count <= d::kControlCount) {
      std::uint16_t values[d::kControlCount] = {};
      const std::uint8_t* data = pdu[0] == MODBUS_FC_WRITE_SINGLE_REGISTER ? pdu + 3 : pdu + 6;
      for (int i = 0; i < check.count; ++i)
        values[i] = static_cast<std::uint16_t>(be16(data + 2 * i));
      link.write_control(check.address, values, check.count);  // throws for a range outside 0..2
    }
    link.read_registers(d::kControlAddress, d::kControlCount,
                        mapping->tab_registers + d::kControlAddress);
    link.read_registers(d::kStatusAddress, d::kStatusCount,
                        mapping->tab_registers + d::kStatusAddress);
    std::copy_n(mapping->tab_registers + d::kStatusAddress, d::kStatusCount,
                mapping->tab_input_registers);
    return modbus_reply(ctx, req, req_length, mapping);
  }
};

Server& server() {
  static Server s;
  return s;
}

// The PDU of a normal answer to an accepted request: its function code and its length.
int expected_pdu_length(const Check& c, int function) {
  if (function == MODBUS_FC_READ_HOLDING_REGISTERS || function == MODBUS_FC_READ_INPUT_REGISTERS)
    return 2 + 2 * c.count;
  return 5;  // FC 6 echoes its request, FC 16 answers address and quantity
}

// A reply PDU (after the header) against what check_pdu said of its request.
void check_reply_pdu(const std::uint8_t* pdu, int length, int function, const Check& c) {
  if (length < 1) fail("an empty Modbus reply");
  if (c.exception != 0) {
    // libmodbus 3.1.6 adds 0x80 to the function code in 8 bits: a request whose function code
    // is already 0x80 or above (no such function exists) gets (function + 0x80) & 0xff.
    const int code = (function + 0x80) & 0xff;
    if (length != 2 || pdu[0] != code || pdu[1] != c.exception)
      fail("a refused request did not get the exception check_pdu named (function " +
           std::to_string(function) + ", exception " + std::to_string(c.exception) + ")");
    return;
  }
  if (pdu[0] != function)
    fail("libmodbus answered a request that check_pdu accepted with an exception (function " +
         std::to_string(function) + ", address " + std::to_string(c.address) + ", count " +
         std::to_string(c.count) + ", reply code " + std::to_string(pdu[0]) + ")");
  if (length != expected_pdu_length(c, function))
    fail("a Modbus reply of " + std::to_string(length) + " PDU bytes to function " +
         std::to_string(function));
}

void fuzz_tcp(Server& s, const std::uint8_t* data, std::size_t size) {
  // ModbusServer::Impl::service_client and handle_tcp_request (daemon/modbus_connections.cpp).
  std::size_t at = 0;
  while (size - at >= 6) {
    const std::uint8_t* adu = data + at;
    const int protocol = be16(adu + 2);
    const int length = be16(adu + 4);
    if (protocol != 0 || length < kMinMbapLengthField || length > kMaxMbapLengthField) return;
    const std::size_t adu_length = 6 + static_cast<std::size_t>(length);
    if (size - at < adu_length) return;  // a partial request waits for more bytes
    at += adu_length;
    // libmodbus writes the reply from the request in place of its header: a copy of our own.
    std::array<std::uint8_t, MODBUS_TCP_MAX_ADU_LENGTH> req{};
    std::memcpy(req.data(), adu, adu_length);
    const int unit = req[kMbapLength - 1];
    const int function = req[kMbapLength];
    Check check;
    int rc;
    if (unit != kUnitId && unit != 0 && unit != kTcpBroadcastUnit) {
      rc = modbus_reply_exception(s.tcp, req.data(), MODBUS_EXCEPTION_GATEWAY_TARGET);
      check.exception = MODBUS_EXCEPTION_GATEWAY_TARGET;
    } else {
      rc = s.answer(s.tcp, req.data(), static_cast<int>(adu_length), req.data() + kMbapLength,
                    static_cast<int>(adu_length) - kMbapLength, false, check);
    }
    const std::vector<std::uint8_t> reply = s.take_reply();
    if (rc < 0)
      fail(std::string("a Modbus TCP reply could not be sent: ") + modbus_strerror(errno));
    if (reply.size() < kMbapLength + 1 || static_cast<int>(reply.size()) != rc)
      fail("a Modbus TCP reply of " + std::to_string(reply.size()) + " bytes (rc " +
           std::to_string(rc) + ")");
    if (std::memcmp(reply.data(), adu, 4) != 0 || reply[6] != unit)
      fail("a Modbus TCP reply does not carry its request's transaction id, protocol and unit");
    if (be16(reply.data() + 4) != static_cast<int>(reply.size()) - 6)
      fail("a Modbus TCP reply whose MBAP length is not its length");
    check_reply_pdu(reply.data() + kMbapLength, static_cast<int>(reply.size()) - kMbapLength,
                    function, check);
  }
}

void fuzz_rtu(Server& s, const std::uint8_t* data, std::size_t size) {
  // ModbusServer::Impl::service_rtu after modbus_receive (daemon/modbus_connections.cpp): rc is
  // the frame's length with its CRC.
  if (size + 2 > MODBUS_RTU_MAX_ADU_LENGTH) return;  // modbus_receive refuses longer frames
  std::array<std::uint8_t, 2 * MODBUS_MAX_ADU_LENGTH> req{};
  std::memcpy(req.data(), data, size);
  const int rc = static_cast<int>(size) + 2;
  if (rc < kRtuOverhead + 1) return;
  const int unit = req[0];
  if (unit != kUnitId && unit != MODBUS_BROADCAST_ADDRESS) return;
  const int function = req[1];
  Check check;
  const bool broadcast = unit == MODBUS_BROADCAST_ADDRESS;
  const int sent =
      s.answer(s.rtu, req.data(), rc, req.data() + 1, rc - kRtuOverhead, broadcast, check);
  const std::vector<std::uint8_t> reply = s.take_reply();
  if (sent < 0)
    fail(std::string("a Modbus RTU reply could not be sent: ") + modbus_strerror(errno));
  if (broadcast) {
    if (!reply.empty()) fail("a broadcast was answered");
    return;
  }
  if (reply.size() < 4 || static_cast<int>(reply.size()) != sent || reply[0] != unit)
    fail("a Modbus RTU reply of " + std::to_string(reply.size()) + " bytes for unit " +
         std::to_string(unit));
  check_reply_pdu(reply.data() + 1, static_cast<int>(reply.size()) - 3, function, check);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  Server& s = server();
  if (data[0] % 2 == 0) {
    fuzz_tcp(s, data + 1, size - 1);
  } else {
    fuzz_rtu(s, data + 1, size - 1);
  }
  return 0;
}
