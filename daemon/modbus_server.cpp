// ModbusServer: the options' checks, opening Modbus TCP and RTU, and the one poll() loop.
#include "daemon/modbus_server.h"

#include <arpa/inet.h>
#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <memory>

#include "daemon/modbus_server_impl.h"

namespace station::daemon {

namespace {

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

ModbusServer::ModbusServer(PlcLink& link, ModbusServerOptions options)
    : impl_(std::make_unique<Impl>(link, std::move(options))) {
  validate(impl_->options);
  impl_->wake_fd = ::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
  if (impl_->wake_fd < 0) {
    throw PlcError("Modbus server: eventfd failed: " + Impl::errno_text(errno));
  }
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
