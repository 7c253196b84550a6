// Ground truth of rendered scenes: where target points and the laser stripe really are.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "calib/camera.h"
#include "sim/rig_file.h"
#include "sim/scene.h"
#include "sim/scene_cylinder.h"
#include "sim/scene_target.h"

namespace station::sim {

// The pixel where a world point is seen: its projection (calib::Camera::project), if that lies in
// the image ([-0.5, size - 0.5], pixel centres at integers) and the camera's ray through it
// first meets the scene at the point itself (not hidden behind something).
std::optional<Eigen::Vector2d> visible_projection(const calib::Camera& camera, const Scene& scene,
                                                  const Eigen::Vector3d& X);

// The area centroid of the image of a disc (centre, in-plane unit axes, radius, mm): the polygon
// of `vertices` projected boundary points, by the shoelace formula. Perspective moves it off the
// projection of the centre (by up to a few hundredths of a pixel for the paper's 8 mm dots):
// this, not the projected centre, is what an unbiased blob centroid measures. nullopt if a
// boundary point does not project.
std::optional<Eigen::Vector2d> disc_image_centroid(const calib::Camera& camera,
                                                   const Eigen::Vector3d& centre,
                                                   const Eigen::Vector3d& axis_u,
                                                   const Eigen::Vector3d& axis_v, double radius,
                                                   int vertices = 4096);

struct TargetPointTruth {
  int id = 0;  // index in calib::Target::points()
  std::string plane;
  int row = 0;
  int col = 0;
  Eigen::Vector3d X = Eigen::Vector3d::Zero();
  std::optional<Eigen::Vector2d> left, right;  // projection of the dot centre / the corner
  // Dots only: disc_image_centroid of the dot, when its centre is visible.
  std::optional<Eigen::Vector2d> left_centroid, right_centroid;
};

std::vector<TargetPointTruth> target_truth(const SimRig& rig, const TargetScene& scene);

// Points of the laser's central plane on the part's side, sampled every step_deg of angle
// around the axis, kept where the sheet lights the surface and both cameras see it (the arc that
// stereo can measure). left[i], right[i] and points[i] are the same point.
struct StripeTruth {
  double step_deg = 0.1;
  // Angle around the axis, degrees, from the direction of the laser source (0: facing it).
  std::vector<double> angle_deg;
  std::vector<Eigen::Vector3d> points;
  std::vector<Eigen::Vector2d> left, right;
  std::vector<double> incidence_cos;  // cosine of the laser's angle of incidence
  double lit_arc_deg = 0.0;           // span of angle_deg (0 if empty)
};

StripeTruth stripe_truth(const SimRig& rig, const CylinderScene& scene, double step_deg = 0.1);

// The lit section's axes: minor = diameter; major = diameter / |cos| of the angle between the
// sheet's normal and the axis.
double section_major_axis_mm(const CylinderSceneParams& params);

nlohmann::json to_json(const Eigen::Vector3d& v);
nlohmann::json to_json(const Eigen::Vector2d& v);
nlohmann::json to_json(const SensorModel& sensor);
nlohmann::json to_json(const calib::Camera& camera);
nlohmann::json to_json(const SimRig& rig);
// The "points" array; with_centroids adds "left_centroid" and "right_centroid" (dots).
nlohmann::json to_json(const std::vector<TargetPointTruth>& points, bool with_centroids);
// "stripe": {"left", "right"}, "points_3d", "angle_deg", "incidence_cos", "lit_arc_deg".
nlohmann::json to_json(const StripeTruth& stripe);
nlohmann::json to_json(const CylinderSceneParams& params);

}  // namespace station::sim
