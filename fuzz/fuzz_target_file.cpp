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
  using station::calib::Target;
  return station::fuzz::load_save_load<station::calib::CalibError>(
      "target.yaml", data, size, "target file", station::calib::load_target,
      station::calib::save_target, [](const Target& target, const Target& again) {
        return again.planes.size() == target.planes.size() && again.id == target.id;
      });
}
