// The options of a sim camera (open_camera("sim", id, options)) as a struct, and their parser.
#pragma once

#include <string>
#include <vector>

#include "drivers/registry.h"
#include "sim/sim_faults.h"
#include "sim/sim_views.h"

namespace station::sim {

struct SimCameraOptions {
  std::string camera = "left";  // Which camera of the rig: "left" or "right".
  SimSceneSpec scene;
  double noise_scale = 1.0;     // 0: noise-free frames (still rounded and saturated).
  double frame_rate_hz = 25.0;  // TriggerMode::kFreeRun.
  int buffers = 8;              // Frames held for grab(); beyond that they are underruns.
  std::vector<Fault> faults;
  // Transfer time of a frame over a link of this rate, added to the frame's arrival; 0: none.
  double link_mbps = 0.0;
  bool ptp = false;    // Camera clock = host CLOCK_MONOTONIC (PTP-synchronised cameras).
  std::string serial;  // Default "SIM-LEFT" / "SIM-RIGHT".
  std::string station = "default";  // The simulated station whose wiring the camera is on.
};

// Options of open_camera("sim", id, options): id is "left" or "right"; the keys are in
// docs/simulator.md ("The sim backend"). Unknown keys and bad values throw DeviceError(kConfig).
SimCameraOptions parse_sim_camera_options(const std::string& id,
                                          const drivers::BackendOptions& options);

}  // namespace station::sim
