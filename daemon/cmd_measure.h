// `stationctl measure --calib C --images L R`: the diameter of a part from two laser frames.
#pragma once

#include "daemon/command.h"

namespace station::daemon {

// Exit status of a measurement that ran but gave no valid diameter (decision `invalid`).
inline constexpr int kExitInvalidMeasurement = 3;

Command add_measure_command(CLI::App& parent);

}  // namespace station::daemon
