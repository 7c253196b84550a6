// V4L2 buffer -> gray cv::Mat for the formats a measuring camera delivers (GREY, Y12, Y16, YUYV).
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include <opencv2/core/mat.hpp>

#include "drivers/camera.h"

namespace station::drivers::v4l2 {

// "GREY", "YUYV", ... from a V4L2 fourcc code.
std::string fourcc_name(std::uint32_t fourcc);

// Whether convert_to_gray() handles the fourcc, and which PixelFormat it yields.
bool is_supported_fourcc(std::uint32_t fourcc);
PixelFormat pixel_format_of(std::uint32_t fourcc);

// Copies one frame out of a driver buffer (`bytes_per_line` may exceed the packed row size).
// YUYV keeps the luma samples, so a colour webcam still gives a gray image. Y12 and Y16 are
// little-endian 16-bit words. Throws DeviceError(kDroppedFrame) when the buffer holds fewer bytes
// than the format needs, and DeviceError(kUnsupported) for other formats.
cv::Mat convert_to_gray(std::uint32_t fourcc, const void* data, std::size_t bytes_used, int width,
                        int height, int bytes_per_line);

}  // namespace station::drivers::v4l2
