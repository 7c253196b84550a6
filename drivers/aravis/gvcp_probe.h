// GvcpProbe: a quick "is the GigE Vision camera still there?" for disconnect detection.
#pragma once

#include <chrono>
#include <string>

namespace station::drivers::aravis {

enum class ProbeResult {
  kAlive,     // The camera answered a register read.
  kRefused,   // Nothing listens on its control port (host says port unreachable): gone.
  kNoAnswer,  // No answer within the time: cable, power, or an overloaded link.
};

// Aravis notices a lost camera only after its heartbeat gives up (about 7.5 s with 0.8). This
// sends one GVCP READREG of the version register (bootstrap 0x0000) on a socket of its own, which
// GigE Vision devices answer to any host, and waits at most `timeout` per try.
class GvcpProbe {
 public:
  explicit GvcpProbe(std::string ip_address);
  ~GvcpProbe();
  GvcpProbe(const GvcpProbe&) = delete;
  GvcpProbe& operator=(const GvcpProbe&) = delete;

  ProbeResult probe(std::chrono::milliseconds timeout, int tries);

 private:
  std::string address_;
  int fd_ = -1;
  unsigned short request_id_ = 1;
};

}  // namespace station::drivers::aravis
