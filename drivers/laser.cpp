// Laser helpers: state names and the off guard.
#include "drivers/laser.h"

#include <cstdio>
#include <exception>

namespace station::drivers {

std::string_view to_string(LaserState state) { return state == LaserState::kOn ? "on" : "off"; }

LaserOffGuard::~LaserOffGuard() {
  try {
    laser_.off();
  } catch (const std::exception& e) {
    // Nothing above us can act on it any more; a technician must see it in the log.
    std::fprintf(stderr, "<3>laser: switching off %s failed: %s\n", laser_.description().c_str(),
                 e.what());
  }
}

}  // namespace station::drivers
