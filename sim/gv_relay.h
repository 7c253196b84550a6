// GvRelay: a GigE Vision camera's network face in front of ArvGvFakeCamera, with packet resend.
#pragma once

#include <atomic>
#include <cstdint>
#include <string>
#include <thread>

namespace station::sim {

struct GvRelayConfig {
  // Clients talk GVCP to public_address:3956 and receive GVSP from public_address.
  std::string public_address;
  // The camera behind: its GVCP on camera_address:3956 (another IPv4 address of this host).
  std::string camera_address;
  // Fraction of GVSP packets the relay does not pass on the first time (the camera's packets as
  // they come, leader, payload and trailer alike), chosen by a PRNG seeded with loss_seed.
  double lost_ratio = 0.0;
  std::uint64_t loss_seed = 0;
  // Whether PACKETRESEND is answered from the cache; without it requests are counted, ignored.
  bool answer_resend = true;
  // Frames whose packets are kept for resends (a 1280 x 1024 Mono8 frame is about 1.3 MB).
  int cached_frames = 8;
};

// Counters since construction.
struct GvRelayStatistics {
  std::uint64_t gvcp_commands = 0;       // From clients, passed to the camera.
  std::uint64_t gvsp_packets = 0;        // From the camera.
  std::uint64_t dropped_packets = 0;     // Not passed on the first time (lost_ratio).
  std::uint64_t resend_commands = 0;     // PACKETRESEND received.
  std::uint64_t resent_packets = 0;      // Sent again from the cache.
  std::uint64_t unavailable_packets = 0; // Asked for but no longer (or never) in the cache.
};

// What a real camera's network side does that ArvGvFakeCamera (Aravis 0.8.26) does not: answer
// GVCP PACKETRESEND. The relay owns public_address:3956 and passes every other GVCP command to the
// camera and its acknowledge back, from one socket per client endpoint, so that the camera still
// tells its controlling client from the others. It rewrites the stream channel destination a
// client writes (SCDA 0x0d18, SCP 0x0d00 host port) to its own GVSP socket, and reads of them
// back to the client's values; the camera's GVSP comes to the relay, which keeps the packets of
// the last cached_frames frames, drops lost_ratio of them, passes the rest to the client's
// destination, and re-sends requested packets from the cache (resends are never dropped).
// Discovery is left to the camera (it answers broadcasts itself): FakeGvServer writes the public
// address into the camera's current-IP register, so that clients that find it by serial talk to
// the relay. One thread, poll(2) on every socket.
class GvRelay {
 public:
  // Binds the sockets (throws SimError naming the address when one cannot be bound) and starts
  // the thread.
  explicit GvRelay(GvRelayConfig config);
  ~GvRelay();
  GvRelay(const GvRelay&) = delete;
  GvRelay& operator=(const GvRelay&) = delete;

  void set_lost_ratio(double ratio) { lost_ratio_.store(ratio); }
  GvRelayStatistics statistics() const;

 private:
  void run() noexcept;

  GvRelayConfig config_;
  std::atomic<double> lost_ratio_;
  std::atomic<std::uint64_t> gvcp_commands_{0}, gvsp_packets_{0}, dropped_packets_{0},
      resend_commands_{0}, resent_packets_{0}, unavailable_packets_{0};
  int wake_fd_ = -1;
  int gvcp_fd_ = -1;  // public_address:3956
  int gvsp_fd_ = -1;  // public_address:ephemeral, the destination the camera is given
  std::thread thread_;
};

}  // namespace station::sim
