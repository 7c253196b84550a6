// The interface of the stripe extractors, which the pipeline holds one of, made by method name.
#pragma once

#include <opencv2/core.hpp>

#include "measure/stripe_options.h"
#include "measure/stripe_polylines.h"

namespace station::measure {

// A stripe extractor finds the laser stripe's centrelines in one camera's frames. It keeps its
// buffers from frame to frame: make one (make_stripe_extractor, stripe_methods.h) per camera
// stream or one for several of the same size, and reuse it. Calls through this interface cost
// one virtual call per frame; the extractors are final classes, so calls on them by their own
// type are direct.
class StripeExtractor {
 public:
  virtual ~StripeExtractor() = default;

  // Allocates and touches every buffer for images of this size and type (CV_8U, CV_16U or
  // CV_32F), so that the first frame is as fast as the next ones.
  virtual void prepare(cv::Size image_size, int type) = 0;

  // `image`: laser on; `background`: laser off, or empty. One channel, 8U, 16U or 32F, same size
  // and type. The polylines come back in full-image pixel coordinates, longest first. Throws
  // MeasureError for images it cannot read and at the caps of StripeOptions.
  virtual void extract(const cv::Mat& image, const cv::Mat& background, Polylines* out) = 0;

  // The counts of the last extract().
  virtual const StripeStats& stats() const = 0;
  virtual const StripeOptions& options() const = 0;
};

}  // namespace station::measure
