// Ground-truth geometry of the target and of the laser stripe.
#include "sim/truth.h"

#include <cmath>
#include <numbers>
#include <vector>

#include <Eigen/Geometry>

namespace station::sim {

namespace {

bool in_image(const calib::Camera& camera, const Eigen::Vector2d& uv) {
  return uv.x() >= -0.5 && uv.y() >= -0.5 && uv.x() <= camera.image_size.width - 0.5 &&
         uv.y() <= camera.image_size.height - 0.5;
}

}  // namespace

std::optional<Eigen::Vector2d> visible_projection(const calib::Camera& camera, const Scene& scene,
                                                  const Eigen::Vector3d& X) {
  const auto uv = camera.project(X);
  if (!uv || !in_image(camera, *uv)) return std::nullopt;
  const Eigen::Vector3d C = camera.pose.center();
  Ray ray;
  ray.origin = C;
  ray.direction = X - C;
  const RaySample s = scene.trace(ray, 0.0);
  // The first hit is X itself (t = 1), to within a micrometre.
  if (!std::isfinite(s.t) || std::abs(s.t - 1.0) * (X - C).norm() > 1e-3) return std::nullopt;
  return uv;
}

std::optional<Eigen::Vector2d> disc_image_centroid(const calib::Camera& camera,
                                                   const Eigen::Vector3d& centre,
                                                   const Eigen::Vector3d& axis_u,
                                                   const Eigen::Vector3d& axis_v, double radius,
                                                   int vertices) {
  std::vector<Eigen::Vector2d> poly;
  poly.reserve(vertices);
  for (int k = 0; k < vertices; ++k) {
    const double a = 2.0 * std::numbers::pi * k / vertices;
    const auto uv = camera.project(centre + radius * (std::cos(a) * axis_u + std::sin(a) * axis_v));
    if (!uv) return std::nullopt;
    poly.push_back(*uv);
  }
  // Shoelace centroid, relative to the first vertex for precision.
  double area2 = 0.0;
  Eigen::Vector2d acc = Eigen::Vector2d::Zero();
  for (int k = 0; k < vertices; ++k) {
    const Eigen::Vector2d p = poly[k] - poly[0];
    const Eigen::Vector2d q = poly[(k + 1) % vertices] - poly[0];
    const double cross = p.x() * q.y() - q.x() * p.y();
    area2 += cross;
    acc += cross * (p + q);
  }
  if (area2 == 0.0) return std::nullopt;
  return poly[0] + acc / (3.0 * area2);
}

std::vector<TargetPointTruth> target_truth(const SimRig& rig, const TargetScene& scene) {
  const calib::Target& target = scene.target();
  std::vector<TargetPointTruth> out;
  int id = 0;
  for (const auto& plane : target.planes) {
    for (int r = 0; r < plane.rows; ++r) {
      for (int c = 0; c < plane.columns; ++c, ++id) {
        TargetPointTruth t;
        t.id = id;
        t.plane = plane.name;
        t.row = r;
        t.col = c;
        t.X = calib::grid_point(plane, r, c);
        t.left = visible_projection(rig.left.camera, scene, t.X);
        t.right = visible_projection(rig.right.camera, scene, t.X);
        if (target.feature == calib::TargetFeature::kDots) {
          const double radius = 0.5 * target.dot_diameter_mm;
          if (t.left) {
            t.left_centroid =
                disc_image_centroid(rig.left.camera, t.X, plane.axis_u, plane.axis_v, radius);
          }
          if (t.right) {
            t.right_centroid =
                disc_image_centroid(rig.right.camera, t.X, plane.axis_u, plane.axis_v, radius);
          }
        }
        out.push_back(t);
      }
    }
  }
  return out;
}

StripeTruth stripe_truth(const SimRig& rig, const CylinderScene& scene, double step_deg) {
  const CylinderSceneParams& p = scene.params();
  const Eigen::Vector3d a = p.part.axis_direction.normalized();
  const Eigen::Vector3d& A = p.part.axis_point;
  const Eigen::Vector3d& S = p.laser.source;
  const Eigen::Vector3d nL = p.laser.normal.normalized();
  const double radius = 0.5 * p.part.diameter_mm;
  // Angles count from the direction of the source as seen from the axis.
  Eigen::Vector3d e1 = S - A;
  e1 -= e1.dot(a) * a;
  e1.normalize();
  const Eigen::Vector3d e2 = a.cross(e1);
  StripeTruth out;
  out.step_deg = step_deg;
  const double denom = a.dot(nL);
  if (std::abs(denom) < 1e-9) return out;  // sheet parallel to the axis: no section
  const int n = static_cast<int>(std::round(360.0 / step_deg));
  const Eigen::Vector3d CL = rig.left.camera.pose.center();
  const Eigen::Vector3d CR = rig.right.camera.pose.center();
  for (int k = -n / 2; k < n / 2; ++k) {
    const double deg = k * step_deg;
    const double psi = deg * std::numbers::pi / 180.0;
    const Eigen::Vector3d normal = std::cos(psi) * e1 + std::sin(psi) * e2;
    const Eigen::Vector3d on_surface = A + radius * normal;
    // The generator line on_surface + s a meets the central plane at s.
    const double s = (S - on_surface).dot(nL) / denom;
    if (std::abs(s) > 0.5 * p.part.length_mm) continue;
    const Eigen::Vector3d X = on_surface + s * a;
    const Eigen::Vector3d to_source = S - X;
    const double incidence = normal.dot(to_source) / to_source.norm();
    if (!(incidence > 0.0)) continue;
    // The side of a convex part is seen where it faces the camera.
    if (!(normal.dot(CL - X) > 0.0) || !(normal.dot(CR - X) > 0.0)) continue;
    const auto l = rig.left.camera.project(X);
    const auto r = rig.right.camera.project(X);
    if (!l || !r || !in_image(rig.left.camera, *l) || !in_image(rig.right.camera, *r)) continue;
    out.angle_deg.push_back(deg);
    out.points.push_back(X);
    out.left.push_back(*l);
    out.right.push_back(*r);
    out.incidence_cos.push_back(incidence);
  }
  if (!out.angle_deg.empty()) out.lit_arc_deg = out.angle_deg.back() - out.angle_deg.front();
  return out;
}

double section_major_axis_mm(const CylinderSceneParams& params) {
  const double c =
      std::abs(params.part.axis_direction.normalized().dot(params.laser.normal.normalized()));
  return c > 0.0 ? params.part.diameter_mm / c : INFINITY;
}

nlohmann::json to_json(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }
nlohmann::json to_json(const Eigen::Vector2d& v) { return {v.x(), v.y()}; }

nlohmann::json to_json(const SensorModel& s) {
  return {{"bit_depth", s.bit_depth},
          {"exposure_us", s.exposure_us},
          {"full_well_e", s.full_well_e},
          {"read_noise_dn", s.read_noise_dn},
          {"psf_sigma_px", s.psf_sigma_px},
          {"gain", s.gain},
          {"dn_per_electron", s.dn_per_electron()}};
}

nlohmann::json to_json(const calib::Camera& c) {
  nlohmann::json K = nlohmann::json::array();
  const Eigen::Matrix3d Km = c.intrinsics.matrix();
  nlohmann::json R = nlohmann::json::array();
  for (int i = 0; i < 3; ++i) {
    K.push_back({Km(i, 0), Km(i, 1), Km(i, 2)});
    R.push_back({c.pose.R(i, 0), c.pose.R(i, 1), c.pose.R(i, 2)});
  }
  nlohmann::json dist = nlohmann::json::array();
  for (int i = 0; i < calib::distortion_size(c.model); ++i) dist.push_back(c.dist[i]);
  return {{"name", c.name},
          {"image_size", {c.image_size.width, c.image_size.height}},
          {"camera_matrix", K},
          {"distortion_model", std::string(calib::to_string(c.model))},
          {"distortion_coefficients", dist},
          {"R", R},
          {"t", to_json(c.pose.t)},
          {"center", to_json(c.pose.center())}};
}

nlohmann::json to_json(const SimRig& rig) {
  nlohmann::json left = to_json(rig.left.camera);
  left["sensor"] = to_json(rig.left.sensor);
  nlohmann::json right = to_json(rig.right.camera);
  right["sensor"] = to_json(rig.right.sensor);
  return {{"id", rig.id}, {"left", left}, {"right", right}};
}

nlohmann::json to_json(const std::vector<TargetPointTruth>& points, bool with_centroids) {
  nlohmann::json out = nlohmann::json::array();
  const auto opt = [](const std::optional<Eigen::Vector2d>& v) {
    return v ? to_json(*v) : nlohmann::json(nullptr);
  };
  for (const auto& t : points) {
    nlohmann::json j = {{"id", t.id},   {"plane", t.plane},    {"row", t.row},
                        {"col", t.col}, {"X", t.X.x()},        {"Y", t.X.y()},
                        {"Z", t.X.z()}, {"left", opt(t.left)}, {"right", opt(t.right)}};
    if (with_centroids) {
      j["left_centroid"] = opt(t.left_centroid);
      j["right_centroid"] = opt(t.right_centroid);
    }
    out.push_back(j);
  }
  return out;
}

nlohmann::json to_json(const StripeTruth& s) {
  nlohmann::json left = nlohmann::json::array();
  nlohmann::json right = nlohmann::json::array();
  nlohmann::json pts = nlohmann::json::array();
  for (size_t i = 0; i < s.points.size(); ++i) {
    left.push_back(to_json(s.left[i]));
    right.push_back(to_json(s.right[i]));
    pts.push_back(to_json(s.points[i]));
  }
  return {{"stripe", {{"left", left}, {"right", right}}},
          {"points_3d", pts},
          {"angle_deg", s.angle_deg},
          {"incidence_cos", s.incidence_cos},
          {"step_deg", s.step_deg},
          {"lit_arc_deg", s.lit_arc_deg}};
}

nlohmann::json to_json(const CylinderSceneParams& p) {
  return {{"diameter_mm", p.part.diameter_mm},
          {"axis",
           {{"point", to_json(p.part.axis_point)},
            {"direction", to_json(p.part.axis_direction.normalized())}}},
          {"length_mm", p.part.length_mm},
          {"section",
           {{"minor_axis_mm", p.part.diameter_mm}, {"major_axis_mm", section_major_axis_mm(p)}}},
          {"laser_plane",
           {{"point", to_json(p.laser.source)},
            {"normal", to_json(p.laser.normal.normalized())},
            {"source", to_json(p.laser.source)},
            {"tilt_deg", p.laser_tilt_deg},
            {"width_1e2_mm", p.laser.width_mm},
            {"peak_e_per_us", p.laser.peak_e_per_us},
            {"reference_distance_mm", p.laser.reference_distance_mm},
            {"speckle_contrast", p.laser.speckle_contrast}}},
          {"radiance_e_per_us",
           {{"surface", p.look.surface_e_per_us},
            {"cap", p.look.cap_e_per_us},
            {"background", p.look.background_e_per_us}}}};
}

}  // namespace station::sim
