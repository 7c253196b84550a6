// GpioOutputLine: one libgpiod 1.6 output line, requested for "stationd", released on scope exit.
#pragma once

#include <string>
#include <string_view>

struct gpiod_chip;
struct gpiod_line;

namespace station::drivers::gpiod {

// "CHIP:LINE[:active-low]": CHIP is a name ("gpiochip0"), a path ("/dev/gpiochip0"), a number or
// a label; LINE is an offset on the chip or a line name from the device tree.
struct LineSpec {
  std::string chip;
  std::string line;
  bool active_low = false;
};

// Throws DeviceError(kConfig) with the expected form.
LineSpec parse_line_spec(std::string_view args);

class GpioOutputLine {
 public:
  // Requests the line as an output at the inactive level. Throws DeviceError: kNotFound (chip or
  // line missing, with what exists), kPermission, kBusy (with the current consumer).
  explicit GpioOutputLine(const LineSpec& spec);
  ~GpioOutputLine();
  GpioOutputLine(const GpioOutputLine&) = delete;
  GpioOutputLine& operator=(const GpioOutputLine&) = delete;

  // Logical value: 1 = active (after active-low inversion). Throws DeviceError(kIo).
  void set(bool active);
  // For signal handlers: no allocation, no exceptions, one ioctl.
  void set_inactive_noexcept() noexcept;
  // "gpiod:gpiochip0:17 (active-low)".
  const std::string& description() const { return description_; }

 private:
  std::string description_;
  gpiod_chip* chip_ = nullptr;  // Owned: gpiod_chip_close() in the destructor.
  gpiod_line* line_ = nullptr;  // Owned by chip_; released in the destructor.
};

}  // namespace station::drivers::gpiod
