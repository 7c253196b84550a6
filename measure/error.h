// Error type for measurement failures a user can cause: bad images, bad options, bad config.
#pragma once

#include <string>

#include "core/error.h"

namespace station::measure {

// Thrown with a message that names the input, what is wrong with it and what to do about it.
// A measurement that merely fails (no stripe, too few points) is not an error: it comes back as
// an `invalid` result with a reason.
class MeasureError : public Error {
 public:
  explicit MeasureError(const std::string& message) : Error(ErrorCode::kMeasure, message) {}
};

}  // namespace station::measure
