// ModbusServer: Modbus TCP and RTU in front of a PlcLink, one thread and one poll() loop.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>

#include "core/error.h"
#include "daemon/plc_link.h"

namespace station::daemon {

struct ModbusServerOptions {
  bool tcp_enabled = true;
  std::string bind = "127.0.0.1";  // a numeric IPv4 or IPv6 address, or a host name
  int port = 502;                  // port 0: ephemeral (tests); see tcp_port()
  int unit_id = 1;                 // 1..247; TCP also answers 0 and 0xFF
  int max_clients = 8;             // TCP connections beyond this are accepted and closed at once
  // A TCP client that sends no complete request for this long is closed.
  std::chrono::milliseconds idle_timeout{60000};
  std::string rtu_device;  // "" = no Modbus RTU
  int rtu_baud = 19200;
  char rtu_parity = 'E';  // 'N', 'E' or 'O'
  int rtu_data_bits = 8;
  int rtu_stop_bits = 1;
  // Optional, called from the server's thread: clients refused or dropped and why, the RTU device
  // lost and reopened. Nothing is logged without it.
  std::function<void(const std::string& message)> log;
};

struct ModbusStats {
  std::uint64_t requests = 0;    // complete requests taken (TCP and RTU, for our unit id)
  std::uint64_t exceptions = 0;  // exception responses sent
  // Requests that were not Modbus: a bad MBAP header (the client is closed), a PDU whose length
  // does not fit its function code (exception 3), an RTU frame with a bad CRC or cut short.
  std::uint64_t malformed = 0;
  std::uint64_t clients_accepted = 0;
  std::uint64_t clients_refused = 0;  // beyond max_clients
  std::uint64_t idle_closed = 0;
  int clients = 0;  // TCP clients connected now
};

class PlcError : public Error {
 public:
  explicit PlcError(const std::string& message) : Error(ErrorCode::kPlc, message) {}
};

class ModbusServer {
 public:
  // Binds and opens now; throws PlcError naming bind:port or the device and the fix (port in
  // use, permission for ports below 1024 -> CAP_NET_BIND_SERVICE, device missing or in use).
  ModbusServer(PlcLink& link, ModbusServerOptions options);
  ~ModbusServer();  // stops and joins
  ModbusServer(const ModbusServer&) = delete;
  ModbusServer& operator=(const ModbusServer&) = delete;

  void start();  // one thread, one poll() loop over the listening socket, every client and RTU
  void stop();   // idempotent; connected clients are closed
  int tcp_port() const;  // the bound port (getsockname), 0 without TCP
  ModbusStats stats() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace station::daemon
