// Camera helpers: pixel-format and trigger-mode names.
#include "drivers/camera.h"

#include <time.h>

#include <algorithm>
#include <cctype>
#include <string>

#include <opencv2/core.hpp>

namespace station::drivers {

std::int64_t monotonic_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

std::string_view to_string(PixelFormat format) {
  switch (format) {
    case PixelFormat::kMono8:
      return "Mono8";
    case PixelFormat::kMono12:
      return "Mono12";
    case PixelFormat::kMono16:
      return "Mono16";
  }
  return "unknown";
}

PixelFormat parse_pixel_format(std::string_view text) {
  std::string lower(text);
  std::transform(lower.begin(), lower.end(), lower.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (lower == "mono8") return PixelFormat::kMono8;
  if (lower == "mono12") return PixelFormat::kMono12;
  if (lower == "mono16") return PixelFormat::kMono16;
  throw DeviceError(
      ErrorKind::kConfig, "",
      "unknown pixel format '" + std::string(text) + "': use Mono8, Mono12 or Mono16");
}

std::string_view to_string(TriggerMode mode) {
  switch (mode) {
    case TriggerMode::kFreeRun:
      return "free-run";
    case TriggerMode::kSoftware:
      return "software";
    case TriggerMode::kHardware:
      return "hardware";
  }
  return "unknown";
}

int bytes_per_pixel(PixelFormat format) { return format == PixelFormat::kMono8 ? 1 : 2; }

int cv_type(PixelFormat format) { return format == PixelFormat::kMono8 ? CV_8UC1 : CV_16UC1; }

int bit_depth(PixelFormat format) {
  switch (format) {
    case PixelFormat::kMono8:
      return 8;
    case PixelFormat::kMono12:
      return 12;
    case PixelFormat::kMono16:
      return 16;
  }
  return 16;
}

}  // namespace station::drivers
