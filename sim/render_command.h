// `station-sim render`: renders a scene for a rig and writes the images and their ground truth.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "calib/target.h"

namespace station::sim {

enum class SceneKind { kTarget, kCylinder };

struct RenderRequest {
  SceneKind scene = SceneKind::kTarget;
  std::string rig_path;                                        // empty: default_rig()
  calib::TargetFeature variant = calib::TargetFeature::kDots;  // target scene
  double diameter_mm = 101.417;                                // cylinder scene
  double laser_tilt_deg = 0.0;                                 // cylinder scene
  std::optional<double> speckle_contrast;                      // cylinder; default: the scene's
  std::uint64_t seed = 1;
  double noise_scale = 1.0;  // 0: noise-free (still quantised)
  // Bit depth of both cameras, overriding the rig's (sim/sensor.h, with_bit_depth): 8, 12 or 16.
  // Above 8 bits the images are 16-bit PNGs holding 0..2^bits - 1 (a Mono12 camera's samples).
  std::optional<int> bit_depth;
  std::string out_dir;
};

struct RenderReport {
  std::vector<std::string> files;  // written, in order
  int left_points = 0;             // target points seen / stripe points (cylinder)
  int right_points = 0;
  double lit_arc_deg = 0.0;  // cylinder
};

// Writes into out_dir (created if needed): left.png, right.png, truth.json, calib.yaml, and
// target.yaml (target) or left_off.png, right_off.png (cylinder). Throws SimError or
// calib::CalibError with a message naming the file or option at fault.
RenderReport run_render(const RenderRequest& request);

// A seed as a command line gives it: a decimal whole number from 0 to 2^64 - 1. Anything else (a
// sign, a fraction, hex, more than 64 bits) throws SimError naming `option`, where a plain
// unsigned option would wrap -1 to 2^64 - 1 or clip an overflow to it without a word.
std::uint64_t parse_seed(const std::string& text, const std::string& option);

}  // namespace station::sim
