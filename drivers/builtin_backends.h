// The backends compiled into this build, registered into drivers/registry.h on its first use.
#pragma once

#include <string_view>

namespace station::drivers {

void register_builtin_backends();

// For a backend name this build left out ("aravis"), the CMake option that brings it back;
// empty for names that are simply unknown.
std::string_view disabled_backend_option(std::string_view name);

}  // namespace station::drivers
