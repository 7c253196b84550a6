// Leave-one-out cross-validation over calibrate_camera and triangulate.
#include "calib/cross_validation.h"

#include <cmath>
#include <limits>

#include "calib/error.h"
#include "calib/triangulate.h"

namespace station::calib {

namespace {

template <typename T>
std::vector<T> without(const std::vector<T>& v, size_t i) {
  std::vector<T> out;
  out.reserve(v.size() - 1);
  for (size_t k = 0; k < v.size(); ++k) {
    if (k != i) out.push_back(v[k]);
  }
  return out;
}

double rms_of(const std::vector<double>& v, double* max_out = nullptr) {
  double s = 0.0, m = 0.0;
  int n = 0;
  for (double x : v) {
    if (!std::isfinite(x)) continue;
    s += x * x;
    m = std::max(m, x);
    ++n;
  }
  if (max_out) *max_out = m;
  return n > 0 ? std::sqrt(s / n) : std::numeric_limits<double>::quiet_NaN();
}

}  // namespace

LeaveOneOut leave_one_out(const Point3List& world, const std::vector<Point2List>& image,
                          ImageSize image_size, const RefineOptions& options) {
  constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  const size_t n = world.size();
  const size_t cams = image.size();
  LeaveOneOut r;
  r.error_px.assign(cams, std::vector<double>(n, kNaN));
  if (cams == 2) r.error_mm.assign(n, kNaN);
  for (size_t i = 0; i < n; ++i) {
    const Point3List w = without(world, i);
    std::vector<Camera> fitted;
    try {
      for (size_t c = 0; c < cams; ++c) {
        fitted.push_back(
            calibrate_camera(w, without(image[c], i), image_size, options, "loo").camera);
      }
    } catch (const CalibError&) {
      ++r.failed;
      continue;
    }
    for (size_t c = 0; c < cams; ++c) {
      if (const auto p = fitted[c].project(world[i])) r.error_px[c][i] = (*p - image[c][i]).norm();
    }
    if (cams == 2) {
      const Triangulated t = triangulate(fitted[0], fitted[1], image[0][i], image[1][i]);
      if (t.valid) r.error_mm[i] = (t.point - world[i]).norm();
    }
  }
  for (size_t c = 0; c < cams; ++c) r.rms_px.push_back(rms_of(r.error_px[c]));
  if (cams == 2) r.rms_mm = rms_of(r.error_mm, &r.max_mm);
  return r;
}

}  // namespace station::calib
