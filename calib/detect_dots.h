// Dot detection: blobs that look like imaged circles, and their centres to a few hundredths of a
// pixel by a background-corrected grey-level moment.
#pragma once

#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

namespace station::calib {

struct DotOptions {
  bool dark_dots = true;  // dark dots on a light plate (the printed target), or the reverse
  // Largest dot diameter in the image, px; 0: an eighth of the image's smaller side. Features
  // are separated from the plate by a morphological closing of this size (a black-hat), which
  // also removes slow shading and the step between differently lit planes.
  int max_diameter_px = 0;
  double min_area_px = 12.0;
  double max_aspect = 8.0;          // major / minor axis of the blob's ellipse (foreshortening)
  double min_convexity = 0.85;      // blob area / convex hull area
  double ellipse_tolerance = 0.15;  // |blob area / fitted ellipse area - 1|
  // The moment window is the blob's ellipse grown by margin_px, so that it holds the whole
  // blurred dot; the background is a plane fitted to a ring ring_px wide around it.
  double margin_px = 3.5;
  double ring_px = 3.0;
  // A dot whose background ring deviates from its plane by more than this fraction of the dot's
  // contrast (RMS) sits on an edge or a shadow and is rejected.
  double max_ring_rms = 0.1;
};

struct DotCandidate {
  Eigen::Vector2d centre_px = Eigen::Vector2d::Zero();  // grey-level moment centre
  cv::RotatedRect ellipse;                              // fitted to the blob's outline (coarse)
  double area_px = 0.0;                                 // blob area
  double contrast = 0.0;                                // background minus dot, grey levels
};

// Finds dots in a single-channel 8-bit, 16-bit or float image.
//
// Centre: with w = b(x, y) - I(x, y) (b the background plane, for dark dots), the centre is
// sum(w x) / sum(w) over the window. For a symmetric blur and pixel integration this is the area
// centroid of the imaged dot whatever the blur, which calib/perspective_bias.h then corrects to
// the image of the circle's centre (Heikkila 2000). The background plane removes the bias that
// a sloping background (shading, vignetting) would give a plain moment.
std::vector<DotCandidate> find_dots(const cv::Mat& gray, const DotOptions& options = {});

}  // namespace station::calib
