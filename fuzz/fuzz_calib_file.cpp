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
  using station::calib::CalibrationData;
  return station::fuzz::load_save_load<station::calib::CalibError>(
      "calibration.yaml", data, size, "calibration file", station::calib::load_calibration,
      station::calib::save_calibration,
      [](const CalibrationData& loaded, const CalibrationData& again) {
        return again.cameras.size() == loaded.cameras.size() &&
               again.rig.has_value() == loaded.rig.has_value() &&
               again.target_id == loaded.target_id &&
               again.laser_plane.has_value() == loaded.laser_plane.has_value() &&
               (!loaded.laser_plane || (again.laser_plane->points == loaded.laser_plane->points &&
                                        again.laser_plane->source == loaded.laser_plane->source));
      });
}
