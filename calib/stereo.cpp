// Stereo rig geometry and calibration.
#include "calib/stereo.h"

#include <cmath>
#include <limits>
#include <numbers>
#include <sstream>
#include <string>

#include <Eigen/Geometry>

#include "calib/error.h"

namespace station::calib {

namespace {

Eigen::Matrix3d skew_matrix(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

double line_distance(const Eigen::Vector3d& line, const Eigen::Vector2d& p) {
  return std::abs(line.dot(p.homogeneous())) / line.head<2>().norm();
}

// RMS reprojection error (px) of the points through a projection matrix; infinite for a point at
// infinity.
double dlt_rms_px(const ProjectionMatrix& P, const Point3List& world, const Point2List& image) {
  double sum = 0.0;
  for (size_t i = 0; i < world.size(); ++i) {
    const Eigen::Vector3d x = P * world[i].homogeneous();
    if (!(std::abs(x.z()) > 0.0)) return std::numeric_limits<double>::infinity();
    sum += (x.hnormalized() - image[i]).squaredNorm();
  }
  return std::sqrt(sum / static_cast<double>(world.size()));
}

// Above this many points the search below (one linear solution per point) is not worth its time.
constexpr size_t kMaxPointsForOutlierSearch = 2000;

// One wrong pixel drags the linear solution so far that good points can end up behind the camera,
// and the failure then names the first of those instead of the wrong one. The point without which
// the linear solution fits the others far better is the wrong one; empty if there is none.
std::string find_inconsistent_point(const Point3List& world, const Point2List& image,
                                    DltMethod method) {
  if (world.size() < 8 || world.size() > kMaxPointsForOutlierSearch) return {};
  try {
    const double all_rms = dlt_rms_px(estimate_projection_dlt(world, image, method), world, image);
    size_t best = 0;
    double best_rms = std::numeric_limits<double>::infinity();
    Point3List w;
    Point2List p;
    for (size_t k = 0; k < world.size(); ++k) {
      w.clear();
      p.clear();
      for (size_t i = 0; i < world.size(); ++i) {
        if (i == k) continue;
        w.push_back(world[i]);
        p.push_back(image[i]);
      }
      const double rms = dlt_rms_px(estimate_projection_dlt(w, p, method), w, p);
      if (rms < best_rms) {
        best_rms = rms;
        best = k;
      }
    }
    if (!(all_rms > 1.0 && all_rms > 10.0 * best_rms)) return {};
    std::ostringstream os;
    os.precision(4);
    os << "point " << best
       << " does not fit the others: without it the linear solution fits them to " << best_rms
       << " px RMS, with it to " << all_rms
       << " px; check that point's pixel and target coordinates";
    return os.str();
  } catch (const CalibError&) {
    return {};  // degenerate without one point: no single point to blame
  }
}

// calibrate_camera, with the blame moved to a point that contradicts the others when there is one.
CameraCalibration calibrate_one(const Point3List& world, const Point2List& px, ImageSize size,
                                const RefineOptions& options, const std::string& name) {
  try {
    return calibrate_camera(world, px, size, options, name);
  } catch (const CalibError&) {
    // The original failure named a point only because the wrong one had moved it.
    const std::string culprit = find_inconsistent_point(world, px, options.dlt);
    if (culprit.empty()) throw;
    throw CalibError(name + ": " + culprit);
  }
}

}  // namespace

RigGeometry rig_geometry(const Camera& left, const Camera& right) {
  RigGeometry g;
  g.R = right.pose.R * left.pose.R.transpose();
  g.t = right.pose.t - g.R * left.pose.t;
  g.baseline_mm = g.t.norm();
  const Eigen::Vector3d zl = left.pose.R.row(2).transpose();
  const Eigen::Vector3d zr = right.pose.R.row(2).transpose();
  g.convergence_deg = std::acos(std::clamp(zl.dot(zr), -1.0, 1.0)) * 180.0 / std::numbers::pi;
  return g;
}

Eigen::Matrix3d fundamental_matrix(const Camera& left, const Camera& right) {
  const RigGeometry g = rig_geometry(left, right);
  const Eigen::Matrix3d E = skew_matrix(g.t) * g.R;
  return right.intrinsics.matrix().inverse().transpose() * E * left.intrinsics.matrix().inverse();
}

double epipolar_rms_px(const Camera& left, const Camera& right, const Point2List& left_px,
                       const Point2List& right_px) {
  const Eigen::Matrix3d F = fundamental_matrix(left, right);
  double sum = 0.0;
  int count = 0;
  for (size_t i = 0; i < left_px.size() && i < right_px.size(); ++i) {
    const auto l = left.undistort_pixel(left_px[i]);
    const auto r = right.undistort_pixel(right_px[i]);
    if (!l || !r) continue;
    const double dr = line_distance(F * l->homogeneous(), *r);
    const double dl = line_distance(F.transpose() * r->homogeneous(), *l);
    sum += dr * dr + dl * dl;
    count += 2;
  }
  return count > 0 ? std::sqrt(sum / count) : std::nan("");
}

StereoCalibration calibrate_stereo(const Point3List& world, const Point2List& left_px,
                                   const Point2List& right_px, ImageSize left_size,
                                   ImageSize right_size, const RefineOptions& options) {
  StereoCalibration s;
  s.left = calibrate_one(world, left_px, left_size, options, "left");
  s.right = calibrate_one(world, right_px, right_size, options, "right");
  s.geometry = rig_geometry(s.left.camera, s.right.camera);
  s.epipolar_rms_px = epipolar_rms_px(s.left.camera, s.right.camera, left_px, right_px);
  return s;
}

}  // namespace station::calib
