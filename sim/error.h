// Error type for failures a user of the simulator can cause: bad rig files, bad options, I/O.
#pragma once

#include <string>

#include "core/error.h"

namespace station::sim {

// Thrown with a message that names the input, what is wrong with it and what to do about it.
class SimError : public Error {
 public:
  explicit SimError(const std::string& message) : Error(ErrorCode::kSim, message) {}
};

}  // namespace station::sim
