// Input checks, ROI, background subtraction, bit-depth levels and the lit-tile mask.
#include "measure/stripe_levels.h"

#include <algorithm>
#include <limits>
#include <sstream>

#include "measure/error.h"

namespace station::measure {

void validate_images(const cv::Mat& image, const cv::Mat& background) {
  if (image.empty()) throw MeasureError("stripe extraction: the image is empty");
  const int depth = image.depth();
  if (image.channels() != 1 || (depth != CV_8U && depth != CV_16U && depth != CV_32F)) {
    throw MeasureError(
        "stripe extraction: the image must have one channel of 8-bit, 16-bit or float pixels; "
        "convert colour frames to grey first");
  }
  if (!background.empty() &&
      (background.size() != image.size() || background.type() != image.type())) {
    std::ostringstream os;
    os << "stripe extraction: the laser-off frame (" << background.cols << "x" << background.rows
       << ") must have the size and pixel type of the laser-on frame (" << image.cols << "x"
       << image.rows << "); capture both with the same camera settings";
    throw MeasureError(os.str());
  }
}

void subtract_background(const cv::Mat& on, const cv::Mat& off, cv::Mat* out) {
  validate_images(on, off);
  if (off.empty()) {
    on.convertTo(*out, CV_32F);
    return;
  }
  cv::subtract(on, off, *out, cv::noArray(), CV_32F);
  cv::max(*out, 0.0, *out);
}

void subtract_background_exact(const cv::Mat& on, const cv::Mat& off, cv::Mat* diff) {
  if (off.empty()) {
    *diff = on;
    return;
  }
  // cv::subtract saturates 8- and 16-bit results at zero, so these stay exact integers.
  cv::subtract(on, off, *diff);
  if (on.depth() == CV_32F) cv::max(*diff, 0.0, *diff);
}

FrameDepth frame_depth(const StripeOptions& options, const cv::Mat& image) {
  FrameDepth d;
  if (image.depth() == CV_32F) {
    d.bits = 0;
    d.saturation = options.saturation_dn > 0.0 ? options.saturation_dn
                                               : std::numeric_limits<double>::infinity();
    return d;
  }
  if (image.depth() == CV_8U) {
    if (options.bit_depth > 8) {
      std::ostringstream os;
      os << "stripe option bit_depth " << options.bit_depth
         << " does not fit an 8-bit frame; set bit_depth to 0 (from each frame) or 8, or capture "
            "in the camera's deeper pixel format";
      throw MeasureError(os.str());
    }
    d.bits = 8;
  } else {
    double brightest = 0.0;
    cv::minMaxLoc(image, nullptr, &brightest);
    if (options.bit_depth > 0) {
      d.bits = options.bit_depth;
      if (brightest > (1 << d.bits) - 1) {
        std::ostringstream os;
        os << "stripe: the laser-on frame has pixels up to " << brightest << " DN, more than "
           << ((1 << d.bits) - 1) << " of the stripe option bit_depth " << d.bits
           << "; set bit_depth to the camera's pixel format, or 0 (from each frame)";
        throw MeasureError(os.str());
      }
    } else {
      d.bits = 16;
      for (int bits : {10, 12, 14}) {
        if (brightest <= (1 << bits) - 1) {
          d.bits = bits;
          break;
        }
      }
    }
  }
  const double max_dn = (1 << d.bits) - 1;
  d.dn_scale = max_dn / 255.0;
  d.saturation = options.saturation_dn > 0.0 ? options.saturation_dn * d.dn_scale : max_dn;
  return d;
}

cv::Rect effective_roi(const StripeOptions& options, cv::Size image_size) {
  const cv::Rect full(0, 0, image_size.width, image_size.height);
  if (options.roi.empty()) return full;
  const cv::Rect roi = options.roi & full;
  if (roi.width < 8 || roi.height < 8) {
    std::ostringstream os;
    os << "stripe ROI (" << options.roi.x << ", " << options.roi.y << ", " << options.roi.width
       << " x " << options.roi.height << ") leaves less than 8 x 8 px of the " << image_size.width
       << " x " << image_size.height << " image; fix the ROI in the configuration";
    throw MeasureError(os.str());
  }
  return roi;
}

namespace {

template <typename T>
bool any_at_least(const cv::Mat& row, int x0, int x1, double threshold) {
  const T* p = row.ptr<T>(0);
  for (int x = x0; x < x1; ++x) {
    if (p[x] >= threshold) return true;
  }
  return false;
}

}  // namespace

void TileMask::compute(const cv::Mat& diff, double threshold) {
  const int w = diff.cols;
  const int h = diff.rows;
  tiles_x_ = (w + kTile - 1) / kTile;
  tiles_y_ = (h + kTile - 1) / kTile;
  active_.assign(tiles_x_ * tiles_y_, 0);
  const int full_bands = h / kTile;
  for (int part = 0; part < 2; ++part) {
    const int bands = part == 0 ? full_bands : (h % kTile != 0 ? 1 : 0);
    const int rows = part == 0 ? kTile : h % kTile;
    if (bands == 0) continue;
    const int y0 = part == 0 ? 0 : full_bands * kTile;
    // Row k of every band at once: a header with a stride of kTile image rows.
    auto band_rows = [&](int k) {
      return cv::Mat(bands, w, diff.type(), const_cast<uchar*>(diff.ptr(y0 + k)),
                     diff.step[0] * kTile);
    };
    band_rows(0).copyTo(row_max_);
    for (int k = 1; k < rows; ++k) cv::max(row_max_, band_rows(k), row_max_);
    for (int b = 0; b < bands; ++b) {
      const int ty = (part == 0 ? 0 : full_bands) + b;
      const cv::Mat row = row_max_.row(b);
      for (int tx = 0; tx < tiles_x_; ++tx) {
        const int x0 = tx * kTile;
        const int x1 = std::min(w, x0 + kTile);
        bool lit = false;
        switch (diff.depth()) {
          case CV_8U:
            lit = any_at_least<unsigned char>(row, x0, x1, threshold);
            break;
          case CV_16U:
            lit = any_at_least<unsigned short>(row, x0, x1, threshold);
            break;
          default:
            lit = any_at_least<float>(row, x0, x1, threshold);
            break;
        }
        active_[ty * tiles_x_ + tx] = lit ? 1 : 0;
      }
    }
  }
}

}  // namespace station::measure
