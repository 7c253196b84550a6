// Reading a grey image from a file, with its size checked from the header before it is decoded.
#include "calib/image_file.h"

#include <algorithm>
#include <cstring>
#include <optional>
#include <string_view>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "calib/error.h"
#include "calib/input_file.h"

namespace station::calib {

namespace {

// The size an image file declares, and in which format.
struct Header {
  const char* format;  // "PNG", "PNM"
  std::int64_t width;
  std::int64_t height;
};

std::string named(const std::string& path, const std::string& what) {
  return what + " '" + path + "'";
}

std::uint32_t big_endian32(const unsigned char* p) {
  return (std::uint32_t{p[0]} << 24) | (std::uint32_t{p[1]} << 16) | (std::uint32_t{p[2]} << 8) |
         std::uint32_t{p[3]};
}

// The PNG signature, then the IHDR chunk: length 13, "IHDR", width, height (big-endian), ...
std::optional<Header> png_header(std::string_view data, const std::string& path,
                                 const std::string& what) {
  static constexpr unsigned char kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (data.size() < 8 || std::memcmp(data.data(), kSignature, 8) != 0) return std::nullopt;
  const auto* p = reinterpret_cast<const unsigned char*>(data.data());
  if (data.size() < 8 + 8 + 13 || big_endian32(p + 8) != 13 ||
      std::memcmp(p + 12, "IHDR", 4) != 0) {
    throw CalibError(named(path, what) +
                     " is a damaged PNG file (no IHDR chunk after the signature); give a valid "
                     "PNG image");
  }
  const std::uint32_t width = big_endian32(p + 16);
  const std::uint32_t height = big_endian32(p + 20);
  // PNG limits each side to 2^31 - 1; anything else is corrupt.
  if (width == 0 || height == 0 || width > 0x7fffffffu || height > 0x7fffffffu) {
    throw CalibError(named(path, what) + " is a damaged PNG file (its header declares " +
                     std::to_string(width) + " x " + std::to_string(height) +
                     " pixels); give a valid PNG image");
  }
  return Header{"PNG", width, height};
}

// Netpbm: "P1".."P6", then width, height (and maxval) as decimal numbers separated by white space
// and '#' comments.
std::optional<Header> pnm_header(std::string_view data, const std::string& path,
                                 const std::string& what) {
  if (data.size() < 2 || data[0] != 'P' || data[1] < '1' || data[1] > '6') return std::nullopt;
  const auto damaged = [&](const std::string& why) {
    return CalibError(named(path, what) + " is a damaged PNM file (" + why +
                      "); give a valid PGM or PNG image");
  };
  std::size_t i = 2;
  const auto next_number = [&](const char* name) {
    for (;;) {
      while (i < data.size() && std::strchr(" \t\r\n\v\f", data[i]) != nullptr && data[i] != 0) ++i;
      if (i < data.size() && data[i] == '#') {
        while (i < data.size() && data[i] != '\n') ++i;
        continue;
      }
      break;
    }
    if (i >= data.size() || data[i] < '0' || data[i] > '9') {
      throw damaged(std::string("no ") + name + " in the header");
    }
    std::int64_t v = 0;
    while (i < data.size() && data[i] >= '0' && data[i] <= '9') {
      v = v * 10 + (data[i] - '0');
      if (v > 0x7fffffff) throw damaged(std::string("the ") + name + " is beyond 2^31 - 1");
      ++i;
    }
    return v;
  };
  const std::int64_t width = next_number("width");
  const std::int64_t height = next_number("height");
  if (width == 0 || height == 0) {
    throw damaged("its header declares " + std::to_string(width) + " x " + std::to_string(height) +
                  " pixels");
  }
  if (data[1] != '1' && data[1] != '4') {
    const std::int64_t maxval = next_number("maximum value");
    if (maxval < 1 || maxval > 65535) {
      throw damaged("maximum value " + std::to_string(maxval) + " is not in [1, 65535]");
    }
  }
  return Header{"PNM", width, height};
}

Header read_header(std::string_view data, const std::string& path, const std::string& what) {
  if (auto h = png_header(data, path, what)) return *h;
  if (auto h = pnm_header(data, path, what)) return *h;
  std::string start;
  for (std::size_t i = 0; i < data.size() && i < 4; ++i) {
    const auto c = static_cast<unsigned char>(data[i]);
    start += (c >= 0x20 && c < 0x7f) ? static_cast<char>(c) : '?';
  }
  throw CalibError(named(path, what) + " is not a PNG or PNM image (it starts with '" + start +
                   "'); give a PNG");
}

std::string size_text(std::int64_t w, std::int64_t h) {
  return std::to_string(w) + " x " + std::to_string(h);
}

void check_size(const Header& h, const ImageLimits& limits, const std::string& path,
                const std::string& what) {
  const std::string declared = named(path, what) + " is " + size_text(h.width, h.height) +
                               " pixels (from its " + h.format + " header)";
  if (!limits.expected.empty()) {
    if (h.width != limits.expected.width || h.height != limits.expected.height) {
      throw CalibError(declared + ", but the calibration's images are " +
                       size_text(limits.expected.width, limits.expected.height) +
                       "; give an image of the calibrated camera, or recalibrate");
    }
    return;
  }
  const std::int64_t pixels = h.width * h.height;  // each side < 2^31: no overflow
  if (pixels > limits.max_pixels) {
    throw CalibError(declared + ", " + std::to_string(pixels) + " pixels, more than the limit of " +
                     std::to_string(limits.max_pixels) + "; give a smaller image");
  }
}

}  // namespace

std::size_t max_image_file_bytes(std::int64_t pixels) {
  // At most 2^31 - 1: cv::imdecode takes the bytes as one row of an int-sized Mat.
  const std::int64_t bytes = pixels * 8 + (std::int64_t{16} << 20);
  return static_cast<std::size_t>(std::min<std::int64_t>(bytes, 0x7fffffff));
}

cv::Mat read_image(const std::string& path, const std::string& what, const ImageLimits& limits) {
  const std::int64_t pixels = limits.expected.empty()
                                  ? limits.max_pixels
                                  : std::int64_t{limits.expected.width} * limits.expected.height;
  // One read of the file, whose header is checked before its pixels are decoded from the same
  // bytes: the file cannot change between the check and the decoding.
  const std::string data = read_file_limited(path, what, max_image_file_bytes(pixels));
  const Header h = read_header(data, path, what);
  check_size(h, limits, path, what);
  cv::Mat image;
  try {
    const cv::Mat buffer(1, static_cast<int>(data.size()), CV_8U, const_cast<char*>(data.data()));
    image = cv::imdecode(buffer, cv::IMREAD_ANYDEPTH | cv::IMREAD_ANYCOLOR);
  } catch (const cv::Exception& e) {
    throw CalibError(named(path, what) + " cannot be decoded (" + e.err +
                     "); the file is damaged or truncated: give a valid PNG");
  }
  if (image.empty()) {
    throw CalibError(named(path, what) +
                     " cannot be decoded; the file is damaged or truncated: give a valid PNG");
  }
  if (image.cols != h.width || image.rows != h.height) {
    throw CalibError(named(path, what) + " decodes to " + size_text(image.cols, image.rows) +
                     " pixels, not the " + size_text(h.width, h.height) +
                     " of its header; give a valid PNG");
  }
  if (image.depth() != CV_8U && image.depth() != CV_16U) {
    throw CalibError(named(path, what) +
                     " has a pixel depth other than 8 or 16 bits; give an 8- "
                     "or 16-bit PNG");
  }
  if (image.channels() != 1 && image.channels() != 3 && image.channels() != 4) {
    throw CalibError(named(path, what) + " has " + std::to_string(image.channels()) +
                     " channels; give a grey or colour PNG");
  }
  return image;
}

cv::Mat read_grey_image(const std::string& path, const std::string& what,
                        const ImageLimits& limits) {
  cv::Mat image = read_image(path, what, limits);
  if (image.channels() == 1) return image;
  cv::Mat grey;
  cv::cvtColor(image, grey, image.channels() == 4 ? cv::COLOR_BGRA2GRAY : cv::COLOR_BGR2GRAY);
  return grey;
}

}  // namespace station::calib
