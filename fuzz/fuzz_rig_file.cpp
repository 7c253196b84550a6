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
  using station::sim::SimError;
  const std::string path = station::fuzz::write_input("rig.yaml", data, size);
  station::sim::SimRig rig;
  try {
    rig = station::sim::load_rig(path);
  } catch (const SimError&) {
    return 0;
  }
  const std::string copy = station::fuzz::scratch().file("resaved-rig.yaml");
  try {
    station::sim::save_rig(copy, rig);
    const station::sim::SimRig again = station::sim::load_rig(copy);
    if (again.id != rig.id ||
        again.left.camera.image_size.width != rig.left.camera.image_size.width)
      station::fuzz::fail("a rig file does not read back the same after saving it");
  } catch (const SimError& e) {
    station::fuzz::fail(std::string("an accepted rig file, saved again, is refused: ") + e.what());
  }
  return 0;
}
