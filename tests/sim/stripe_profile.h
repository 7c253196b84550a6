// Row-wise measurements of a rendered laser stripe against its truth, for the sim tests.
#pragma once

#include <cmath>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "sim/truth.h"

namespace station::sim::testing {

// The stripe of the default scene runs down the image (the sheet is perpendicular to the
// baseline), so its cross-section is an image row: each row that crosses the truth polyline once
// is measured there.
struct RowProfile {
  int row = 0;
  double truth_u = 0.0;     // where the truth polyline crosses the row
  double angle_deg = 0.0;   // truth angle around the axis at that point
  double tilt_rad = 0.0;    // angle of the stripe from the image's vertical
  double centroid_u = 0.0;  // intensity centroid along the row
  double sigma_row = 0.0;   // sqrt of the second central moment along the row, px
  double peak = 0.0;        // largest value in the window
  double sum = 0.0;
  int rows_from_end = 0;  // rows to the nearer end of the truth's run of rows
  // 1/e^2 full width across the stripe: 4 sigma, corrected for the stripe's tilt.
  double width_px() const { return 4.0 * sigma_row * std::cos(tilt_rad); }
};

// `stripe` is a laser-only image (laser on minus laser off), CV_32FC1. Windows are
// +-half_window px around the truth crossing.
inline std::vector<RowProfile> row_profiles(const cv::Mat& stripe,
                                            const std::vector<Eigen::Vector2d>& truth,
                                            const std::vector<double>& angle_deg,
                                            int half_window = 6) {
  std::vector<RowProfile> out;
  for (int y = 0; y < stripe.rows; ++y) {
    int crossings = 0;
    RowProfile p;
    p.row = y;
    for (size_t i = 0; i + 1 < truth.size(); ++i) {
      const double v0 = truth[i].y() - y;
      const double v1 = truth[i + 1].y() - y;
      if (v0 == v1 || v0 * v1 > 0.0 || (v1 == 0.0)) continue;
      const double a = v0 / (v0 - v1);
      p.truth_u = truth[i].x() + a * (truth[i + 1].x() - truth[i].x());
      p.angle_deg = angle_deg[i] + a * (angle_deg[i + 1] - angle_deg[i]);
      const Eigen::Vector2d d = truth[i + 1] - truth[i];
      p.tilt_rad = std::atan2(std::abs(d.x()), std::abs(d.y()));
      ++crossings;
    }
    if (crossings != 1) continue;
    const int x0 = static_cast<int>(std::lround(p.truth_u)) - half_window;
    const int x1 = static_cast<int>(std::lround(p.truth_u)) + half_window;
    if (x0 < 0 || x1 >= stripe.cols) continue;
    double s = 0, sx = 0, sxx = 0, peak = 0;
    for (int x = x0; x <= x1; ++x) {
      const double w = stripe.at<float>(y, x);
      s += w;
      sx += w * x;
      sxx += w * x * x;
      peak = std::max(peak, w);
    }
    if (!(s > 0.0)) continue;
    p.centroid_u = sx / s;
    p.sigma_row = std::sqrt(std::max(sxx / s - p.centroid_u * p.centroid_u, 0.0));
    p.peak = peak;
    p.sum = s;
    out.push_back(p);
  }
  for (auto& p : out) p.rows_from_end = std::min(p.row - out.front().row, out.back().row - p.row);
  return out;
}

inline double median(std::vector<double> v) {
  if (v.empty()) return NAN;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

}  // namespace station::sim::testing
