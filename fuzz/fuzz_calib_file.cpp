// Fuzz target: the calibration file (YAML through cv::FileStorage), calib::load_calibration.
//
// Input: the file. An accepted file must survive save_calibration and load again: what the
// loader lets through, the writer must be able to write and the loader to read back.
#include <cstddef>
#include <cstdint>
#include <string>

#include "calib/calib_file.h"
#include "calib/error.h"
#include "fuzz/fuzz_support.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using station::calib::CalibError;
  const std::string path = station::fuzz::write_input("calibration.yaml", data, size);
  station::calib::CalibrationData loaded;
  try {
    loaded = station::calib::load_calibration(path);
  } catch (const CalibError&) {
    return 0;  // refused with the project's error: the expected outcome for most inputs
  }
  const std::string copy = station::fuzz::scratch().file("resaved.yaml");
  try {
    station::calib::save_calibration(copy, loaded);
    const station::calib::CalibrationData again = station::calib::load_calibration(copy);
    if (again.cameras.size() != loaded.cameras.size() ||
        again.rig.has_value() != loaded.rig.has_value() || again.target_id != loaded.target_id)
      station::fuzz::fail("a calibration file does not read back the same after saving it");
  } catch (const CalibError& e) {
    station::fuzz::fail(std::string("an accepted calibration file, saved again, is refused: ") +
                        e.what());
  }
  return 0;
}
