// Reading a grey image from a file, with its size checked from the header before it is decoded.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include <opencv2/core/mat.hpp>

namespace station::calib {

// What an image may be. A PNG can declare 32768 x 32767 pixels in a file of a few bytes; decoding
// it would allocate gigabytes, so the declared size is checked first.
struct ImageLimits {
  cv::Size expected;                    // non-empty: the image must be exactly this size
  std::int64_t max_pixels = 1LL << 26;  // 67 Mpx: the documented maximum when no size is expected
};

// Reads a grey image (8 or 16 bit; colour is converted to grey) from a regular file. The size is
// read from the file's header (PNG IHDR, PNM header) and checked against `limits` BEFORE any pixel
// is decoded; other formats are refused ("give a PNG"). Throws CalibError naming the file, its
// declared size and the limit (or the expected size). `what` names the image's role
// ("left image", "image", ...).
cv::Mat read_grey_image(const std::string& path, const std::string& what,
                        const ImageLimits& limits = {});

// The same checks, but the image is returned as stored: 8 or 16 bit, grey or colour (BGR, BGRA).
cv::Mat read_image(const std::string& path, const std::string& what,
                   const ImageLimits& limits = {});

// The file size read_grey_image accepts for an image of `pixels` pixels: 8 bytes a pixel (16-bit
// RGBA, uncompressed) and 16 MiB of metadata, so that a file larger than any image it may hold is
// refused before it is read.
std::size_t max_image_file_bytes(std::int64_t pixels);

}  // namespace station::calib
