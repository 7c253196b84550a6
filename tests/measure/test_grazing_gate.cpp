// The grazing gate (measure/grazing_gate.h): stereo points that a camera sees nearly edge-on,
// dropped after a first fit.
//
//  - ViewAngle: on a cylinder of radius 50 mm about the y axis, with two cameras 1000 mm away, the
//    view angle of a surface point is the larger of the angles between its normal and the
//    directions to the two camera centres, to 1e-9 degrees.
//  - DropsPastTheLimit: of points around the cylinder, those past the limit go, with their
//    entries in both parallel lists, in order; lists of another length are left alone.
//  - Validate: the limit must be in (0, 90] degrees; the message names the option.
//  - Pipeline: the default rendered scene (speckle and noise on) measured with the gate at 75
//    degrees drops points from the arc's end and stays valid within kWithinSigmas of its reported
//    uncertainty of the truth; a
//    limit that leaves too few points makes the result invalid with a reason naming the option.
#include <cmath>
#include <numbers>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "measure/error.h"
#include "measure/grazing_gate.h"
#include "measure/pipeline.h"
#include "sim/camera_rays.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/seed.h"
#include "tests/measure/rendered_trials.h"

namespace station::measure {
namespace {

constexpr double kRadiusMm = 50.0;
constexpr double kDeg = std::numbers::pi / 180.0;
constexpr double kDiameterMm = 101.417;
constexpr std::uint64_t kSeed = 7300;
constexpr double kWithinSigmas = 4.0;

// A camera whose centre is at `centre` (its orientation does not enter the view angle).
calib::Camera camera_at(const Eigen::Vector3d& centre) {
  calib::Camera c;
  c.pose.R = Eigen::Matrix3d::Identity();
  c.pose.t = -centre;
  return c;
}

PartCylinder part() {
  PartCylinder p;
  p.axis_point = Eigen::Vector3d::Zero();
  p.axis_direction = Eigen::Vector3d::UnitY();
  p.radius_mm = kRadiusMm;
  return p;
}

Eigen::Vector3d surface(double theta_deg, double y = 0.0) {
  return {kRadiusMm * std::cos(theta_deg * kDeg), y, kRadiusMm * std::sin(theta_deg * kDeg)};
}

double angle_deg(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return std::acos(std::clamp(a.normalized().dot(b.normalized()), -1.0, 1.0)) / kDeg;
}

TEST(GrazingGate, ViewAngle) {
  const calib::Camera left = camera_at({-100.0, 30.0, 1000.0});
  const calib::Camera right = camera_at({100.0, 30.0, 1000.0});
  for (double theta : {10.0, 45.0, 90.0, 120.0, 170.0}) {
    // Off the section's plane too: the normal is radial, whatever y.
    const Eigen::Vector3d x = surface(theta, 7.0);
    const Eigen::Vector3d n(std::cos(theta * kDeg), 0.0, std::sin(theta * kDeg));
    const double expected =
        std::max(angle_deg(n, left.pose.center() - x), angle_deg(n, right.pose.center() - x));
    // A point off the surface (a stereo point's error) is judged at the surface point nearest it.
    const Eigen::Vector3d off = x + 0.05 * n;
    EXPECT_NEAR(view_angle_deg(part(), left, right, off), expected, 1e-9) << theta;
  }
  // Facing the cameras' midpoint (theta 90 here): both at the angle of (100, 30, 950) from z.
  EXPECT_NEAR(view_angle_deg(part(), left, right, surface(90.0)),
              std::acos(950.0 / std::sqrt(100.0 * 100.0 + 30.0 * 30.0 + 950.0 * 950.0)) / kDeg,
              1e-9);
  // On the axis there is no normal.
  EXPECT_TRUE(std::isnan(view_angle_deg(part(), left, right, Eigen::Vector3d(0, 5, 0))));
}

TEST(GrazingGate, DropsPastTheLimit) {
  const calib::Camera left = camera_at({-100.0, 0.0, 1000.0});
  const calib::Camera right = camera_at({100.0, 0.0, 1000.0});
  const Eigen::Vector3d to_world(0.0, 0.0, 3.0);  // the points as kept, moved back by it
  calib::Point3List points;
  std::vector<int> ints;
  std::vector<double> doubles;
  std::vector<double> angles;
  for (int k = 0; k <= 36; ++k) {
    const Eigen::Vector3d x = surface(5.0 * k);
    points.push_back(x - to_world);
    ints.push_back(k);
    doubles.push_back(0.5 * k);
    angles.push_back(view_angle_deg(part(), left, right, x));
  }
  GrazingGateOptions o;
  o.max_view_angle_deg = 60.0;
  std::vector<int> expected;
  for (int k = 0; k <= 36; ++k) {
    if (angles[k] <= 60.0) expected.push_back(k);
  }
  ASSERT_GT(expected.size(), 5u);
  ASSERT_LT(expected.size(), points.size() - 5);
  const GrazingGateStats s =
      drop_grazing(o, part(), left, right, to_world, &points, &ints, &doubles);
  EXPECT_EQ(s.dropped, static_cast<int>(37 - expected.size()));
  EXPECT_NEAR(s.max_view_angle_deg, *std::max_element(angles.begin(), angles.end()), 1e-9);
  ASSERT_EQ(points.size(), expected.size());
  ASSERT_EQ(ints, expected);
  for (size_t i = 0; i < expected.size(); ++i) {
    EXPECT_EQ(doubles[i], 0.5 * expected[i]);
    EXPECT_LT((points[i] + to_world - surface(5.0 * expected[i])).norm(), 1e-12);
  }
  // A parallel list of another length is not touched.
  calib::Point3List again = {surface(90.0), surface(180.0)};
  std::vector<double> other = {1.0, 2.0, 3.0};
  const GrazingGateStats s2 =
      drop_grazing(o, part(), left, right, Eigen::Vector3d::Zero(), &again, nullptr, &other);
  EXPECT_EQ(s2.dropped, 1);
  EXPECT_EQ(again.size(), 1u);
  EXPECT_EQ(other.size(), 3u);
}

TEST(GrazingGate, Validate) {
  GrazingGateOptions o;
  EXPECT_FALSE(o.enabled());
  EXPECT_NO_THROW(validate(o));
  o.max_view_angle_deg = 75.0;
  EXPECT_TRUE(o.enabled());
  EXPECT_NO_THROW(validate(o));
  for (double bad : {0.0, -5.0, 90.5, std::nan("")}) {
    o.max_view_angle_deg = bad;
    try {
      validate(o);
      ADD_FAILURE() << bad << " accepted";
    } catch (const MeasureError& e) {
      EXPECT_NE(std::string(e.what()).find("grazing option max_view_angle_deg"), std::string::npos)
          << e.what();
    }
    PipelineOptions p;
    p.grazing = o;
    EXPECT_THROW(validate(p), MeasureError) << bad;
  }
}

TEST(GrazingGate, Pipeline) {
  const sim::SimRig rig = sim::default_rig();
  const sim::CylinderScene scene(sim::default_cylinder_scene(kDiameterMm, 0.0));
  cv::Mat on[2], off[2];
  const sim::SimCamera* cams[2] = {&rig.left, &rig.right};
  const char* names[2] = {"left", "right"};
  for (int k = 0; k < 2; ++k) {
    const sim::CameraRays rays(cams[k]->camera);
    const sim::RenderedScene clean = sim::render_clean(
        rays, cams[k]->sensor, scene, sim::derive_seed(kSeed, std::string("speckle/") + names[k]));
    const std::string noise = std::string("noise/") + names[k];
    on[k] = sim::expose(clean, sim::derive_seed(kSeed, noise));
    sim::ExposeOptions o;
    o.laser_on = false;
    off[k] = sim::expose(clean, sim::derive_seed(kSeed, noise + "_off"), o);
  }
  for (const FitModel model : {FitModel::kCircleAxis, FitModel::kEllipse}) {
    const PipelineOptions plain = trials::rendered_options(model);
    PipelineOptions gated = plain;
    gated.grazing.max_view_angle_deg = 75.0;
    Pipeline p_plain(plain), p_gated(gated);
    const Result rp =
        p_plain.measure_pair(rig.left.camera, rig.right.camera, on[0], on[1], off[0], off[1]);
    const Result rg =
        p_gated.measure_pair(rig.left.camera, rig.right.camera, on[0], on[1], off[0], off[1]);
    ASSERT_TRUE(rp.valid()) << rp.reason;
    ASSERT_TRUE(rg.valid()) << rg.reason;
    const GrazingGateStats& s = p_gated.stats().grazing;
    std::printf(
        "%s: %d of %d points dropped past 75 degrees (the steepest seen %.1f degrees); "
        "diameter %+.4f mm without the gate, %+.4f with it\n",
        model == FitModel::kEllipse ? "ellipse" : "circle-axis", s.dropped, rp.n_points,
        s.max_view_angle_deg, rp.diameter_mm - kDiameterMm, rg.diameter_mm - kDiameterMm);
    EXPECT_GT(s.dropped, 0);
    EXPECT_GT(s.max_view_angle_deg, 75.0);
    EXPECT_EQ(rg.n_points, rp.n_points - s.dropped);
    EXPECT_EQ(p_gated.points().size(), p_gated.point_pairs().size());
    EXPECT_EQ(p_plain.stats().grazing.dropped, 0);
    EXPECT_LE(std::abs(rg.diameter_mm - kDiameterMm), kWithinSigmas * rg.uncertainty_mm);

    PipelineOptions strict = plain;
    strict.grazing.max_view_angle_deg = 5.0;
    Pipeline p_strict(strict);
    const Result rs =
        p_strict.measure_pair(rig.left.camera, rig.right.camera, on[0], on[1], off[0], off[1]);
    EXPECT_FALSE(rs.valid());
    EXPECT_NE(rs.reason.find("grazing.max_view_angle_deg"), std::string::npos) << rs.reason;
  }
}

}  // namespace
}  // namespace station::measure
