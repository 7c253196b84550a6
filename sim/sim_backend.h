// The "sim" backend: the simulated rig's cameras, laser and trigger output in drivers/registry.h.
#pragma once

#include <string>

#include "sim/render_command.h"

namespace station::sim {

// Registers "sim" with drivers::register_camera_backend, register_laser_backend and
// register_trigger_output_backend. Idempotent and thread-safe. sim_backend.cpp's registrar calls
// it when a program that links station::backends starts; then the configuration opens:
//   open_camera("sim", "left" | "right", {{"scene", "cylinder"}, {"faults", "drop@5"}, ...})
//   open_laser("sim") or open_laser("sim:station=line2,state_file=/run/stationd/laser")
//   open_trigger_output("sim") or open_trigger_output("sim:station=line2")
// Devices of one station (option `station`, default "default") share its wiring: the cameras see
// that station's laser light and are triggered by its trigger output. The clean views are
// rendered when a camera is first opened and kept for the next open of the same view. Keys and
// values are in docs/simulator.md ("The sim backend").
void register_backend();

// Every sim camera of `station` (option `station`, default "default") shows `scene` from its
// next exposure on: kTarget for a calibration, kCylinder again after. The target view (the
// camera's `target` variant, dots by default) is rendered on first use and cached. Thread-safe.
//
// Before it returns, show_scene renders what the station's open cameras lack to show `scene`,
// the cameras in parallel (the target: about 0.3-0.6 s, once per camera and variant), so that the
// next frames come as fast as any. A camera opened later is prepared when it opens. Throws
// SimError naming the camera that could not render (a rig file gone since it was opened, say);
// the scene shown is then unchanged.
void show_scene(const std::string& station, SceneKind scene);
// The scene last passed to show_scene for `station`; kCylinder before the first call (each
// camera shows the scene of its own options until then).
SceneKind shown_scene(const std::string& station);

}  // namespace station::sim
