// Steger's sub-pixel line detector for laser stripes of any direction (Steger 1998).
#pragma once

#include <array>
#include <cstdlib>
#include <memory>
#include <vector>

#include <opencv2/core.hpp>

#include "measure/stripe.h"
#include "measure/stripe_curvature.h"
#include "measure/stripe_derivatives.h"
#include "measure/stripe_extractor.h"

namespace station::measure {

// C. Steger, "An unbiased detector of curvilinear structures", IEEE PAMI 20(2), 1998: the stripe
// centre is where the first directional derivative across the line vanishes, found from the
// second-order Taylor expansion of the Gaussian-smoothed image along the Hessian's principal
// direction; line points are then linked into polylines by Steger's linking rules. The centre is
// refined by Newton steps on Lanczos-interpolated derivatives (no pixel locking), then by one
// Newton step on derivatives taken straight from the frames at the sub-pixel position (the
// integrated Gaussian's kernels shifted there), and the smoothing's pull towards the centre of
// curvature is corrected. The last step matters on a stripe that leans from the pixel grid: the
// interpolation's error depends on the sub-pixel phase, and on an exact straight line at 30
// degrees the centres ripple with it by 0.0071 px without the step and 0.00001 px with it
// (tests/measure/test_stripe.cpp, LeaningStripe; docs/measurement.md, "Tilt bias").
//
// Derivatives are computed only in 32 x 32 px tiles that contain light above min_contrast_dn
// (and their neighbours), so a stripe costs in proportion to its length, not to the image.
// Its levels follow the frame's bit depth (StripeOptions::bit_depth) and it stops with
// MeasureError at the caps of StripeOptions. The object keeps its buffers: reuse it from frame to
// frame.
class StegerExtractor final : public StripeExtractor {
 public:
  explicit StegerExtractor(const StripeOptions& options);

  // As StripeExtractor::extract and prepare.
  void extract(const cv::Mat& image, const cv::Mat& background, Polylines* out) override;
  void prepare(cv::Size image_size, int type) override;

  const StripeStats& stats() const override { return stats_; }
  const StripeOptions& options() const override { return options_; }
  double sigma_px() const { return sigma_; }

 private:
  struct Candidate {
    double x, y;       // sub-pixel centre, ROI coordinates
    double nx, ny;     // unit normal across the line
    double strength;   // -(second derivative across the line)
    double amplitude;  // estimated peak over the background, DN
    double width;      // estimated 1/e^2 full width, px
    int px, py;        // the pixel it lies in
  };

  void ensure_buffers(cv::Size roi_size);
  void compute_tiles(const cv::Mat& on, const cv::Mat& off);
  void find_candidates(const cv::Rect& tile);
  bool refine(int px, int py, Candidate* c) const;
  // r .. ryy at (x, y) (ROI coordinates) from the searched frames: the laser-off-subtracted
  // pixels (saturating at zero, as the filter's) correlated with the integrated Gaussian's
  // kernels centred on (x, y), the continuous form of what the filter computes at pixel centres.
  void exact_derivatives(double x, double y, double d[6]) const;
  // One Newton step of the centre (x, y) on exact_derivatives; (x, y) unchanged where the
  // Hessian there is not a bright line's or the step is not a small correction.
  void exact_step(double* x, double* y) const;
  // False if it stopped at the first polyline over options.max_linked_polylines.
  bool link(Polylines* out, const cv::Point& offset);
  int follow(int start, double dx, double dy);

  StripeOptions options_;
  double sigma_ = 1.0;
  int radius_ = 4;
  // A stripe's peak contrast (DN) to -(second derivative) at its centre, for the thresholds.
  double contrast_to_curvature_ = 0.0;
  double dn_scale_ = 1.0;       // the frame's DN per 8-bit DN (FrameDepth)
  double low_threshold_ = 0.0;  // on -(second derivative), in the frame's DN
  double high_threshold_ = 0.0;
  double sigma_stripe_ = 0.75;  // expected profile sigma, width_px / 4
  double expected_st2_ = 1.5;   // its variance after smoothing
  int margin_px_ = 4;           // derivatives are computed this far around the active tiles
  // Distance across the stripe at which its floor is read.
  double side_px() const { return std::max(3.0, 2.5 * std::sqrt(expected_st2_)); }
  GaussianDerivatives filter_;        // the integrated Gaussian's derivatives, subtraction fused
  std::vector<float> lanczos_table_;  // interpolation weights, tabulated over the sub-pixel offset
  // The kernels of orders 0, 1, 2 at the kernel_taps_ pixels from floor(x) - radius_, tabulated
  // over the sub-pixel offset of x (exact_derivatives).
  std::vector<float> kernel_table_;
  int exact_radius_ = 3;
  int kernel_taps_ = 8;
  int kernel_stride_ = 8;                      // kernel_taps_ rounded up to whole registers
  mutable std::vector<float> kernel_scratch_;  // exact_derivatives' kernels and a row
  cv::Mat on_, off_;  // the searched frames (ROI) during extract(); off_ may be empty

  std::array<cv::Mat, 6> deriv_;  // r, rx, ry, rxx, rxy, ryy over the ROI, valid in computed tiles
  // Their memory, and index_'s: one block on huge pages where the kernel gives them (see
  // ensure_buffers).
  std::unique_ptr<void, void (*)(void*)> buffer_memory_{nullptr, std::free};
  TileMask tiles_;
  cv::Mat index_;  // candidate index per pixel, -1 elsewhere (reset after each frame)
  cv::Size buffer_size_;
  std::vector<char> active_;
  struct Run {
    int x0, x1, y0, y1;  // tiles [x0, x1) x [y0, y1)
  };
  std::vector<Run> runs_;
  int tiles_x_ = 0;
  int tiles_y_ = 0;
  std::vector<Candidate> candidates_;
  std::vector<int> order_;
  std::vector<char> used_;
  std::vector<int> forward_;
  std::vector<int> backward_;
  CurvatureCorrection curvature_;
  PolylineCleaner cleaner_;
  StripeStats stats_;
};

// One-shot convenience: a fresh extractor per call.
Polylines extract_stripes_steger(const cv::Mat& image, const cv::Mat& background,
                                 const StripeOptions& options);

}  // namespace station::measure
