// Circle-centre perspective bias (Heikkila 2000): projected outlines and their area centroids.
#include "calib/perspective_bias.h"

#include <cmath>
#include <sstream>

#include <opencv2/imgproc.hpp>

#include "calib/error.h"
#include "calib/target_detect.h"

namespace station::calib {

std::optional<std::vector<Eigen::Vector2d>> project_circle(const Camera& camera,
                                                           const TargetPlane& plane,
                                                           const Eigen::Vector3d& centre,
                                                           double radius_mm, int samples) {
  std::vector<Eigen::Vector2d> outline;
  outline.reserve(samples);
  for (int k = 0; k < samples; ++k) {
    const double a = 2.0 * M_PI * k / samples;
    const Eigen::Vector3d X =
        centre + radius_mm * (std::cos(a) * plane.axis_u + std::sin(a) * plane.axis_v);
    const auto p = camera.project(X);
    if (!p) return std::nullopt;
    outline.push_back(*p);
  }
  return outline;
}

std::optional<Eigen::Vector2d> polygon_centroid(const std::vector<Eigen::Vector2d>& polygon) {
  if (polygon.size() < 3) return std::nullopt;
  // Moments relative to the first vertex keep full precision in cv::moments' float input.
  const Eigen::Vector2d origin = polygon.front();
  std::vector<cv::Point2f> local;
  local.reserve(polygon.size());
  for (const auto& p : polygon) {
    local.emplace_back(static_cast<float>(p.x() - origin.x()),
                       static_cast<float>(p.y() - origin.y()));
  }
  const cv::Moments m = cv::moments(local);
  if (!(std::abs(m.m00) > 0.0)) return std::nullopt;
  return origin + Eigen::Vector2d(m.m10 / m.m00, m.m01 / m.m00);
}

std::optional<Eigen::Vector2d> dot_centre_bias(const Camera& camera, const TargetPlane& plane,
                                               const Eigen::Vector3d& centre, double diameter_mm) {
  const auto c = camera.project(centre);
  if (!c) return std::nullopt;
  const auto outline = project_circle(camera, plane, centre, 0.5 * diameter_mm);
  if (!outline) return std::nullopt;
  const auto g = polygon_centroid(*outline);
  if (!g) return std::nullopt;
  return *g - *c;
}

double correct_perspective_bias(DetectionResult& detection, const Target& target,
                                const Camera& camera) {
  if (target.feature != TargetFeature::kDots || detection.feature != TargetFeature::kDots) {
    throw CalibError("perspective bias correction applies to dot targets only; target '" +
                     target.id + "' has corners, whose image is the image of the corner");
  }
  const Point3List world = target.points();
  double max_bias = 0.0;
  for (auto& p : detection.points) {
    const auto bias =
        dot_centre_bias(camera, target.planes.at(p.plane), world.at(p.id), target.dot_diameter_mm);
    if (!bias) {
      std::ostringstream os;
      os << camera.name << ": target point " << p.id
         << " does not project through the camera; the calibration does not see the target";
      throw CalibError(os.str());
    }
    p.image_px = p.measured_px - *bias;
    max_bias = std::max(max_bias, bias->norm());
  }
  detection.bias_corrected = true;
  return max_bias;
}

}  // namespace station::calib
