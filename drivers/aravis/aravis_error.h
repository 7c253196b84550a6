// Aravis GError -> DeviceError, with a message that says what to check.
#pragma once

#include <string>

#include <glib.h>

#include "drivers/error.h"

namespace station::drivers::aravis {

// `action` says what we were doing ("setting ExposureTime to 5000 us"). Maps the GError's domain
// and code to an ErrorKind and appends the technician's hint for that kind.
DeviceError to_device_error(const GError* error, const std::string& device,
                            const std::string& action);

}  // namespace station::drivers::aravis
