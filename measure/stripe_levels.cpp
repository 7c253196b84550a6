// Input checks, ROI, background subtraction, bit-depth levels and the lit-tile mask.
#include "measure/stripe_levels.h"

#include <algorithm>
#include <limits>
#include <sstream>
#include <type_traits>

#include "measure/error.h"
#include "measure/vector_clones.h"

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

// acc[x] = max(acc[x], on[x] - off[x]) with the difference saturating at zero, as
// subtract_background_exact; `off` null: the raw `on`.
template <typename T>
STATION_VECTOR_CLONES void max_difference(const T* __restrict on, const T* __restrict off, int n,
                                          T* __restrict acc) {
  if (off == nullptr) {
    for (int x = 0; x < n; ++x) acc[x] = std::max(acc[x], on[x]);
    return;
  }
  for (int x = 0; x < n; ++x) {
    const T o = on[x], f = off[x];
    T d;
    if constexpr (std::is_floating_point_v<T>) {
      d = std::max(o - f, T(0));
    } else {
      d = static_cast<T>(o - std::min(o, f));  // written so that it becomes min, sub and max
    }
    acc[x] = std::max(acc[x], d);
  }
}

// The largest of v[0 .. n), n > 0 (a plain loop, which the vectoriser turns into lane-wise
// maxima; std::max_element's iterator it does not).
template <typename T>
STATION_VECTOR_CLONES T span_max(const T* __restrict v, int n) {
  T m = v[0];
  for (int x = 1; x < n; ++x) m = std::max(m, v[x]);
  return m;
}

template <typename T>
void compute_tiles(const cv::Mat& on, const cv::Mat& off, double threshold, int tile, int tiles_x,
                   std::vector<T>& acc, std::vector<char>& active) {
  const int w = on.cols;
  const int h = on.rows;
  acc.resize(w);
  for (int y0 = 0, ty = 0; y0 < h; y0 += tile, ++ty) {
    std::fill(acc.begin(), acc.end(), std::numeric_limits<T>::lowest());
    for (int y = y0; y < std::min(h, y0 + tile); ++y) {
      max_difference(on.ptr<T>(y), off.empty() ? nullptr : off.ptr<T>(y), w, acc.data());
    }
    for (int tx = 0; tx < tiles_x; ++tx) {
      const int x1 = std::min(w, (tx + 1) * tile);
      active[ty * tiles_x + tx] = span_max(acc.data() + tx * tile, x1 - tx * tile) >= threshold;
    }
  }
}

}  // namespace

void TileMask::compute(const cv::Mat& on, const cv::Mat& off, double threshold) {
  CV_Assert(off.empty() || (off.size() == on.size() && off.type() == on.type()));
  tiles_x_ = (on.cols + kTile - 1) / kTile;
  tiles_y_ = (on.rows + kTile - 1) / kTile;
  active_.assign(tiles_x_ * tiles_y_, 0);
  switch (on.depth()) {
    case CV_8U:
      compute_tiles(on, off, threshold, kTile, tiles_x_, acc8_, active_);
      break;
    case CV_16U:
      compute_tiles(on, off, threshold, kTile, tiles_x_, acc16_, active_);
      break;
    default:
      CV_Assert(on.depth() == CV_32F);
      compute_tiles(on, off, threshold, kTile, tiles_x_, acc32_, active_);
      break;
  }
}

}  // namespace station::measure
