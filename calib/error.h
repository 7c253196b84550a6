// Error type for failures a user can cause in calibration: bad data, bad files, degenerate points.
#pragma once

#include <stdexcept>
#include <string>

namespace station::calib {

// Thrown with a message that names the input, what is wrong with it and what to do about it.
class CalibError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace station::calib
