// GvcpProbe: one UDP socket connected to the camera's GVCP port; READREG, wait, repeat.
#include "drivers/aravis/gvcp_probe.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <array>
#include <cerrno>
#include <cstdint>
#include <cstring>
#include <utility>

namespace station::drivers::aravis {
namespace {
constexpr std::uint16_t kGvcpPort = 3956;
constexpr std::uint8_t kGvcpKey = 0x42;
constexpr std::uint8_t kFlagAckRequired = 0x01;
constexpr std::uint16_t kReadRegCmd = 0x0080;
constexpr std::uint16_t kReadRegAck = 0x0081;
}  // namespace

GvcpProbe::GvcpProbe(std::string ip_address) : address_(std::move(ip_address)) {
  sockaddr_in peer = {};
  peer.sin_family = AF_INET;
  peer.sin_port = htons(kGvcpPort);
  if (inet_pton(AF_INET, address_.c_str(), &peer.sin_addr) != 1) return;
  fd_ = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  if (fd_ < 0) return;
  // Connected, so that an ICMP port-unreachable comes back as ECONNREFUSED at once.
  if (connect(fd_, reinterpret_cast<const sockaddr*>(&peer), sizeof(peer)) != 0) {
    close(fd_);
    fd_ = -1;
  }
}

GvcpProbe::~GvcpProbe() {
  if (fd_ >= 0) close(fd_);
}

ProbeResult GvcpProbe::probe(std::chrono::milliseconds timeout, int tries) {
  if (fd_ < 0) return ProbeResult::kNoAnswer;
  for (int attempt = 0; attempt < tries; ++attempt) {
    if (++request_id_ == 0) request_id_ = 1;  // GVCP request ids are never 0.
    const std::uint16_t id = request_id_;
    std::array<std::uint8_t, 12> request = {kGvcpKey,
                                            kFlagAckRequired,
                                            kReadRegCmd >> 8,
                                            kReadRegCmd & 0xff,
                                            0,
                                            4,
                                            static_cast<std::uint8_t>(id >> 8),
                                            static_cast<std::uint8_t>(id & 0xff),
                                            0,
                                            0,
                                            0,
                                            0};
    if (send(fd_, request.data(), request.size(), MSG_NOSIGNAL) < 0) {
      if (errno == ECONNREFUSED) return ProbeResult::kRefused;
      continue;
    }
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (true) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
          deadline - std::chrono::steady_clock::now());
      if (left.count() <= 0) break;
      pollfd pfd = {fd_, POLLIN, 0};
      const int ready = poll(&pfd, 1, static_cast<int>(left.count()));
      if (ready <= 0) {
        if (ready < 0 && errno == EINTR) continue;
        break;
      }
      std::array<std::uint8_t, 64> answer{};
      const ssize_t n = recv(fd_, answer.data(), answer.size(), 0);
      if (n < 0) {
        if (errno == ECONNREFUSED) return ProbeResult::kRefused;
        if (errno == EINTR || errno == EAGAIN) continue;
        break;
      }
      // An ACK to our command, whatever its status: something answers GVCP there.
      const std::uint16_t command = static_cast<std::uint16_t>(answer[2] << 8 | answer[3]);
      const std::uint16_t ack_id = static_cast<std::uint16_t>(answer[6] << 8 | answer[7]);
      if (n >= 8 && command == kReadRegAck && ack_id == id) return ProbeResult::kAlive;
    }
  }
  return ProbeResult::kNoAnswer;
}

}  // namespace station::drivers::aravis
