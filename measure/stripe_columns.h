// Fast stripe centres, one per image column (or row): a Gaussian fit around each column's peak.
#pragma once

#include <vector>

#include <opencv2/core.hpp>

#include "measure/stripe.h"
#include "measure/stripe_extractor.h"

namespace station::measure {

// For a stripe that runs along the image rows (method kColumns; kRows transposes the roles), each
// column's brightest pixel is taken and a Gaussian is fitted to the samples around it by weighted
// least squares on their logarithms (weights I^2, which undo the log's noise amplification;
// H. Guo, "A simple algorithm for fitting a Gaussian function", IEEE SP Magazine 28(5), 2011).
// Saturated samples are left out of the fit, so a clipped stripe is centred by its unclipped
// flanks, symmetrically. Consecutive columns are linked while the centre moves by less than
// max_step_px per column, then cleaned like every stripe.
//
// Cheaper than Steger (one pass over the image, no filtering) but blind to a second stripe in the
// same column and biased for stripes steeper than about 45 degrees to the scan direction.
class ColumnExtractor final : public StripeExtractor {
 public:
  // options.method must be kColumns or kRows.
  explicit ColumnExtractor(const StripeOptions& options);

  // As StripeExtractor::extract and prepare.
  void extract(const cv::Mat& image, const cv::Mat& background, Polylines* out) override;
  void prepare(cv::Size image_size, int type) override;

  const StripeStats& stats() const override { return stats_; }
  const StripeOptions& options() const override { return options_; }

 private:
  template <typename T>
  void scan(const cv::Mat& diff, const cv::Mat& raw, const FrameDepth& depth, Polylines* out,
            cv::Point offset);

  StripeOptions options_;
  cv::Mat diff_;
  std::vector<float> best_;
  std::vector<int> arg_;
  TileMask tiles_;
  PolylineCleaner cleaner_;
  StripeStats stats_;
};

Polylines extract_stripes_columns(const cv::Mat& image, const cv::Mat& background,
                                  const StripeOptions& options);

}  // namespace station::measure
