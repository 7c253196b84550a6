// GvRelay: GVCP passed through with the stream destination rewritten, GVSP cached, lost and resent.
#include "sim/gv_relay.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/eventfd.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/uio.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <deque>
#include <random>
#include <unordered_map>
#include <utility>
#include <vector>

#include "sim/error.h"

namespace station::sim {
namespace {

using Clock = std::chrono::steady_clock;

// GigE Vision 2.x (Aravis's arvgvcpprivate.h and arvgvspprivate.h keep these private).
constexpr std::uint16_t kGvcpPort = 3956;
constexpr std::uint8_t kGvcpAck = 0x00;
constexpr std::uint8_t kGvcpFlagExtendedIds = 0x10;
constexpr std::uint16_t kPacketResendCmd = 0x0040;
constexpr std::uint16_t kReadRegisterCmd = 0x0080;
constexpr std::uint16_t kReadRegisterAck = 0x0081;
constexpr std::uint16_t kWriteRegisterCmd = 0x0082;
constexpr std::uint16_t kWriteRegisterAck = 0x0083;
constexpr std::uint16_t kReadMemoryCmd = 0x0084;
constexpr std::uint16_t kReadMemoryAck = 0x0085;
constexpr std::uint16_t kWriteMemoryCmd = 0x0086;
constexpr std::uint16_t kWriteMemoryAck = 0x0087;
constexpr std::uint16_t kPendingAck = 0x0089;
constexpr std::uint32_t kStreamChannelPort = 0x0d00;       // SCP0: low 16 bits, host port
constexpr std::uint32_t kStreamChannelAddress = 0x0d18;    // SCDA0: destination IPv4
constexpr std::size_t kGvcpHeader = 8;
constexpr std::uint8_t kGvspExtendedIdFlag = 0x80;        // In the first byte of packet_infos.
constexpr std::uint32_t kGvspPacketIdMask = 0x00ffffff;
constexpr std::size_t kMaxDatagram = 65536;
constexpr std::uint32_t kMaxPacketsPerFrame = 1u << 20;
constexpr std::uint32_t kMaxResendSpan = 1u << 16;
constexpr int kGvspBatch = 32;              // Packets a recvmmsg(2)/sendmmsg(2) call moves.
constexpr int kGvspBatches = 16;            // Batches read before the other sockets get a turn.
constexpr auto kSessionIdle = std::chrono::seconds(10);  // Aravis's heartbeat is once a second.
constexpr std::size_t kMaxSessions = 256;
constexpr std::size_t kMaxPending = 64;

std::uint16_t get16(const std::uint8_t* p) { return static_cast<std::uint16_t>(p[0] << 8 | p[1]); }
std::uint32_t get32(const std::uint8_t* p) {
  return std::uint32_t{p[0]} << 24 | std::uint32_t{p[1]} << 16 | std::uint32_t{p[2]} << 8 | p[3];
}
void put32(std::uint8_t* p, std::uint32_t v) {
  p[0] = static_cast<std::uint8_t>(v >> 24);
  p[1] = static_cast<std::uint8_t>(v >> 16);
  p[2] = static_cast<std::uint8_t>(v >> 8);
  p[3] = static_cast<std::uint8_t>(v);
}

sockaddr_in inet_address(const std::string& address, std::uint16_t port) {
  sockaddr_in sa{};
  sa.sin_family = AF_INET;
  sa.sin_port = htons(port);
  if (inet_pton(AF_INET, address.c_str(), &sa.sin_addr) != 1) {
    throw SimError("relay address '" + address + "' is not an IPv4 address");
  }
  return sa;
}

int bound_socket(const sockaddr_in& sa, const std::string& what) {
  const int fd = ::socket(AF_INET, SOCK_DGRAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
  if (fd < 0) throw SimError(std::string("socket(): ") + std::strerror(errno));
  if (::bind(fd, reinterpret_cast<const sockaddr*>(&sa), sizeof sa) != 0) {
    const int error = errno;
    ::close(fd);
    char text[INET_ADDRSTRLEN] = "?";
    inet_ntop(AF_INET, &sa.sin_addr, text, sizeof text);
    throw SimError("fake camera relay: cannot bind " + what + " on " + text + ":" +
                   std::to_string(ntohs(sa.sin_port)) + ": " + std::strerror(error) +
                   (error == EADDRINUSE ? " (another camera or program listens there)" : ""));
  }
  return fd;
}

void enlarge_buffers(int fd, int bytes) {
  // SO_*BUFFORCE passes net.core.[rw]mem_max for root; the plain options are the fallback.
  if (setsockopt(fd, SOL_SOCKET, SO_RCVBUFFORCE, &bytes, sizeof bytes) != 0) {
    setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &bytes, sizeof bytes);
  }
  if (setsockopt(fd, SOL_SOCKET, SO_SNDBUFFORCE, &bytes, sizeof bytes) != 0) {
    setsockopt(fd, SOL_SOCKET, SO_SNDBUF, &bytes, sizeof bytes);
  }
}

bool same_endpoint(const sockaddr_in& a, const sockaddr_in& b) {
  return a.sin_addr.s_addr == b.sin_addr.s_addr && a.sin_port == b.sin_port;
}

// A command sent on to the camera whose acknowledge the relay has to look at.
struct Pending {
  std::uint16_t command = 0;
  std::vector<std::uint32_t> read_addresses;  // READREG
  std::uint32_t memory_address = 0;           // READMEM
  bool sets_port = false, sets_address = false;
  std::uint16_t port = 0;      // SCP host port the client wrote
  std::uint32_t address = 0;   // SCDA the client wrote, network order
};

// One client endpoint (address and port) and the socket that speaks for it to the camera.
struct Session {
  sockaddr_in client{};
  int fd = -1;
  Clock::time_point last_used;
  std::unordered_map<std::uint16_t, Pending> pending;
};

struct CachedFrame {
  std::uint64_t id = 0;
  bool extended = false;
  std::vector<std::vector<std::uint8_t>> packets;  // By packet id; empty: not received.
};

// A GVSP packet's block (frame) id and packet id, in the standard or the extended-id layout.
bool parse_gvsp(const std::uint8_t* p, std::size_t n, std::uint64_t* frame_id,
                std::uint32_t* packet_id, bool* extended) {
  if (n < 8) return false;
  *extended = (p[4] & kGvspExtendedIdFlag) != 0;
  if (*extended) {
    if (n < 20) return false;
    *frame_id = std::uint64_t{get32(p + 8)} << 32 | get32(p + 12);
    *packet_id = get32(p + 16);
  } else {
    *frame_id = get16(p + 2);
    *packet_id = get32(p + 4) & kGvspPacketIdMask;
  }
  return true;
}

}  // namespace

GvRelay::GvRelay(GvRelayConfig config) : config_(std::move(config)), lost_ratio_(config_.lost_ratio) {
  if (!(config_.lost_ratio >= 0.0 && config_.lost_ratio <= 1.0)) {
    throw SimError("fake camera relay: GVSP loss ratio must be in [0, 1]");
  }
  if (config_.cached_frames < 1) throw SimError("fake camera relay: cache at least one frame");
  const sockaddr_in gvcp = inet_address(config_.public_address, kGvcpPort);
  inet_address(config_.camera_address, kGvcpPort);
  wake_fd_ = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
  if (wake_fd_ < 0) throw SimError(std::string("eventfd(): ") + std::strerror(errno));
  try {
    gvcp_fd_ = bound_socket(gvcp, "GVCP (UDP 3956)");
    gvsp_fd_ = bound_socket(inet_address(config_.public_address, 0), "its GVSP socket");
  } catch (...) {
    if (gvcp_fd_ >= 0) ::close(gvcp_fd_);
    ::close(wake_fd_);
    throw;
  }
  // A whole frame's burst from the camera (about 890 packets of 1.5 kB for 1280 x 1024 Mono8)
  // must fit while the relay thread waits for a core.
  enlarge_buffers(gvsp_fd_, 16 << 20);
  enlarge_buffers(gvcp_fd_, 1 << 20);
  thread_ = std::thread([this] { run(); });
}

GvRelay::~GvRelay() {
  const std::uint64_t one = 1;
  if (::write(wake_fd_, &one, sizeof one) < 0) {
    // The thread also looks at the eventfd on its poll timeout; nothing else to do.
  }
  if (thread_.joinable()) thread_.join();
  ::close(gvsp_fd_);
  ::close(gvcp_fd_);
  ::close(wake_fd_);
}

GvRelayStatistics GvRelay::statistics() const {
  GvRelayStatistics s;
  s.gvcp_commands = gvcp_commands_.load();
  s.gvsp_packets = gvsp_packets_.load();
  s.dropped_packets = dropped_packets_.load();
  s.resend_commands = resend_commands_.load();
  s.resent_packets = resent_packets_.load();
  s.unavailable_packets = unavailable_packets_.load();
  return s;
}

void GvRelay::run() noexcept {
  // The relay stands for a camera's network hardware, which does not wait for the host's CPU:
  // favoured by the scheduler (best effort, it needs root), it adds little to a frame's latency
  // on a loaded host, where the left and right frames' arrival times are compared.
  setpriority(PRIO_PROCESS, static_cast<id_t>(gettid()), -10);
  const sockaddr_in camera = inet_address(config_.camera_address, kGvcpPort);
  const sockaddr_in session_bind = inet_address(config_.camera_address, 0);
  const std::uint32_t public_ip = inet_address(config_.public_address, 0).sin_addr.s_addr;
  sockaddr_in gvsp_local{};
  socklen_t gvsp_local_len = sizeof gvsp_local;
  getsockname(gvsp_fd_, reinterpret_cast<sockaddr*>(&gvsp_local), &gvsp_local_len);
  const std::uint16_t gvsp_port = ntohs(gvsp_local.sin_port);

  std::vector<Session> sessions;
  std::deque<CachedFrame> cache;
  std::mt19937_64 rng(config_.loss_seed);
  // The stream channel destination the controlling client set (and the camera accepted).
  std::uint32_t stream_ip = 0;  // network order
  std::uint16_t stream_port = 0;
  std::vector<std::uint8_t> buffer(kMaxDatagram);
  std::vector<pollfd> fds;

  auto stream_destination = [&](sockaddr_in* out) {
    if (stream_ip == 0 || stream_port == 0) return false;
    *out = sockaddr_in{};
    out->sin_family = AF_INET;
    out->sin_addr.s_addr = stream_ip;
    out->sin_port = htons(stream_port);
    return true;
  };
  auto send_to = [](int fd, const std::uint8_t* data, std::size_t n, const sockaddr_in& to) {
    // Loopback UDP does not block; a full receive buffer at the client is loss it will ask for.
    ::sendto(fd, data, n, MSG_DONTWAIT, reinterpret_cast<const sockaddr*>(&to), sizeof to);
  };
  // The word of a client write to SCP or SCDA as the camera gets it; the client's value is kept
  // in `pending` until the camera acknowledges the write.
  auto rewrite_write = [&](std::uint32_t address, std::uint8_t* value, Pending* pending) {
    if (address == kStreamChannelPort) {
      const std::uint32_t v = get32(value);
      pending->sets_port = true;
      pending->port = static_cast<std::uint16_t>(v & 0xffff);
      if (pending->port != 0) put32(value, (v & 0xffff0000u) | gvsp_port);
    } else if (address == kStreamChannelAddress) {
      pending->sets_address = true;
      std::memcpy(&pending->address, value, 4);
      if (pending->address != 0) std::memcpy(value, &public_ip, 4);
    }
  };
  // The word of a camera's read of SCP or SCDA as the client expects it: its own values back.
  auto rewrite_read = [&](std::uint32_t address, std::uint8_t* value) {
    if (address == kStreamChannelPort) {
      const std::uint32_t v = get32(value);
      if ((v & 0xffff) == gvsp_port && stream_port != 0) put32(value, (v & 0xffff0000u) | stream_port);
    } else if (address == kStreamChannelAddress) {
      std::uint32_t ip = 0;
      std::memcpy(&ip, value, 4);
      if (ip == public_ip && stream_ip != 0) std::memcpy(value, &stream_ip, 4);
    }
  };

  auto handle_resend = [&](const std::uint8_t* p, std::size_t n) {
    resend_commands_.fetch_add(1);
    if (!config_.answer_resend || n < kGvcpHeader + 12) return;
    const bool extended = (p[1] & kGvcpFlagExtendedIds) != 0 && n >= kGvcpHeader + 20;
    const std::uint8_t* d = p + kGvcpHeader;
    std::uint64_t frame_id = get32(d) & 0xffff;
    std::uint32_t first = get32(d + 4), last = get32(d + 8);
    if (extended) {
      frame_id = std::uint64_t{get32(d + 12)} << 32 | get32(d + 16);
    } else {
      first &= kGvspPacketIdMask;
      last &= kGvspPacketIdMask;
    }
    if (last < first || last - first >= kMaxResendSpan) return;
    sockaddr_in to{};
    const CachedFrame* frame = nullptr;
    for (auto it = cache.rbegin(); it != cache.rend(); ++it) {
      if (it->id == frame_id && it->extended == extended) {
        frame = &*it;
        break;
      }
    }
    const bool have_destination = stream_destination(&to);
    for (std::uint32_t id = first;; ++id) {
      if (frame != nullptr && have_destination && id < frame->packets.size() &&
          !frame->packets[id].empty()) {
        send_to(gvsp_fd_, frame->packets[id].data(), frame->packets[id].size(), to);
        resent_packets_.fetch_add(1);
      } else {
        unavailable_packets_.fetch_add(1);
      }
      if (id == last) break;
    }
  };

  auto handle_client_command = [&](std::size_t n, const sockaddr_in& from) {
    std::uint8_t* p = buffer.data();
    if (n < kGvcpHeader) return;
    const std::uint16_t command = get16(p + 2);
    if (command == kPacketResendCmd) {
      handle_resend(p, n);
      return;
    }
    const auto now = Clock::now();
    auto session = std::find_if(sessions.begin(), sessions.end(),
                                [&](const Session& s) { return same_endpoint(s.client, from); });
    if (session == sessions.end()) {
      if (sessions.size() >= kMaxSessions) return;
      Session s;
      s.client = from;
      try {
        s.fd = bound_socket(session_bind, "a client's GVCP socket");
      } catch (const SimError& e) {
        std::fprintf(stderr, "<3>%s\n", e.what());
        return;
      }
      sessions.push_back(std::move(s));
      session = sessions.end() - 1;
    }
    session->last_used = now;
    gvcp_commands_.fetch_add(1);
    Pending pending;
    pending.command = command;
    std::uint8_t* d = p + kGvcpHeader;
    const std::size_t data = n - kGvcpHeader;
    if (command == kWriteRegisterCmd) {
      for (std::size_t off = 0; off + 8 <= data; off += 8) rewrite_write(get32(d + off), d + off + 4, &pending);
    } else if (command == kWriteMemoryCmd && data >= 4) {
      const std::uint32_t base = get32(d);
      for (std::size_t off = 4; off + 4 <= data; off += 4) {
        rewrite_write(base + static_cast<std::uint32_t>(off - 4), d + off, &pending);
      }
    } else if (command == kReadRegisterCmd) {
      for (std::size_t off = 0; off + 4 <= data; off += 4) pending.read_addresses.push_back(get32(d + off));
    } else if (command == kReadMemoryCmd && data >= 4) {
      pending.memory_address = get32(d);
    }
    const bool watch = pending.sets_port || pending.sets_address ||
                       std::any_of(pending.read_addresses.begin(), pending.read_addresses.end(),
                                   [](std::uint32_t a) {
                                     return a == kStreamChannelPort || a == kStreamChannelAddress;
                                   }) ||
                       command == kReadMemoryCmd;
    if (watch) {
      if (session->pending.size() >= kMaxPending) session->pending.clear();  // Never answered.
      session->pending[get16(p + 6)] = std::move(pending);
    }
    send_to(session->fd, p, n, camera);
  };

  auto handle_camera_ack = [&](Session& session, std::size_t n) {
    std::uint8_t* p = buffer.data();
    if (n < kGvcpHeader) return;
    const std::uint16_t command = get16(p + 2);
    const auto it = command == kPendingAck ? session.pending.end() : session.pending.find(get16(p + 6));
    if (it != session.pending.end()) {
      const Pending& pending = it->second;
      std::uint8_t* d = p + kGvcpHeader;
      const std::size_t data = n - kGvcpHeader;
      if ((command == kWriteRegisterAck || command == kWriteMemoryAck) && p[0] == kGvcpAck) {
        if (pending.sets_port) stream_port = pending.port;
        if (pending.sets_address) stream_ip = pending.address;
      } else if (command == kReadRegisterAck) {
        for (std::size_t i = 0; i < pending.read_addresses.size() && 4 * i + 4 <= data; ++i) {
          rewrite_read(pending.read_addresses[i], d + 4 * i);
        }
      } else if (command == kReadMemoryAck && data >= 4) {
        const std::uint32_t base = get32(d);
        for (std::size_t off = 4; off + 4 <= data; off += 4) {
          rewrite_read(base + static_cast<std::uint32_t>(off - 4), d + off);
        }
      }
      session.pending.erase(it);
    }
    send_to(gvcp_fd_, p, n, session.client);
  };

  // Caches the packet; whether to pass it on.
  auto handle_stream_packet = [&](const std::uint8_t* p, std::size_t n) {
    gvsp_packets_.fetch_add(1);
    std::uint64_t frame_id = 0;
    std::uint32_t packet_id = 0;
    bool extended = false;
    if (!parse_gvsp(p, n, &frame_id, &packet_id, &extended)) return false;
    if (packet_id < kMaxPacketsPerFrame) {
      auto frame = std::find_if(cache.rbegin(), cache.rend(), [&](const CachedFrame& f) {
        return f.id == frame_id && f.extended == extended;
      });
      CachedFrame* cached = nullptr;
      if (frame != cache.rend()) {
        cached = &*frame;
      } else {
        CachedFrame fresh;
        if (static_cast<int>(cache.size()) >= config_.cached_frames) {
          fresh = std::move(cache.front());  // Its packet buffers are reused.
          cache.pop_front();
          for (auto& packet : fresh.packets) packet.clear();
        }
        fresh.id = frame_id;
        fresh.extended = extended;
        cache.push_back(std::move(fresh));
        cached = &cache.back();
      }
      if (packet_id >= cached->packets.size()) cached->packets.resize(packet_id + 1);
      cached->packets[packet_id].assign(p, p + n);
    }
    const double u = static_cast<double>(rng() >> 11) * 0x1.0p-53;
    if (u < lost_ratio_.load(std::memory_order_relaxed)) {
      dropped_packets_.fetch_add(1);
      return false;
    }
    return true;
  };
  // A frame is some 900 packets: moved in batches, the relay costs the host a fraction of the
  // system calls of one recv and one send a packet.
  std::vector<std::uint8_t> batch(static_cast<std::size_t>(kGvspBatch) * kMaxDatagram);
  std::vector<iovec> in_iov(kGvspBatch), out_iov(kGvspBatch);
  std::vector<mmsghdr> in_msgs(kGvspBatch), out_msgs(kGvspBatch);
  auto pump_stream = [&] {
    for (int round = 0; round < kGvspBatches; ++round) {
      for (int i = 0; i < kGvspBatch; ++i) {
        in_iov[i] = {batch.data() + static_cast<std::size_t>(i) * kMaxDatagram, kMaxDatagram};
        in_msgs[i] = {};
        in_msgs[i].msg_hdr.msg_iov = &in_iov[i];
        in_msgs[i].msg_hdr.msg_iovlen = 1;
      }
      const int received = ::recvmmsg(gvsp_fd_, in_msgs.data(), kGvspBatch, MSG_DONTWAIT, nullptr);
      if (received <= 0) return;
      sockaddr_in to{};
      const bool have_destination = stream_destination(&to);
      unsigned forward = 0;
      for (int i = 0; i < received; ++i) {
        const auto* p = static_cast<const std::uint8_t*>(in_iov[i].iov_base);
        const std::size_t n = in_msgs[i].msg_len;
        if (!handle_stream_packet(p, n) || !have_destination) continue;
        out_iov[forward] = {const_cast<std::uint8_t*>(p), n};
        out_msgs[forward] = {};
        out_msgs[forward].msg_hdr.msg_name = &to;
        out_msgs[forward].msg_hdr.msg_namelen = sizeof to;
        out_msgs[forward].msg_hdr.msg_iov = &out_iov[forward];
        out_msgs[forward].msg_hdr.msg_iovlen = 1;
        ++forward;
      }
      for (unsigned sent = 0; sent < forward;) {
        const int n = ::sendmmsg(gvsp_fd_, out_msgs.data() + sent, forward - sent, MSG_DONTWAIT);
        if (n <= 0) break;  // A full buffer at the client: loss it will ask for again.
        sent += static_cast<unsigned>(n);
      }
      if (received < kGvspBatch) return;
    }
  };

  for (;;) {
    fds.clear();
    fds.push_back({wake_fd_, POLLIN, 0});
    fds.push_back({gvsp_fd_, POLLIN, 0});
    fds.push_back({gvcp_fd_, POLLIN, 0});
    for (const Session& s : sessions) fds.push_back({s.fd, POLLIN, 0});
    const int ready = ::poll(fds.data(), fds.size(), 1000);
    if (ready < 0 && errno != EINTR) {
      std::fprintf(stderr, "<3>fake camera relay %s: poll(): %s\n", config_.public_address.c_str(),
                   std::strerror(errno));
      break;
    }
    if (fds[0].revents != 0) break;
    if (fds[1].revents != 0) pump_stream();
    if (fds[2].revents != 0) {
      for (;;) {
        sockaddr_in from{};
        socklen_t len = sizeof from;
        const ssize_t n = ::recvfrom(gvcp_fd_, buffer.data(), buffer.size(), MSG_DONTWAIT,
                                     reinterpret_cast<sockaddr*>(&from), &len);
        if (n < 0) break;
        handle_client_command(static_cast<std::size_t>(n), from);
      }
    }
    // Sessions may have been added above: only the ones polled are looked at.
    for (std::size_t k = 3; k < fds.size(); ++k) {
      if (fds[k].revents == 0) continue;
      Session& session = sessions[k - 3];
      for (;;) {
        const ssize_t n = ::recv(session.fd, buffer.data(), buffer.size(), MSG_DONTWAIT);
        if (n < 0) break;
        handle_camera_ack(session, static_cast<std::size_t>(n));
      }
    }
    const auto now = Clock::now();
    sessions.erase(std::remove_if(sessions.begin(), sessions.end(),
                                  [&](const Session& s) {
                                    if (now - s.last_used < kSessionIdle) return false;
                                    ::close(s.fd);
                                    return true;
                                  }),
                   sessions.end());
  }
  for (const Session& s : sessions) ::close(s.fd);
}

}  // namespace station::sim
