// `stationctl triangulate --calib C --points CSV`: 3D points from stereo pixel pairs.
#pragma once

#include "daemon/command.h"

namespace station::daemon {

Command add_triangulate_command(CLI::App& parent);

}  // namespace station::daemon
