// Triangulation of stripe pairs with calib::triangulate (the code behind stationctl triangulate).
#pragma once

#include <span>
#include <vector>

#include <Eigen/Core>

#include "calib/camera.h"
#include "calib/triangulate.h"
#include "measure/pairing.h"
#include "measure/point_precision.h"

namespace station::measure {

struct TriangulationOptions {
  calib::TriangulationMethod method = calib::TriangulationMethod::kOptimal;
  // Pairs whose triangulated point reprojects further than this from either observation are
  // dropped (a mismatch the epipolar pairing could not see, or a point behind a camera).
  double max_reprojection_px = 1.0;
  // The model of each point's expected precision (measure/point_precision.h), for the fits'
  // weights (FitWeights::kExpected).
  PrecisionOptions precision;
};

struct TriangulationStats {
  int pairs = 0;
  int invalid = 0;   // undistortion failed, parallel rays or behind a camera
  int rejected = 0;  // past max_reprojection_px
  int points = 0;
  double rms_reprojection_px = 0.0;  // over the points kept, both images
};

// Whether a triangulated pair reprojects within options.max_reprojection_px in both images: the
// triangulation gate's test for a valid pair (keep_triangulated's, and the calibration share's).
inline bool reprojects_within(const calib::Triangulated& t, const TriangulationOptions& options) {
  return t.error_left_px <= options.max_reprojection_px &&
         t.error_right_px <= options.max_reprojection_px;
}

// World points (mm) of the pairs, in order; `points` is cleared first.
void triangulate_pairs(const calib::Camera& left, const calib::Camera& right,
                       std::span<const StripePair> pairs, const TriangulationOptions& options,
                       std::vector<Eigen::Vector3d>* points, TriangulationStats* stats = nullptr);

// The same in two steps, so that parts of the pairs can be triangulated on several threads:
// out[i] = calib::triangulate of pairs[i] (out as long as pairs), then the points kept and the
// statistics from all of them in order, which are those of triangulate_pairs; `kept`, when given,
// gets the index into `triangulated` of each point kept (parallel to the points).
void triangulate_each(const calib::Camera& left, const calib::Camera& right,
                      std::span<const StripePair> pairs, calib::TriangulationMethod method,
                      std::span<calib::Triangulated> out);
void keep_triangulated(std::span<const calib::Triangulated> triangulated,
                       const TriangulationOptions& options, std::vector<Eigen::Vector3d>* points,
                       TriangulationStats* stats = nullptr, std::vector<int>* kept = nullptr);

}  // namespace station::measure
