// Error type for failures a user of the simulator can cause: bad rig files, bad options, I/O.
#pragma once

#include <stdexcept>
#include <string>

namespace station::sim {

// Thrown with a message that names the input, what is wrong with it and what to do about it.
class SimError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace station::sim
