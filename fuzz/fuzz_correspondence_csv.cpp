// Fuzz target: the CSV files of stationctl calibrate --points and stationctl triangulate --points,
// calib::parse_correspondence_csv and calib::parse_pixel_pairs_csv (the stream form that the file
// readers call after their size checks).
//
// Input: the CSV text, given to both parsers.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <sstream>
#include <string>

#include "calib/correspondence_csv.h"
#include "calib/error.h"
#include "fuzz/fuzz_support.h"

namespace {

using station::fuzz::fail;

// What the parsers promise of what they return: one row per point in every list, finite values
// within the documented limit.
void check_point(double v) {
  if (!std::isfinite(v) || std::abs(v) > station::calib::kMaxCsvCoordinate)
    fail("a CSV value beyond the documented limits was accepted");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using station::calib::CalibError;
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    std::istringstream in(text);
    const auto c = station::calib::parse_correspondence_csv(in, "fuzz.csv");
    const std::size_t n = c.world.size();
    if (n == 0 || c.line_numbers.size() != n || c.image.size() != c.camera_names.size() ||
        (c.image.size() != 1 && c.image.size() != 2))
      fail("parse_correspondence_csv returned lists that do not match");
    for (const auto& cam : c.image) {
      if (cam.size() != n) fail("parse_correspondence_csv: a camera has another point count");
      for (const auto& p : cam) {
        check_point(p.x());
        check_point(p.y());
      }
    }
    for (const auto& X : c.world) {
      for (int k = 0; k < 3; ++k) check_point(X[k]);
    }
  } catch (const CalibError&) {
  }
  try {
    std::istringstream in(text);
    const auto p = station::calib::parse_pixel_pairs_csv(in, "fuzz.csv");
    if (p.left.empty() || p.left.size() != p.right.size() || p.line_numbers.size() != p.left.size())
      fail("parse_pixel_pairs_csv returned lists that do not match");
  } catch (const CalibError&) {
  }
  return 0;
}
