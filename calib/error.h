// Error type for failures a user can cause in calibration: bad data, bad files, degenerate points.
#pragma once

#include <string>

#include "core/error.h"

namespace station::calib {

// Thrown with a message that names the input, what is wrong with it and what to do about it.
class CalibError : public Error {
 public:
  explicit CalibError(const std::string& message) : Error(ErrorCode::kCalib, message) {}
};

}  // namespace station::calib
