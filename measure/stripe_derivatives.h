// The Gaussian derivative images of Steger's detector, straight from the laser-on and laser-off
// frames, over the rectangles that hold the stripe.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include <opencv2/core.hpp>

namespace station::measure {

// out[0 .. n) = max(on - off, 0) as floats, saturating at zero as cv::subtract does for integers
// (subtract_background_exact); `off` null: `on`. The filter's subtraction, and the one Steger's
// exact last step reads its pixels with (measure/stripe_steger.cpp).
void subtract_span(const std::uint8_t* on, const std::uint8_t* off, int n, float* out);
void subtract_span(const std::uint16_t* on, const std::uint16_t* off, int n, float* out);
void subtract_span(const float* on, const float* off, int n, float* out);

// r, rx, ry, rxx, rxy, ryy: the laser-off-subtracted frame correlated with the products of three
// 1-D kernels (orders 0, 1 and 2 of an integrated Gaussian) along x and y, as cv::sepFilter2D
// with cv::BORDER_REPLICATE at the frame's border. The subtraction (saturating at zero, as
// subtract_background_exact) is fused with the row pass and each input row is read once: the
// three row-pass results of the last 2 radius + 1 rows are kept in a ring, and every output row is
// one column pass over them. The kernels must be symmetric (orders 0, 2) and antisymmetric
// (order 1), as Steger's are: each pair of mirrored taps costs one multiply-add per order. Sums
// run in float in registers of 8 lanes (measure/vector_clones.h), with multiply-adds fused in the
// x86-64-v3 clone, so the values equal cv::sepFilter2D's to float rounding
// (tests/measure/test_stripe_derivatives.cpp).
class GaussianDerivatives {
 public:
  enum Index { kR = 0, kRx, kRy, kRxx, kRxy, kRyy };

  // Correlation kernels of order 0, 1 and 2, all of length 2 radius + 1 (CV_32F columns).
  void set_kernels(const cv::Mat kernels[3]);
  int radius() const { return radius_; }

  // Sizes the ring for rectangles up to `max_width` px wide, so that compute() never allocates.
  void reserve(int max_width);

  // Writes out[k](rect) for k = kR .. kRyy. `on` and `off` are the searched frame (the ROI) and
  // its laser-off frame (same size and type, CV_8U, CV_16U or CV_32F; off may be empty); `rect`
  // lies inside them; out[k] are CV_32F images of their size.
  void compute(const cv::Mat& on, const cv::Mat& off, const cv::Rect& rect,
               std::array<cv::Mat, 6>& out);

 private:
  template <typename T>
  void compute_typed(const cv::Mat& on, const cv::Mat& off, const cv::Rect& rect,
                     std::array<cv::Mat, 6>& out);

  int radius_ = 0;
  std::array<std::vector<float>, 3> kernels_;
  // One subtracted input row with the border, rect.width rounded up to 8 lanes + 2 radius.
  std::vector<float> line_;
  std::vector<float> ring_;  // 3 orders x (2 radius + 1) rows x ring_width_ (whole registers)
  int ring_width_ = 0;
};

}  // namespace station::measure
