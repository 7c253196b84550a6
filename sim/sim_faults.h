// Faults a sim camera injects (sim/sim_camera.h): their kinds and the schedule's text form.
#pragma once

#include <chrono>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace station::sim {

// Faults a sim camera injects on request, each reported by StereoCapture as its own error kind.
enum class FaultKind {
  kDrop,        // The frame arrives incomplete: grab() throws kDroppedFrame (counted as failed).
  kStall,       // The frame never arrives: grab() runs out of time (kTimeout).
  kDisconnect,  // The camera goes away instead of exposing (kDisconnected, callback fired);
                // reconnect() succeeds once Fault::down has passed.
  kDesync,      // The camera's frame counter skips one id (a frame lost inside the camera):
                // the pair's ids no longer fit (kDesync) until StereoCapture resyncs.
  kBlind,       // From this exposure on the camera does not see the laser stripe (its view of
                // the part blocked, a dirty window): laser-on frames show the scene unlit by the
                // laser, as laser-off ones do. Frames keep coming; the measurement must cope.
};

std::string_view to_string(FaultKind kind);

struct Fault {
  FaultKind kind = FaultKind::kDrop;
  // Which exposure: the camera's n-th since it was opened, counting from 1 (reconnects do not
  // restart the count; SimCameraDevice::exposures() tells where it stands).
  std::uint64_t frame = 1;
  std::chrono::milliseconds down{0};  // kDisconnect only: how long the camera stays unreachable.
};

// "drop@5,stall@10,disconnect@20:500ms,desync@30,blind@40": KIND@FRAME, and for disconnect an
// optional
// ":DURATION" (ms or s, default 0: back as soon as reconnect() is called). A count of frames
// cannot say when a camera comes back, since no frame is taken while it is gone, so the return is
// timed. Throws drivers::DeviceError(kConfig) naming the bad item.
std::vector<Fault> parse_faults(std::string_view text);
std::string to_string(const std::vector<Fault>& faults);

}  // namespace station::sim
