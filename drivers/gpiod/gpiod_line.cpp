// GpioOutputLine: libgpiod v1 chip lookup, line request and the technician-facing errors.
#include "drivers/gpiod/gpiod_line.h"

#include <gpiod.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <string>

#include "drivers/error.h"

namespace station::drivers::gpiod {
namespace {

constexpr const char* kConsumer = "stationd";

std::string available_chips() {
  std::string list;
  std::error_code ec;
  for (const auto& entry : std::filesystem::directory_iterator("/dev", ec)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind("gpiochip", 0) == 0) list += (list.empty() ? "" : ", ") + name;
  }
  return list.empty() ? "none (no GPIO controller driver is loaded on this host)" : list;
}

bool is_number(std::string_view s) {
  return !s.empty() && s.find_first_not_of("0123456789") == std::string_view::npos;
}

}  // namespace

LineSpec parse_line_spec(std::string_view args) {
  LineSpec spec;
  std::string_view rest = args;
  auto next = [&rest]() {
    const auto colon = rest.find(':');
    std::string_view part = rest.substr(0, colon);
    rest = colon == std::string_view::npos ? std::string_view() : rest.substr(colon + 1);
    return std::string(part);
  };
  spec.chip = next();
  spec.line = next();
  if (!rest.empty()) {
    const std::string flag = next();
    if (flag == "active-low") {
      spec.active_low = true;
    } else if (flag != "active-high") {
      throw DeviceError(ErrorKind::kConfig, "gpiod:" + std::string(args),
                        "unknown flag '" + flag + "': use active-low or active-high");
    }
  }
  if (spec.chip.empty() || spec.line.empty() || !rest.empty()) {
    throw DeviceError(ErrorKind::kConfig, "gpiod:" + std::string(args),
                      "a GPIO line is given as gpiod:CHIP:LINE[:active-low], e.g. "
                      "gpiod:gpiochip0:17 or gpiod:/dev/gpiochip1:4:active-low");
  }
  return spec;
}

GpioOutputLine::GpioOutputLine(const LineSpec& spec)
    : description_("gpiod:" + spec.chip + ":" + spec.line +
                   (spec.active_low ? " (active-low)" : "")) {
  errno = 0;
  chip_ = gpiod_chip_open_lookup(spec.chip.c_str());
  if (chip_ == nullptr) {
    const int err = errno;
    if (err == EACCES || err == EPERM) {
      throw DeviceError(ErrorKind::kPermission, description_,
                        "no permission to open GPIO chip '" + spec.chip +
                            "': add the service user to the group owning /dev/gpiochip* "
                            "(a udev rule), or run as that group");
    }
    throw DeviceError(ErrorKind::kNotFound, description_,
                      "GPIO chip '" + spec.chip + "' not found (" +
                          std::strerror(err != 0 ? err : ENOENT) + "); chips on this host: " +
                          available_chips() + ". gpiodetect lists chips with their labels");
  }
  const unsigned n_lines = gpiod_chip_num_lines(chip_);
  if (is_number(spec.line)) {
    const unsigned long offset = std::stoul(spec.line);
    if (offset >= n_lines) {
      gpiod_chip_close(chip_);
      chip_ = nullptr;
      throw DeviceError(ErrorKind::kNotFound, description_,
                        "GPIO chip '" + spec.chip + "' has lines 0.." +
                            std::to_string(n_lines == 0 ? 0 : n_lines - 1) + ", not line " +
                            spec.line + " (gpioinfo " + spec.chip + " lists them)");
    }
    line_ = gpiod_chip_get_line(chip_, static_cast<unsigned>(offset));
  } else {
    line_ = gpiod_chip_find_line(chip_, spec.line.c_str());
  }
  if (line_ == nullptr) {
    gpiod_chip_close(chip_);
    chip_ = nullptr;
    throw DeviceError(ErrorKind::kNotFound, description_,
                      "no line '" + spec.line + "' on GPIO chip '" + spec.chip + "' (gpioinfo " +
                          spec.chip + " lists the names)");
  }
  const int flags = spec.active_low ? GPIOD_LINE_REQUEST_FLAG_ACTIVE_LOW : 0;
  if (gpiod_line_request_output_flags(line_, kConsumer, flags, 0) != 0) {
    const int err = errno;
    const char* holder = gpiod_line_consumer(line_);
    const std::string who = holder != nullptr ? holder : "another program";
    gpiod_chip_close(chip_);
    chip_ = nullptr;
    line_ = nullptr;
    if (err == EBUSY) {
      throw DeviceError(ErrorKind::kBusy, description_,
                        "the line is in use by '" + who +
                            "': stop that program or pick another "
                            "line");
    }
    throw DeviceError(
        err == EACCES || err == EPERM ? ErrorKind::kPermission : ErrorKind::kIo, description_,
        std::string("requesting the line as an output failed: ") + std::strerror(err));
  }
}

GpioOutputLine::~GpioOutputLine() {
  if (line_ != nullptr) {
    gpiod_line_set_value(line_, 0);
    gpiod_line_release(line_);
  }
  if (chip_ != nullptr) gpiod_chip_close(chip_);
}

void GpioOutputLine::set(bool active) {
  if (gpiod_line_set_value(line_, active ? 1 : 0) != 0) {
    throw DeviceError(ErrorKind::kIo, description_,
                      std::string("setting the line ") + (active ? "active" : "inactive") +
                          " failed: " + std::strerror(errno));
  }
}

void GpioOutputLine::set_inactive_noexcept() noexcept {
  if (line_ != nullptr) gpiod_line_set_value(line_, 0);
}

}  // namespace station::drivers::gpiod
