// Registers the "gpiod" laser and trigger-output backends (libgpiod 1.6).
#pragma once

namespace station::drivers::gpiod {

void register_backend();

}  // namespace station::drivers::gpiod
