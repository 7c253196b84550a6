// ModbusServer: the request checks, the poll loop, TCP framing per client and the RTU line.
#include "daemon/modbus_server.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <unistd.h>

#include <modbus/modbus.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cerrno>
#include <cstring>
#include <mutex>
#include <thread>
#include <vector>

namespace station::daemon {

namespace {

using Clock = std::chrono::steady_clock;
using std::chrono::milliseconds;

constexpr int kMbapLength = 7;  // transaction id 2, protocol id 2, length 2, unit id 1
constexpr int kMaxTcpAdu = MODBUS_TCP_MAX_ADU_LENGTH;
constexpr int kMinMbapLengthField = 2;  // unit id and function code
constexpr int kMaxMbapLengthField = kMaxTcpAdu - kMbapLength + 1;
constexpr int kRtuOverhead = 3;  // slave address and CRC
constexpr int kTcpBroadcastUnit = 0xFF;
constexpr int kAcceptsPerWakeup = 64;  // so a flood of connections cannot starve the clients
constexpr milliseconds kAcceptPause{100};
constexpr milliseconds kRtuReopenPeriod{2000};
constexpr milliseconds kMaxPollWait{1000};
constexpr int kLogBurst = 20;  // messages per window before the rest are only counted
constexpr std::chrono::seconds kLogWindow{10};

std::string errno_text(int e) { return std::strerror(e); }

// What a request asks for once it passed the checks, or the exception it gets.
struct Check {
  int exception = 0;       // 0 = answer it with modbus_reply
  bool malformed = false;  // its length does not fit its function code
  bool write = false;
  int address = 0;
  int count = 0;
};

int be16(const std::uint8_t* p) { return (p[0] << 8) | p[1]; }

bool in_range(int address, int count, int first, int n) {
  return address >= first && address + count <= first + n;
}

// Every check is made here so that libmodbus 3.1.6 only ever sees requests it handles well: it
// trusts the byte counts of a request, and its own quantity errors sleep and flush the line.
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

std::string peer_name(const sockaddr_storage& ss) {
  char host[INET6_ADDRSTRLEN] = "?";
  int port = 0;
  if (ss.ss_family == AF_INET) {
    const auto* a = reinterpret_cast<const sockaddr_in*>(&ss);
    inet_ntop(AF_INET, &a->sin_addr, host, sizeof host);
    port = ntohs(a->sin_port);
    return std::string(host) + ":" + std::to_string(port);
  }
  if (ss.ss_family == AF_INET6) {
    const auto* a = reinterpret_cast<const sockaddr_in6*>(&ss);
    inet_ntop(AF_INET6, &a->sin6_addr, host, sizeof host);
    port = ntohs(a->sin6_port);
  }
  return "[" + std::string(host) + "]:" + std::to_string(port);
}

std::string bind_advice(int e, int port) {
  switch (e) {
    case EADDRINUSE:
      return "another program holds the port (another stationd, a Modbus simulator): stop it or "
             "set plc.tcp_port to a free port";
    case EACCES:
      if (port < 1024) {
        return "ports below 1024 need the capability CAP_NET_BIND_SERVICE: run stationd from "
               "its systemd unit (AmbientCapabilities=CAP_NET_BIND_SERVICE) or set plc.tcp_port "
               "to 1024 or above";
      }
      return "the system refused the port: check the firewall or security policy";
    case EADDRNOTAVAIL:
      return "the address is not one of this host's: set plc.bind to one of its addresses, or "
             "0.0.0.0 for all of them";
    default:
      return "check plc.bind and plc.tcp_port";
  }
}

bool standard_baud(int baud) {
  for (int b : {1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400}) {
    if (baud == b) return true;
  }
  return false;
}

void validate(const ModbusServerOptions& o) {
  auto bad = [](const std::string& what) { throw PlcError("Modbus server: " + what); };
  if (!o.tcp_enabled && o.rtu_device.empty()) {
    bad("neither TCP nor RTU is enabled: enable plc.tcp_enabled or give plc.rtu_device");
  }
  if (o.unit_id < 1 || o.unit_id > 247) {
    bad("unit id " + std::to_string(o.unit_id) + " is out of range: give 1..247 (plc.unit_id)");
  }
  if (o.tcp_enabled) {
    if (o.port < 0 || o.port > 65535) {
      bad("TCP port " + std::to_string(o.port) + " is out of range: give 1..65535 (plc.tcp_port)");
    }
    if (o.max_clients < 1 || o.max_clients > 1024) {
      bad("max_clients " + std::to_string(o.max_clients) +
          " is out of range: give 1..1024 (plc.max_clients)");
    }
    if (o.idle_timeout.count() < 1) {
      bad("the idle timeout must be positive (plc.idle_timeout_s)");
    }
  }
  if (!o.rtu_device.empty()) {
    if (!standard_baud(o.rtu_baud)) {
      bad("RTU baud rate " + std::to_string(o.rtu_baud) +
          " is not a standard rate: give 1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200 "
          "or 230400 (plc.rtu_baud)");
    }
    if (o.rtu_parity != 'N' && o.rtu_parity != 'E' && o.rtu_parity != 'O') {
      bad(std::string("RTU parity '") + o.rtu_parity +
          "' is not N, E or O (plc.rtu_parity none, even or odd)");
    }
    if (o.rtu_data_bits != 7 && o.rtu_data_bits != 8) {
      bad("RTU data bits " + std::to_string(o.rtu_data_bits) + ": give 7 or 8");
    }
    if (o.rtu_stop_bits != 1 && o.rtu_stop_bits != 2) {
      bad("RTU stop bits " + std::to_string(o.rtu_stop_bits) + ": give 1 or 2");
    }
  }
}

}  // namespace

struct ModbusServer::Impl {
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

ModbusServer::Impl::~Impl() {
  close_all_clients();
  if (listen_fd >= 0) ::close(listen_fd);
  if (wake_fd >= 0) ::close(wake_fd);
  if (tcp) modbus_free(tcp);
  if (rtu) {
    if (rtu_open) modbus_close(rtu);
    modbus_free(rtu);
  }
  if (mapping) modbus_mapping_free(mapping);
}

void ModbusServer::Impl::open_tcp() {
  const std::string where = options.bind + ":" + std::to_string(options.port);
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  hints.ai_flags = AI_PASSIVE | AI_NUMERICSERV;
  addrinfo* found = nullptr;
  const std::string service = std::to_string(options.port);
  const int gai = getaddrinfo(options.bind.empty() ? nullptr : options.bind.c_str(),
                              service.c_str(), &hints, &found);
  if (gai != 0) {
    throw PlcError("Modbus TCP: cannot listen on " + where + ": " + gai_strerror(gai) +
                   ": set plc.bind to an address of this host (0.0.0.0 for all, 127.0.0.1 for "
                   "this host only)");
  }
  std::unique_ptr<addrinfo, decltype(&freeaddrinfo)> guard(found, &freeaddrinfo);
  listen_fd = ::socket(found->ai_family, found->ai_socktype | SOCK_NONBLOCK | SOCK_CLOEXEC,
                       found->ai_protocol);
  if (listen_fd < 0) {
    throw PlcError("Modbus TCP: cannot create a socket for " + where + ": " + errno_text(errno));
  }
  // A restarted station must not wait for the old connections' TIME_WAIT to end.
  const int one = 1;
  ::setsockopt(listen_fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
  if (::bind(listen_fd, found->ai_addr, found->ai_addrlen) != 0) {
    const int e = errno;
    throw PlcError("Modbus TCP: cannot listen on " + where + ": " + errno_text(e) + "; " +
                   bind_advice(e, options.port));
  }
  // A deep backlog: a burst of connections is accepted (and refused beyond max_clients) at once
  // instead of leaving the peers to retry their SYNs.
  if (::listen(listen_fd, SOMAXCONN) != 0) {
    const int e = errno;
    throw PlcError("Modbus TCP: cannot listen on " + where + ": " + errno_text(e) + "; " +
                   bind_advice(e, options.port));
  }
  sockaddr_storage ss{};
  socklen_t len = sizeof ss;
  if (::getsockname(listen_fd, reinterpret_cast<sockaddr*>(&ss), &len) == 0) {
    bound_port = ss.ss_family == AF_INET6
                     ? ntohs(reinterpret_cast<const sockaddr_in6*>(&ss)->sin6_port)
                     : ntohs(reinterpret_cast<const sockaddr_in*>(&ss)->sin_port);
  }
  tcp = modbus_new_tcp("127.0.0.1", bound_port);
  if (!tcp) throw PlcError("Modbus TCP: libmodbus could not make a context: " + errno_text(errno));
}

void ModbusServer::Impl::open_rtu() {
  const std::string& device = options.rtu_device;
  rtu = modbus_new_rtu(device.c_str(), options.rtu_baud, options.rtu_parity, options.rtu_data_bits,
                       options.rtu_stop_bits);
  if (!rtu) {
    throw PlcError("Modbus RTU on " + device + ": " + modbus_strerror(errno) +
                   ": check plc.rtu_device and the line settings");
  }
  modbus_set_slave(rtu, options.unit_id);
  // The loop reads a frame only once poll() saw its first byte; the byte timeout then ends a
  // frame cut short, so a silent or truncated sender stalls the other clients only briefly.
  // Four character times (11 bits each) or 10 ms, whichever is longer.
  const long char_us = 11L * 1000000L / options.rtu_baud;
  const long byte_timeout_us = std::max(10000L, 4 * char_us);
  modbus_set_byte_timeout(rtu, 0, static_cast<std::uint32_t>(byte_timeout_us));
  modbus_set_indication_timeout(rtu, 0, 500000);
  modbus_set_response_timeout(rtu, 0, 500000);
  if (modbus_connect(rtu) != 0) {
    const int e = errno;
    std::string advice = "check plc.rtu_device";
    if (e == ENOENT) advice = "no such device: check plc.rtu_device and that the adapter is in";
    if (e == EACCES) {
      advice =
          "permission denied: give the service user the device's group (usually dialout, "
          "SupplementaryGroups=dialout) and allow it in the unit (DeviceAllow=)";
    }
    if (e == EBUSY) advice = "the device is in use by another program: stop it";
    throw PlcError("Modbus RTU: cannot open " + device + ": " + modbus_strerror(e) + "; " + advice);
  }
  rtu_open = true;
}

void ModbusServer::Impl::log(const std::string& message) {
  if (!options.log) return;
  // Peers can cause messages without end (a connection flood): a burst, then a count.
  const auto now = Clock::now();
  if (now - log_window_start >= kLogWindow) {
    if (log_suppressed > 0) {
      try {
        options.log("Modbus: " + std::to_string(log_suppressed) +
                    " more messages of the same kind were not logged");
      } catch (...) {
      }
    }
    log_window_start = now;
    log_in_window = 0;
    log_suppressed = 0;
  }
  if (log_in_window >= kLogBurst) {
    ++log_suppressed;
    return;
  }
  ++log_in_window;
  try {
    options.log(message);
  } catch (...) {
    // Logging must never stop the server.
  }
}

void ModbusServer::Impl::run() {
  while (!stopping.load()) {
    try {
      run_once();
    } catch (const std::exception& e) {
      log(std::string("Modbus: unexpected error in the server loop: ") + e.what());
      std::this_thread::sleep_for(milliseconds(100));
    }
  }
  close_all_clients();
}

int ModbusServer::Impl::poll_timeout_ms(Clock::time_point now) const {
  auto wait = std::chrono::duration_cast<milliseconds>(kMaxPollWait);
  auto until = [&](Clock::time_point t) {
    const auto left = std::chrono::duration_cast<milliseconds>(t - now) + milliseconds(1);
    wait = std::clamp(left, milliseconds(0), wait);
  };
  for (const Client& c : clients) until(c.last_request + options.idle_timeout);
  if (rtu && !rtu_open) until(rtu_reopen_at);
  if (listen_fd >= 0 && now < accept_paused_until) until(accept_paused_until);
  return static_cast<int>(wait.count());
}

void ModbusServer::Impl::run_once() {
  std::vector<pollfd> fds;
  fds.push_back({wake_fd, POLLIN, 0});
  const auto now = Clock::now();
  const int listen_index =
      listen_fd >= 0 && now >= accept_paused_until ? static_cast<int>(fds.size()) : -1;
  if (listen_index >= 0) fds.push_back({listen_fd, POLLIN, 0});
  const int rtu_index = rtu_open ? static_cast<int>(fds.size()) : -1;
  if (rtu_index >= 0) fds.push_back({modbus_get_socket(rtu), POLLIN, 0});
  const std::size_t first_client = fds.size();
  for (const Client& c : clients) fds.push_back({c.fd, POLLIN, 0});

  const int n = ::poll(fds.data(), fds.size(), poll_timeout_ms(now));
  if (n < 0) {
    if (errno != EINTR) {
      log("Modbus: poll failed: " + errno_text(errno));
      std::this_thread::sleep_for(milliseconds(10));
    }
    return;
  }
  const auto after = Clock::now();
  if (fds[0].revents) {
    std::uint64_t value = 0;
    [[maybe_unused]] const auto r = ::read(wake_fd, &value, sizeof value);
  }
  if (stopping.load()) return;
  const std::size_t polled_clients = fds.size() - first_client;
  for (std::size_t i = 0; i < polled_clients; ++i) {
    if (fds[first_client + i].revents) service_client(clients[i], after);
  }
  if (rtu_index >= 0 && fds[rtu_index].revents) service_rtu(fds[rtu_index].revents, after);
  if (listen_index >= 0 && fds[listen_index].revents) accept_clients(after);
  close_idle(after);
  clients.erase(
      std::remove_if(clients.begin(), clients.end(), [](const Client& c) { return c.closed; }),
      clients.end());

  if (rtu && !rtu_open && after >= rtu_reopen_at) {
    if (modbus_connect(rtu) == 0) {
      rtu_open = true;
      log("Modbus RTU: " + options.rtu_device + " is open again");
    } else {
      rtu_reopen_at = after + kRtuReopenPeriod;
    }
  }
}

void ModbusServer::Impl::accept_clients(Clock::time_point now) {
  for (int i = 0; i < kAcceptsPerWakeup; ++i) {
    sockaddr_storage ss{};
    socklen_t len = sizeof ss;
    const int fd =
        ::accept4(listen_fd, reinterpret_cast<sockaddr*>(&ss), &len, SOCK_NONBLOCK | SOCK_CLOEXEC);
    if (fd < 0) {
      const int e = errno;
      if (e == EAGAIN || e == EWOULDBLOCK) return;
      if (e == EINTR || e == ECONNABORTED || e == EPROTO) continue;
      // Out of descriptors or memory: the pending connection stays in the backlog, and polling
      // the listening socket again at once would only spin.
      accept_paused_until = now + kAcceptPause;
      log("Modbus TCP: cannot accept a connection: " + errno_text(e) +
          "; raise the service's LimitNOFILE= or lower plc.max_clients");
      return;
    }
    const std::string peer = peer_name(ss);
    const int active = static_cast<int>(
        std::count_if(clients.begin(), clients.end(), [](const Client& c) { return !c.closed; }));
    if (active >= options.max_clients) {
      // Counted and logged before the peer can see the close.
      count([](ModbusStats& s) { ++s.clients_refused; });
      log("Modbus TCP: refused " + peer + ": already " + std::to_string(active) +
          " clients (plc.max_clients); close idle connections in the PLC or raise the limit");
      ::close(fd);
      continue;
    }
    // Replies are small and a PLC waits for each: no Nagle delay.
    const int one = 1;
    ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    Client c;
    c.fd = fd;
    c.peer = peer;
    c.last_request = now;
    clients.push_back(std::move(c));
    count([](ModbusStats& s) {
      ++s.clients_accepted;
      ++s.clients;
    });
  }
}

void ModbusServer::Impl::service_client(Client& c, Clock::time_point now) {
  if (c.closed) return;
  const ssize_t n = ::recv(c.fd, c.buffer.data() + c.used, c.buffer.size() - c.used, 0);
  if (n == 0) {
    drop(c, "");  // the client closed the connection
    return;
  }
  if (n < 0) {
    if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) return;
    drop(c, "connection error: " + errno_text(errno));
    return;
  }
  c.used += static_cast<std::size_t>(n);
  // Take every request that is complete; keep a partial one for the next read.
  while (c.used >= 6) {
    const int protocol = be16(&c.buffer[2]);
    const int length = be16(&c.buffer[4]);
    if (protocol != 0 || length < kMinMbapLengthField || length > kMaxMbapLengthField) {
      count([](ModbusStats& s) { ++s.malformed; });
      drop(c, "sent a frame that is not Modbus TCP (protocol id " + std::to_string(protocol) +
                  ", length " + std::to_string(length) +
                  "; a request has protocol id 0 and length 2..254)");
      return;
    }
    const std::size_t adu = 6 + static_cast<std::size_t>(length);
    if (c.used < adu) return;
    if (!handle_tcp_request(c, c.buffer.data(), static_cast<int>(adu), now)) {
      drop(c, std::string("the reply could not be sent (") + modbus_strerror(errno) +
                  "); a client must read its replies");
      return;
    }
    std::memmove(c.buffer.data(), c.buffer.data() + adu, c.used - adu);
    c.used -= adu;
  }
}

bool ModbusServer::Impl::handle_tcp_request(Client& c, const std::uint8_t* adu, int length,
                                            Clock::time_point now) {
  count([](ModbusStats& s) { ++s.requests; });
  c.last_request = now;
  modbus_set_socket(tcp, c.fd);
  const int unit = adu[kMbapLength - 1];
  int rc = 0;
  if (unit != options.unit_id && unit != 0 && unit != kTcpBroadcastUnit) {
    // The answer of a gateway whose target does not exist, rather than a silent timeout.
    count([](ModbusStats& s) { ++s.exceptions; });
    rc = modbus_reply_exception(tcp, adu, MODBUS_EXCEPTION_GATEWAY_TARGET);
  } else {
    rc = answer(tcp, adu, length, adu + kMbapLength, length - kMbapLength, false);
  }
  modbus_set_socket(tcp, -1);
  return rc >= 0;
}

int ModbusServer::Impl::answer(modbus_t* ctx, const std::uint8_t* req, int req_length,
                               const std::uint8_t* pdu, int pdu_length, bool broadcast) {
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

void ModbusServer::Impl::service_rtu(short revents, Clock::time_point now) {
  if (!(revents & POLLIN)) {
    lose_rtu("the device reported an error or hang-up", now);
    return;
  }
  // Room beyond the largest RTU frame: libmodbus bounds a frame by its own limit.
  std::array<std::uint8_t, 2 * MODBUS_MAX_ADU_LENGTH> req{};
  const int rc = modbus_receive(rtu, req.data());
  if (rc == 0) return;  // a frame for another unit id (or that unit's reply) on a shared line
  if (rc < 0) {
    const int e = errno;
    if (e == ECONNRESET || e == EIO || e == EBADF || e == ENXIO || e == ENODEV) {
      lose_rtu(modbus_strerror(e), now);
      return;
    }
    // A bad CRC, a frame cut short (ETIMEDOUT) or too long: drop the rest of it so that the
    // next frame starts clean.
    count([](ModbusStats& s) { ++s.malformed; });
    modbus_flush(rtu);
    return;
  }
  if (rc < kRtuOverhead + 1) {
    count([](ModbusStats& s) { ++s.malformed; });
    return;
  }
  const int unit = req[0];
  if (unit != options.unit_id && unit != MODBUS_BROADCAST_ADDRESS) return;
  count([](ModbusStats& s) { ++s.requests; });
  answer(rtu, req.data(), rc, req.data() + 1, rc - kRtuOverhead, unit == MODBUS_BROADCAST_ADDRESS);
}

void ModbusServer::Impl::lose_rtu(const std::string& why, Clock::time_point now) {
  modbus_close(rtu);
  rtu_open = false;
  rtu_reopen_at = now + kRtuReopenPeriod;
  log("Modbus RTU: lost " + options.rtu_device + " (" + why + "); reopening every " +
      std::to_string(kRtuReopenPeriod.count() / 1000) + " s: check the serial adapter");
}

void ModbusServer::Impl::drop(Client& c, const std::string& why) {
  if (c.closed) return;
  count([](ModbusStats& s) { --s.clients; });
  if (!why.empty()) log("Modbus TCP: closed " + c.peer + ": " + why);
  ::close(c.fd);
  c.fd = -1;
  c.closed = true;
}

void ModbusServer::Impl::close_idle(Clock::time_point now) {
  for (Client& c : clients) {
    if (c.closed || now - c.last_request < options.idle_timeout) continue;
    count([](ModbusStats& s) { ++s.idle_closed; });
    drop(c, "no complete request for " + std::to_string(options.idle_timeout.count()) +
                " ms (the idle timeout, plc.idle_timeout_s)");
  }
}

void ModbusServer::Impl::close_all_clients() {
  for (Client& c : clients) {
    if (!c.closed) ::close(c.fd);
  }
  clients.clear();
  count([](ModbusStats& s) { s.clients = 0; });
}

ModbusServer::ModbusServer(PlcLink& link, ModbusServerOptions options)
    : impl_(std::make_unique<Impl>(link, std::move(options))) {
  validate(impl_->options);
  impl_->wake_fd = ::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
  if (impl_->wake_fd < 0) throw PlcError("Modbus server: eventfd failed: " + errno_text(errno));
  // Holding registers 0..117 (the gap 3..99 is refused before libmodbus sees a request) and
  // input registers 100..117.
  impl_->mapping = modbus_mapping_new_start_address(0, 0, 0, 0, 0, kStatusAddress + kStatusCount,
                                                    kStatusAddress, kStatusCount);
  if (!impl_->mapping) throw PlcError("Modbus server: out of memory for the register mapping");
  if (impl_->options.tcp_enabled) impl_->open_tcp();
  if (!impl_->options.rtu_device.empty()) impl_->open_rtu();
}

ModbusServer::~ModbusServer() { stop(); }

void ModbusServer::start() {
  if (impl_->thread.joinable()) return;
  impl_->stopping = false;
  impl_->thread = std::thread([this] { impl_->run(); });
}

void ModbusServer::stop() {
  if (!impl_->thread.joinable()) return;
  impl_->stopping = true;
  const std::uint64_t one = 1;
  [[maybe_unused]] const auto w = ::write(impl_->wake_fd, &one, sizeof one);
  impl_->thread.join();
}

int ModbusServer::tcp_port() const { return impl_->bound_port; }

ModbusStats ModbusServer::stats() const {
  std::lock_guard lock(impl_->stats_mutex);
  return impl_->stats;
}

}  // namespace station::daemon
