// Checkerboard corner detection: Harris corners refined to sub-pixel, keeping only the saddle
// points where four squares meet.
#pragma once

#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

namespace station::calib {

struct CornerOptions {
  // Harris & Stephens, "A combined corner and edge detector", Alvey Vision Conference 1988, as
  // the paper uses (sec. 4.1): cv::cornerHarris with these parameters.
  int harris_block_size = 5;
  int harris_aperture = 3;
  double harris_k = 0.04;
  double min_response = 0.01;  // fraction of the image's strongest response
  int nms_radius_px = 4;       // local maxima within this radius are one corner
  // cv::cornerSubPix half window, px; 0: a quarter of the typical corner spacing, in [3, 15].
  int subpix_half_window_px = 0;
  // Saddle test on a circle of this radius (fraction of the sub-pixel half window) around the
  // corner: an inner corner shows four alternating sectors, an L-shaped outer corner of the board
  // or a T-junction two or three.
  double ring_fraction = 0.8;
  double min_ring_contrast = 0.2;  // ring (max - min) / the image's grey range
};

struct CornerCandidate {
  Eigen::Vector2d position_px = Eigen::Vector2d::Zero();
  double response = 0.0;  // Harris response at the pixel maximum
  double saddle = 0.0;    // det of the Hessian of a quadratic fitted around the corner (< 0)
};

// Finds the inner corners of a checkerboard in a single-channel 8-bit, 16-bit or float image:
// Harris response, non-maximum suppression, cv::cornerSubPix, then two tests that only inner
// corners pass. The grey level on a ring around the corner must change sign (about its mean)
// exactly four times, with the opposite sectors alike. The grey level surface, fitted by a
// quadratic over the window, must be a saddle (Hessian determinant < 0): at an inner corner the
// blurred image is point-symmetric, its gradient vanishes and its curvatures have opposite signs.
std::vector<CornerCandidate> find_corners(const cv::Mat& gray, const CornerOptions& options = {});

}  // namespace station::calib
