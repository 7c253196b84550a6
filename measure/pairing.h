// Stereo pairing of stripe points: each left point meets its epipolar line on the right stripe.
#pragma once

#include <span>
#include <vector>

#include <Eigen/Core>

#include "calib/camera.h"
#include "measure/stripe.h"

namespace station::measure {

struct PairingOptions {
  // Right stripe points further apart than this (undistorted px) are not interpolated between:
  // the crossing would fall in a gap of the stripe.
  double max_gap_px = 3.0;
  // Crossings where the right stripe runs within this angle of the epipolar line are rejected:
  // there a small error along the stripe is a large error along the line.
  double min_crossing_angle_deg = 20.0;
  // At most this many left points are paired, evenly spread along the stripes; 0 pairs all.
  int max_pairs = 0;
  // Cap on the search's work: left points times the right runs each one is tested against (times
  // the right segments when the epipole is in view and every segment is tested). A laser stripe
  // gives a few thousand (300 points x about 10 runs on the paper rig); stripes made of noise give
  // millions. Past it pair() throws MeasureError naming the cap, in well under a second.
  long long max_segment_tests = 20000000;
};

// Throws MeasureError naming the field if an option is out of range.
void validate(const PairingOptions& options);

// A matched pair, in distorted pixel coordinates (as the images see them), with the stripe's
// strength and width at each (StripePoint's; on the right interpolated along the crossed segment)
// for the points' expected precision (measure/point_precision.h). 0: not known.
struct StripePair {
  Eigen::Vector2d left_px = Eigen::Vector2d::Zero();
  Eigen::Vector2d right_px = Eigen::Vector2d::Zero();
  double left_strength_dn = 0.0;
  double left_width_px = 0.0;
  double right_strength_dn = 0.0;
  double right_width_px = 0.0;
};

struct PairingStats {
  int left_points = 0;       // left points considered
  int undistort_failed = 0;  // outside the lens model's valid region
  int no_crossing = 0;       // the epipolar line misses the right stripe
  int ambiguous = 0;         // the line crosses the right stripe more than once
  int tangent = 0;           // the crossing is too shallow
  int gap = 0;               // the crossing falls between right points too far apart
  int pairs = 0;
  long long segment_tests = 0;  // the search's planned work (PairingOptions::max_segment_tests)
};

// The epipolar lines of all left points pass through the right epipole: they form a pencil, and
// a line of the pencil is a single angle. Each right polyline is split into runs that are
// monotonic in that angle, so a line's crossings are found by a binary search per run instead of a
// test of every segment, and a left point is kept only if exactly one run crosses its line
// (two branches of the stripe, or a reflection, crossing the same line make it ambiguous).
// Both stripes are undistorted (Camera::undistort_pixel) and the fundamental matrix of the ideal
// pixels (calib::fundamental_matrix) is used. The crossing is found on the crossed segment's
// Catmull-Rom cubic through its polyline neighbours (a chord of a curved stripe lies inside it:
// 1/(8 R) px at mid-segment for points 1 px apart, R the radius of curvature in px) and returned
// in distorted coordinates with the same curve parameter.
// Keeps its buffers; reuse it from frame to frame.
class StereoPairer {
 public:
  StereoPairer(const calib::Camera& left, const calib::Camera& right,
               const PairingOptions& options);

  // Throws MeasureError when the search would pass options.max_segment_tests.
  void pair(const Polylines& left, const Polylines& right, std::vector<StripePair>* out);
  const PairingStats& stats() const { return stats_; }

  // pair() in steps, so that two threads can share it: prepare() the right stripe, plan() the
  // search of the left points (it throws where pair() would), then search() parts of the left
  // points: const, so several threads may search at once, each into its own output and
  // statistics. The parts' outputs in order, and their statistics summed with plan()'s
  // (merge()), are pair()'s.
  void prepare(const Polylines& right);
  PairingStats plan(const Polylines& left) const;
  // Part `part` of `parts` of the left points that pair() visits (as many in each, in order).
  void search(const Polylines& left, int part, int parts, std::vector<StripePair>* out,
              PairingStats* stats) const;
  static void merge(const PairingStats& part, PairingStats* total);

 private:
  double line_angle(const Eigen::Vector3d& left_ideal) const;
  double point_angle(const Eigen::Vector2d& right_ideal) const;
  // The right stripe point where `line` (normalised, ideal px) crosses segment k, k + 1 of
  // right_points_, in distorted px.
  Eigen::Vector2d crossing(const Eigen::Vector3d& line, int k) const;

  calib::Camera left_;
  calib::Camera right_;
  PairingOptions options_;
  Eigen::Matrix3d F_;
  Eigen::Vector3d u0_, u1_, v0_, v1_;  // the pencil's basis, from the SVD of F
  double s0_ = 1.0, s1_ = 1.0;
  double reference_angle_ = 0.0;
  bool epipole_in_view_ = false;  // the pencil wraps around inside the image: test every segment

  struct RightPoint {
    Eigen::Vector2d ideal;
    Eigen::Vector2d distorted;
    double angle;
    double strength, width;
    bool ok;
    int line_begin, line_end;  // its polyline's points in right_points_, [begin, end)
  };
  struct Run {
    int first, last;  // point indices, inclusive; monotonic angle in between
    double lo, hi;
    bool increasing;
  };
  std::vector<RightPoint> right_points_;
  std::vector<Run> runs_;
  PairingStats stats_;
};

// One-shot convenience.
std::vector<StripePair> pair_stripes(const calib::Camera& left, const calib::Camera& right,
                                     const Polylines& left_stripes, const Polylines& right_stripes,
                                     const PairingOptions& options = {},
                                     PairingStats* stats = nullptr);

}  // namespace station::measure
