// ModbusServer's connections: TCP clients accepted, framed and closed, and the RTU line.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>

#include "daemon/modbus_request.h"
#include "daemon/modbus_server_impl.h"

namespace station::daemon {

namespace {

using modbus::be16;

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

}  // namespace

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
  const bool exception_form = adu[kMbapLength] & 0x80;  // not a request: answer() drops it
  if (unit != options.unit_id && unit != 0 && unit != kTcpBroadcastUnit && !exception_form) {
    // The answer of a gateway whose target does not exist, rather than a silent timeout.
    count([](ModbusStats& s) { ++s.exceptions; });
    rc = modbus_reply_exception(tcp, adu, MODBUS_EXCEPTION_GATEWAY_TARGET);
  } else {
    rc = answer(tcp, adu, length, adu + kMbapLength, length - kMbapLength, false);
  }
  modbus_set_socket(tcp, -1);
  return rc >= 0;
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

}  // namespace station::daemon
