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

namespace {

// Each camera's optional covariance survives the save: present in both or neither, and equal
// (17 significant digits, then symmetrised on load: the mean of two equal halves).
bool same_covariances(const station::calib::CalibrationData& a,
                      const station::calib::CalibrationData& b) {
  for (std::size_t i = 0; i < a.cameras.size() && i < b.cameras.size(); ++i) {
    const auto& x = a.cameras[i].covariance;
    const auto& y = b.cameras[i].covariance;
    if (x.has_value() != y.has_value()) return false;
    if (x && *x != *y) return false;
  }
  return true;
}

}  // namespace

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
                                        again.laser_plane->source == loaded.laser_plane->source)) &&
               same_covariances(loaded, again);
      });
}
