// Frame handling common to the extractors: input checks, ROI, background subtraction, the levels
// of the frame's bit depth, and the tiles that hold light.
#pragma once

#include <vector>

#include <opencv2/core.hpp>

#include "measure/stripe_options.h"

namespace station::measure {

// Background subtraction: max(on - off, 0) per pixel, as CV_32F (saturating at zero, so that
// noise in the laser-off frame never makes negative light). `off` may be empty: `on` as float.
void subtract_background(const cv::Mat& on, const cv::Mat& off, cv::Mat* out);

// Subtracts in the source depth where that is exact (8 and 16 bit, saturating at zero) and in
// float otherwise; `diff` shares `on` when there is no background. Used by the extractors.
void subtract_background_exact(const cv::Mat& on, const cv::Mat& off, cv::Mat* diff);

// How the options' 8-bit levels apply to one frame (StripeOptions::bit_depth).
struct FrameDepth {
  int bits = 8;               // significant bits; 0 for a float frame
  double dn_scale = 1.0;      // (2^bits - 1) / 255: the options' levels are multiplied by it
  double saturation = 255.0;  // raw level from which a pixel is saturated
};
// The depth of `image` (the laser-on frame, or the part of it that is searched). Throws
// MeasureError when options.bit_depth does not fit the frame: more than 8 bits for an 8-bit frame,
// or a pixel above 2^bit_depth - 1.
FrameDepth frame_depth(const StripeOptions& options, const cv::Mat& image);

// The ROI of the options clipped to the image; throws MeasureError if nothing is left.
cv::Rect effective_roi(const StripeOptions& options, cv::Size image_size);

// Checks an extractor's inputs: one channel, 8U, 16U or 32F, background of the same size and type.
void validate_images(const cv::Mat& image, const cv::Mat& background);

// The tiles of a frame that hold light: a tile x tile px tile is active when one of its pixels
// reaches the threshold over the laser-off frame (max(on - off, 0), as subtract_background_exact;
// `off` empty: `on` itself). Every stripe point lies in an active tile, so the extractors look
// nowhere else. One pass over both frames, the subtraction fused with the maximum over each band of
// tile rows (vectorised; an AVX2 clone on x86-64).
class TileMask {
 public:
  static constexpr int kTile = 32;
  void compute(const cv::Mat& on, const cv::Mat& off, double threshold);
  bool active(int tx, int ty) const { return active_[ty * tiles_x_ + tx] != 0; }
  int tiles_x() const { return tiles_x_; }
  int tiles_y() const { return tiles_y_; }

 private:
  std::vector<char> active_;
  std::vector<unsigned char> acc8_;  // the band's maximum per column, by pixel type
  std::vector<unsigned short> acc16_;
  std::vector<float> acc32_;
  int tiles_x_ = 0;
  int tiles_y_ = 0;
};

}  // namespace station::measure
