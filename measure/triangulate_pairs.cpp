// Stripe pairs to world points, one calib::triangulate call per pair.
#include "measure/triangulate_pairs.h"

#include <cmath>

namespace station::measure {

void triangulate_each(const calib::Camera& left, const calib::Camera& right,
                      std::span<const StripePair> pairs, calib::TriangulationMethod method,
                      std::span<calib::Triangulated> out) {
  for (size_t i = 0; i < pairs.size(); ++i) {
    out[i] = calib::triangulate(left, right, pairs[i].left_px, pairs[i].right_px, method);
  }
}

void keep_triangulated(std::span<const calib::Triangulated> triangulated,
                       const TriangulationOptions& options, std::vector<Eigen::Vector3d>* points,
                       TriangulationStats* stats, std::vector<int>* kept) {
  points->clear();
  if (kept) kept->clear();
  TriangulationStats s;
  s.pairs = static_cast<int>(triangulated.size());
  double sum = 0.0;
  for (size_t i = 0; i < triangulated.size(); ++i) {
    const calib::Triangulated& t = triangulated[i];
    if (!t.valid) {
      ++s.invalid;
      continue;
    }
    if (!reprojects_within(t, options)) {
      ++s.rejected;
      continue;
    }
    points->push_back(t.point);
    if (kept) kept->push_back(static_cast<int>(i));
    sum += t.error_left_px * t.error_left_px + t.error_right_px * t.error_right_px;
  }
  s.points = static_cast<int>(points->size());
  s.rms_reprojection_px = s.points > 0 ? std::sqrt(sum / (2.0 * s.points)) : 0.0;
  if (stats) *stats = s;
}

void triangulate_pairs(const calib::Camera& left, const calib::Camera& right,
                       std::span<const StripePair> pairs, const TriangulationOptions& options,
                       std::vector<Eigen::Vector3d>* points, TriangulationStats* stats) {
  std::vector<calib::Triangulated> triangulated(pairs.size());
  triangulate_each(left, right, pairs, options.method, triangulated);
  keep_triangulated(triangulated, options, points, stats);
}

}  // namespace station::measure
