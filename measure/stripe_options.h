// The options of stripe extraction, their validation, the per-frame counts and the work caps.
#pragma once

#include <opencv2/core.hpp>

#include "measure/stripe_methods.h"

namespace station::measure {

struct StripeOptions {
  StripeMethod method = StripeMethod::kSteger;
  // Expected 1/e^2 full width of the stripe across its direction, px.
  double width_px = 3.0;
  // Steger's smoothing scale; 0 picks max(width_px / (2 sqrt 3), 1) (Steger 1998: sigma >=
  // w / (2 sqrt 3) for a bar of width w keeps a single maximum across the line).
  double sigma_px = 0.0;
  // The camera's lens blur: the sigma (px) of its Gaussian point spread function. A lens blurs a
  // curved stripe in two dimensions, which pulls its ridge towards the centre of curvature like
  // the detector's own smoothing does; Steger's curvature correction takes both out. 0.7 px is
  // the simulator's sensor and a lens of about f/8 on 5 um pixels; to measure a lens's, image a
  // sharp edge (the calibration target) and fit the edge spread.
  double psf_sigma_px = 0.7;
  // Significant bits of the frames, 8..16, or 0 to find them per frame: 8 for 8-bit frames; for
  // 16-bit frames the smallest of 10, 12, 14 and 16 bits that holds the laser-on frame's brightest
  // pixel (a Mono12 camera delivers 0..4095 in 16-bit samples). Float frames are taken as 8-bit DN.
  // Set it when the camera's depth is known: a dim frame can otherwise look shallower than it is.
  int bit_depth = 0;
  // Every level below (contrast, saturation) is in 8-bit DN, whatever the frame: it is multiplied
  // by (2^bits - 1) / 255 for the frame, so that one set of options finds the same stripe in Mono8,
  // Mono12 and Mono16 frames of one scene.
  //
  // Hysteresis on the stripe's peak over the background (after subtracting the laser-off frame):
  // points down to min_contrast_dn are linked, a polyline must reach start_contrast_dn.
  // The low threshold, 5 times the noise of a subtracted pixel, follows a stripe into the dim end
  // of the lit arc where the laser grazes the part, and the fits weight the dimmer points down
  // (docs/measurement.md, "Stripe centres", has the arc and scatter it gains). Without a laser-off
  // frame every pixel over it is searched, so ambient light above it costs time.
  double min_contrast_dn = 15.0;
  double start_contrast_dn = 60.0;
  // Raw level from which a pixel counts as saturated, 8-bit DN; 0 takes the frame's largest value,
  // 2^bits - 1 (float frames are never saturated then).
  double saturation_dn = 0.0;
  // Region searched; an empty rectangle is the whole image. Pixels outside it are never read.
  cv::Rect roi;

  // Cleaning, common to all methods.
  double min_length_px = 20.0;  // shorter polylines (specks, short reflections) are dropped
  int max_polylines = 4;        // only the longest ones are kept
  double max_gap_px = 8.0;      // polyline ends this close, pointing at each other, are joined
  double max_join_angle_deg = 30.0;
  int smooth_half_window = 6;           // points either side in the local quadratic fit
  double max_smooth_residual_px = 0.5;  // points further from it are rejected
  // Where a stripe ends its light fades over a rounded cap, and the last centre or two lean off
  // the line by up to a tenth of a pixel: this much is cut off each end of every polyline.
  double trim_ends_px = 2.0;

  // Column and row methods: largest step across the stripe between neighbouring columns (rows),
  // px per column, and how many empty columns a polyline may skip.
  double max_step_px = 2.0;
  int max_skip = 3;

  // Caps on the work of one frame, so that a frame without a stripe (noise, a lamp, a frame lit
  // all over) fails in bounded time instead of running on: when one is passed the extractor throws
  // MeasureError naming it. The station-sim cylinder (1280 x 1024) gives about 330 line candidates
  // and 3 to 5 linked polylines per camera; a stripe along the whole diagonal would give some 2000
  // candidates. Every stripe point is a candidate (Steger) or an image column or row (column
  // methods), so the points are bounded too. At these caps a frame of noise fails in well under a
  // second (a normal frame takes a few milliseconds).
  int max_candidates = 50000;
  int max_linked_polylines = 1000;
  // Pairs of polyline ends close enough to be joined: none to a handful on a real stripe.
  int max_join_candidates = 20000;
};

// Throws MeasureError naming the field if an option is out of range.
void validate(const StripeOptions& options);

// Steger's smoothing scale: sigma_px, or max(width_px / (2 sqrt 3), 1) when it is 0.
double steger_sigma_px(const StripeOptions& options);
// The variance (px^2) of all the blur between the sheet's light and Steger's centre: the
// detector's smoothing, the lens's PSF and the boxes of the pixel and of the integrated kernel
// (1/12 each). It sets the curvature correction's pull and the tilt-bias profile model's smoothing.
double ridge_blur_variance_px2(const StripeOptions& options);

struct StripeStats {
  int candidates = 0;         // line points found before linking
  int linked_polylines = 0;   // polylines formed by linking, before cleaning
  int joined = 0;             // gaps bridged
  int rejected_smooth = 0;    // points removed as far from the local fit
  int dropped_polylines = 0;  // polylines dropped as too short or beyond max_polylines
  int dropped_points = 0;     // points in those polylines
  int trimmed = 0;            // points cut off the polylines' ends
  int points = 0;             // points kept
  int bit_depth = 0;          // significant bits the levels were scaled for (0: a float frame)
};

// The caps of StripeOptions: throw MeasureError naming the cap, the count and what to check when
// a count passes it. `searched_fraction` < 1: the extractor stopped after that share of its search;
// `stopped_early`: linking stopped at the first polyline over the cap.
void check_candidates(const StripeOptions& options, int candidates, double searched_fraction);
void check_linked_polylines(const StripeOptions& options, int polylines, bool stopped_early);

}  // namespace station::measure
