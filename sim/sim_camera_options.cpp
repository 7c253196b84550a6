// Parsing a sim camera's key=value options (docs/simulator.md, "The sim backend").
#include "sim/sim_camera_options.h"

#include <cstdint>

#include "calib/target_file.h"
#include "drivers/backend_options.h"
#include "drivers/error.h"

namespace station::sim {

using drivers::DeviceError;
using drivers::ErrorKind;

SimCameraOptions parse_sim_camera_options(const std::string& id,
                                          const drivers::BackendOptions& options) {
  SimCameraOptions o;
  if (id != "left" && id != "right") {
    throw DeviceError(ErrorKind::kNotFound, "sim:" + id,
                      "the simulated rig has the cameras 'left' and 'right', not '" + id + "'");
  }
  o.camera = id;
  const drivers::OptionReader r(
      "sim:" + id, options,
      {"rig", "scene", "target", "diameter_mm", "laser_tilt_deg", "speckle", "seed", "speckle_pool",
       "noise_scale", "fps", "buffers", "faults", "link_mbps", "ptp", "serial", "station"});
  if (const auto v = r.text("rig")) o.scene.rig_path = *v;
  if (const auto v = r.choice("scene", {"cylinder", "target"})) {
    o.scene.scene = *v == "target" ? SceneKind::kTarget : SceneKind::kCylinder;
  }
  if (const auto v = r.choice("target", {"dots", "corners"})) {
    o.scene.target = *calib::parse_target_feature(*v);
  }
  if (const auto v = r.number("diameter_mm", 1.0, 1000.0)) o.scene.diameter_mm = *v;
  if (const auto v = r.number("laser_tilt_deg", -60.0, 60.0)) o.scene.laser_tilt_deg = *v;
  if (const auto v = r.number("speckle", 0.0, 1.0)) o.scene.speckle_contrast = *v;
  if (const auto v = r.count("seed", 0, UINT64_MAX)) o.scene.seed = *v;
  // 1: the same speckle in every frame.
  if (const auto v = r.integer("speckle_pool", 1, kMaxSpecklePool)) {
    o.scene.speckle_pool = static_cast<int>(*v);
  }
  if (const auto v = r.number("noise_scale", 0.0, 100.0)) o.noise_scale = *v;
  if (const auto v = r.number("fps", 0.1, 10000.0)) o.frame_rate_hz = *v;
  if (const auto v = r.integer("buffers", 1, 1024)) o.buffers = static_cast<int>(*v);
  if (const auto v = r.text("faults")) o.faults = parse_faults(*v);
  if (const auto v = r.number("link_mbps", 0.0, 1e6)) o.link_mbps = *v;
  if (const auto v = r.flag("ptp")) o.ptp = *v;
  if (const auto v = r.text("serial")) o.serial = *v;
  if (const auto v = r.text("station")) o.station = *v;
  return o;
}

}  // namespace station::sim
