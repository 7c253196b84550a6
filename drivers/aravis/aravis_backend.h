// Registers the "aravis" camera backend (GigE Vision and USB3 Vision through libaravis 0.8).
#pragma once

namespace station::drivers::aravis {

void register_backend();

}  // namespace station::drivers::aravis
