// Stripe pairs to world points, one calib::triangulate call per pair.
#include "measure/triangulate_pairs.h"

#include <cmath>

namespace station::measure {

void triangulate_pairs(const calib::Camera& left, const calib::Camera& right,
                       std::span<const StripePair> pairs, const TriangulationOptions& options,
                       std::vector<Eigen::Vector3d>* points, TriangulationStats* stats) {
  points->clear();
  TriangulationStats s;
  s.pairs = static_cast<int>(pairs.size());
  double sum = 0.0;
  for (const auto& p : pairs) {
    const calib::Triangulated t =
        calib::triangulate(left, right, p.left_px, p.right_px, options.method);
    if (!t.valid) {
      ++s.invalid;
      continue;
    }
    if (t.error_left_px > options.max_reprojection_px ||
        t.error_right_px > options.max_reprojection_px) {
      ++s.rejected;
      continue;
    }
    points->push_back(t.point);
    sum += t.error_left_px * t.error_left_px + t.error_right_px * t.error_right_px;
  }
  s.points = static_cast<int>(points->size());
  s.rms_reprojection_px = s.points > 0 ? std::sqrt(sum / (2.0 * s.points)) : 0.0;
  if (stats) *stats = s;
}

}  // namespace station::measure
