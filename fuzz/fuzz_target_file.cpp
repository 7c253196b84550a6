// Fuzz target: the target file (YAML through cv::FileStorage), calib::load_target.
//
// Input: the file. An accepted target must survive save_target and load again.
#include <cstddef>
#include <cstdint>
#include <string>

#include "calib/error.h"
#include "calib/target_file.h"
#include "fuzz/fuzz_support.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using station::calib::CalibError;
  const std::string path = station::fuzz::write_input("target.yaml", data, size);
  station::calib::Target target;
  try {
    target = station::calib::load_target(path);
  } catch (const CalibError&) {
    return 0;
  }
  const std::string copy = station::fuzz::scratch().file("resaved-target.yaml");
  try {
    station::calib::save_target(copy, target);
    const station::calib::Target again = station::calib::load_target(copy);
    if (again.planes.size() != target.planes.size() || again.id != target.id)
      station::fuzz::fail("a target file does not read back the same after saving it");
  } catch (const CalibError& e) {
    station::fuzz::fail(std::string("an accepted target file, saved again, is refused: ") +
                        e.what());
  }
  return 0;
}
