// The "sim" backend: the simulated rig's cameras, laser and trigger output in drivers/registry.h.
#pragma once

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

}  // namespace station::sim
