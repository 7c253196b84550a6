// Fuzz target: the simulator's rig file (YAML through cv::FileStorage), sim::load_rig.
//
// Input: the file. An accepted rig must survive save_rig and load again.
#include <cstddef>
#include <cstdint>
#include <string>

#include "fuzz/fuzz_support.h"
#include "sim/error.h"
#include "sim/rig_file.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using station::sim::SimRig;
  return station::fuzz::load_save_load<station::sim::SimError>(
      "rig.yaml", data, size, "rig file", station::sim::load_rig, station::sim::save_rig,
      [](const SimRig& rig, const SimRig& again) {
        return again.id == rig.id &&
               again.left.camera.image_size.width == rig.left.camera.image_size.width;
      });
}
