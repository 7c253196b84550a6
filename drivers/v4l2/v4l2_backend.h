// Registers the "v4l2" camera backend (Linux video devices, mmap streaming).
#pragma once

namespace station::drivers::v4l2 {

void register_backend();

}  // namespace station::drivers::v4l2
