// V4L2 buffer -> gray cv::Mat: row copies, and OpenCV's YUYV-to-gray conversion.
#include "drivers/v4l2/pixel_convert.h"

#include <linux/videodev2.h>

#include <bit>
#include <cstring>

#include <opencv2/imgproc.hpp>

namespace station::drivers::v4l2 {

// Y12 and Y16 are little-endian in memory and copied as they are.
static_assert(std::endian::native == std::endian::little);

std::string fourcc_name(std::uint32_t fourcc) {
  std::string name(4, ' ');
  for (int i = 0; i < 4; ++i) {
    const char c = static_cast<char>((fourcc >> (8 * i)) & 0xff);
    name[i] = (c >= 32 && c < 127) ? c : '?';
  }
  return name;
}

bool is_supported_fourcc(std::uint32_t fourcc) {
  return fourcc == V4L2_PIX_FMT_GREY || fourcc == V4L2_PIX_FMT_Y12 || fourcc == V4L2_PIX_FMT_Y16 ||
         fourcc == V4L2_PIX_FMT_YUYV;
}

PixelFormat pixel_format_of(std::uint32_t fourcc) {
  if (fourcc == V4L2_PIX_FMT_Y12) return PixelFormat::kMono12;
  if (fourcc == V4L2_PIX_FMT_Y16) return PixelFormat::kMono16;
  return PixelFormat::kMono8;
}

cv::Mat convert_to_gray(std::uint32_t fourcc, const void* data, std::size_t bytes_used, int width,
                        int height, int bytes_per_line) {
  if (!is_supported_fourcc(fourcc)) {
    throw DeviceError(
        ErrorKind::kUnsupported, "v4l2",
        "pixel format " + fourcc_name(fourcc) + " is not supported: use GREY, Y12, Y16 or YUYV");
  }
  const int sample_bytes = fourcc == V4L2_PIX_FMT_GREY ? 1 : 2;  // YUYV: 2 bytes per pixel.
  const std::size_t packed_row = static_cast<std::size_t>(width) * sample_bytes;
  const std::size_t stride =
      bytes_per_line > 0 ? static_cast<std::size_t>(bytes_per_line) : packed_row;
  const std::size_t needed = stride * (height - 1) + packed_row;
  if (width <= 0 || height <= 0 || stride < packed_row || data == nullptr || bytes_used < needed) {
    throw DeviceError(ErrorKind::kDroppedFrame, "v4l2",
                      "frame of " + std::to_string(bytes_used) + " bytes is short: " +
                          std::to_string(width) + "x" + std::to_string(height) + " " +
                          fourcc_name(fourcc) + " needs " + std::to_string(needed));
  }
  const auto* bytes = static_cast<const std::uint8_t*>(data);
  if (fourcc == V4L2_PIX_FMT_YUYV) {
    // A view onto the driver's buffer; cvtColor writes a fresh, owning image.
    const cv::Mat yuyv(height, width, CV_8UC2, const_cast<std::uint8_t*>(bytes), stride);
    cv::Mat gray;
    cv::cvtColor(yuyv, gray, cv::COLOR_YUV2GRAY_YUYV);
    return gray;
  }
  cv::Mat image(height, width, sample_bytes == 1 ? CV_8UC1 : CV_16UC1);
  for (int row = 0; row < height; ++row) {
    std::memcpy(image.ptr(row), bytes + stride * row, packed_row);
  }
  return image;
}

}  // namespace station::drivers::v4l2
