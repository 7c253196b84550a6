// ModbusServer's state and the functions of its one thread, shared by modbus_server.cpp (the
// loop, opening TCP and RTU), modbus_connections.cpp (clients and the RTU line) and
// modbus_reply.cpp (answers from the register mapping). Private to the PLC link.
#pragma once

#include <modbus/modbus.h>

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "daemon/modbus_server.h"

namespace station::daemon {

struct ModbusServer::Impl {
  using Clock = std::chrono::steady_clock;
  using milliseconds = std::chrono::milliseconds;

  static constexpr int kMbapLength = 7;  // transaction id 2, protocol id 2, length 2, unit id 1
  static constexpr int kMaxTcpAdu = MODBUS_TCP_MAX_ADU_LENGTH;
  static constexpr int kMinMbapLengthField = 2;  // unit id and function code
  static constexpr int kMaxMbapLengthField = kMaxTcpAdu - kMbapLength + 1;
  static constexpr int kRtuOverhead = 3;  // slave address and CRC
  static constexpr int kTcpBroadcastUnit = 0xFF;
  // Accepted in one wake-up at most, so that a flood of connections cannot starve the clients.
  static constexpr int kAcceptsPerWakeup = 64;
  static constexpr milliseconds kAcceptPause{100};
  static constexpr milliseconds kRtuReopenPeriod{2000};
  static constexpr milliseconds kMaxPollWait{1000};
  static constexpr int kLogBurst = 20;  // messages per window before the rest are only counted
  static constexpr std::chrono::seconds kLogWindow{10};

  static std::string errno_text(int e) { return std::strerror(e); }

  struct Client {
    int fd = -1;
    std::string peer;
    std::array<std::uint8_t, kMaxTcpAdu> buffer{};
    std::size_t used = 0;
    Clock::time_point last_request;
    bool closed = false;
  };

  Impl(PlcLink& l, ModbusServerOptions o) : link(l), options(std::move(o)) {}
  ~Impl();

  void open_tcp();
  void open_rtu();
  void run();
  void run_once();
  int poll_timeout_ms(Clock::time_point now) const;
  void accept_clients(Clock::time_point now);
  void service_client(Client& c, Clock::time_point now);
  bool handle_tcp_request(Client& c, const std::uint8_t* adu, int length, Clock::time_point now);
  void service_rtu(short revents, Clock::time_point now);
  void lose_rtu(const std::string& why, Clock::time_point now);
  int answer(modbus_t* ctx, const std::uint8_t* req, int req_length, const std::uint8_t* pdu,
             int pdu_length, bool broadcast);
  void refresh_mapping();
  void drop(Client& c, const std::string& why);
  void close_idle(Clock::time_point now);
  void close_all_clients();
  void log(const std::string& message);
  template <typename F>
  void count(F f) {
    std::lock_guard lock(stats_mutex);
    f(stats);
  }

  PlcLink& link;
  const ModbusServerOptions options;
  int listen_fd = -1;
  int bound_port = 0;
  int wake_fd = -1;
  modbus_t* tcp = nullptr;  // used only to frame replies on each client's socket
  modbus_t* rtu = nullptr;
  bool rtu_open = false;
  Clock::time_point rtu_reopen_at{};
  modbus_mapping_t* mapping = nullptr;
  std::vector<Client> clients;
  Clock::time_point accept_paused_until{};
  std::thread thread;
  std::atomic<bool> stopping{false};
  mutable std::mutex stats_mutex;
  ModbusStats stats;
  Clock::time_point log_window_start{};
  int log_in_window = 0;
  int log_suppressed = 0;
};

}  // namespace station::daemon
