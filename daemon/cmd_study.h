// `stationctl study`: a type-1 gauge study (Cg, Cgk, bias) of one reference part measured n times.
#pragma once

#include "daemon/command.h"

namespace station::daemon {

// The study ran and its figures were printed, but Cg, Cgk or the resolution check failed: the
// gauge is not capable for this tolerance. After command.h's 0 to 4 (docs/operations.md, "Exit
// codes"); a repeat without a valid result (kExitInvalidMeasurement, unless --allow-invalid) wins
// over it, and it wins over kExitSideOutput (charts not written).
inline constexpr int kExitStudyFailed = 5;

// Online (default): stationd measures --repeats times through its control socket. Offline:
// --results FILE|DIR... (result JSON) or --values FILE (one diameter per line).
Command add_study_command(CLI::App& parent);

}  // namespace station::daemon
