// `stationctl measure --calib C --images L R`: the diameter of a part from two laser frames.
#pragma once

#include <ostream>

#include "daemon/command.h"
#include "measure/result.h"

namespace station::daemon {

// Offline: --calib C --images L R [...]; online (no --calib, no --images): stationd measures.
// Exit status: command.h's codes, with kExitInvalidMeasurement when the decision is `invalid`.
Command add_measure_command(CLI::App& parent);

// The text form of a result, as `stationctl measure` prints it.
void print_result(const measure::Result& result, std::ostream& out);

}  // namespace station::daemon
