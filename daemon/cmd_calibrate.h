// `stationctl calibrate --points CSV`: offline calibration of one camera or a stereo pair.
#pragma once

#include "daemon/command.h"

namespace station::daemon {

Command add_calibrate_command(CLI::App& parent);

}  // namespace station::daemon
