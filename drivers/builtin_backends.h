// Which hardware backends this build left out, and the CMake option that brings each back.
#pragma once

#include <string_view>

namespace station::drivers {

// For a backend name this build left out ("aravis"), the CMake option that brings it back;
// empty for names that are simply unknown.
std::string_view disabled_backend_option(std::string_view name);

}  // namespace station::drivers
