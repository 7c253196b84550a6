// `stationctl history`: the stored measurement results, as a table, JSON or CSV.
#pragma once

#include "daemon/command.h"

namespace station::daemon {

// Reads the result database read-only, so it works with stationd running or not.
Command add_history_command(CLI::App& parent);

}  // namespace station::daemon
