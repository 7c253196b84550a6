// Perspective bias of circle centres (calib/perspective_bias.h, Heikkila 2000): the outline's
// area centroid against the analytic ellipse centre, its size on the paper rig, the correction.
#include <cmath>

#include <gtest/gtest.h>
#include <Eigen/Dense>

#include "calib/error.h"
#include "calib/paper_rig.h"
#include "calib/perspective_bias.h"
#include "calib/target.h"
#include "calib/target_detect.h"

namespace station::calib {
namespace {

Camera pinhole(Camera c) {
  c.model = DistortionModel::kNone;
  c.dist = {};
  return c;
}

// Centre of the image ellipse of a circle through a pinhole: with H the plane-to-image
// homography K [R a_u, R a_v, R c + t] and the circle's conic C = diag(1, 1, -r^2), the image
// conic is H^-T C H^-1 and its centre the pole of the line at infinity, C'^-1 (0, 0, 1).
Eigen::Vector2d ellipse_centre(const Camera& cam, const TargetPlane& plane,
                               const Eigen::Vector3d& centre, double radius) {
  Eigen::Matrix3d H;
  H.col(0) = cam.pose.R * plane.axis_u;
  H.col(1) = cam.pose.R * plane.axis_v;
  H.col(2) = cam.pose.R * centre + cam.pose.t;
  H = cam.intrinsics.matrix() * H;
  const Eigen::Matrix3d C = Eigen::Vector3d(1.0, 1.0, -radius * radius).asDiagonal();
  const Eigen::Matrix3d Hi = H.inverse();
  const Eigen::Matrix3d Ci = Hi.transpose() * C * Hi;
  return (Ci.inverse() * Eigen::Vector3d::UnitZ()).hnormalized();
}

TEST(PerspectiveBias, FrontoParallelCircleHasNone) {
  Camera cam = pinhole(paper_rig().left);
  cam.pose.R = Eigen::Matrix3d::Identity();
  cam.pose.t = Eigen::Vector3d(-100.0, -50.0, 600.0);
  TargetPlane plane;  // z = 0, facing the camera
  for (const Eigen::Vector3d& c : {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(150, -80, 0)}) {
    const auto bias = dot_centre_bias(cam, plane, c, 8.0);
    ASSERT_TRUE(bias.has_value());
    EXPECT_LT(bias->norm(), 1e-6);  // cv::moments takes float vertices
  }
}

// For a pinhole the outline is an exact ellipse: its polygon centroid is the ellipse's centre.
TEST(PerspectiveBias, CentroidIsTheEllipseCentreForAPinhole) {
  const Target target = paper_target();
  const Point3List world = target.points();
  for (const Camera& base : {paper_rig().left, paper_rig().right}) {
    const Camera cam = pinhole(base);
    for (int id : {0, 9, 55, 60, 99, 119}) {
      const TargetPlane& plane = target.planes[id < 60 ? 0 : 1];
      const auto outline = project_circle(cam, plane, world[id], 4.0);
      ASSERT_TRUE(outline.has_value());
      const auto g = polygon_centroid(*outline);
      ASSERT_TRUE(g.has_value());
      EXPECT_LT((*g - ellipse_centre(cam, plane, world[id], 4.0)).norm(), 1e-5)
          << cam.name << " point " << id;
    }
  }
}

TEST(PerspectiveBias, OutlineSamplingHasConverged) {
  const Target target = paper_target();
  const Camera cam = paper_rig().left;
  const Eigen::Vector3d c = target.points()[0];
  const auto fine = project_circle(cam, target.planes[0], c, 4.0, 16 * kCircleOutlineSamples);
  const auto coarse = project_circle(cam, target.planes[0], c, 4.0);
  ASSERT_TRUE(fine && coarse);
  EXPECT_LT((*polygon_centroid(*fine) - *polygon_centroid(*coarse)).norm(), 1e-6);
}

// On the paper rig the bias of the 8 mm dots is a few hundredths of a pixel: as large as the
// detection error the tests allow, so it must be corrected.
TEST(PerspectiveBias, SizeOnThePaperRig) {
  const Target target = paper_target();
  const Point3List world = target.points();
  for (const Camera& cam : {paper_rig().left, paper_rig().right}) {
    double sum2 = 0.0, largest = 0.0;
    for (size_t id = 0; id < world.size(); ++id) {
      const auto b = dot_centre_bias(cam, target.planes[id < 60 ? 0 : 1], world[id], 8.0);
      ASSERT_TRUE(b.has_value());
      sum2 += b->squaredNorm();
      largest = std::max(largest, b->norm());
    }
    const double rms = std::sqrt(sum2 / world.size());
    RecordProperty(cam.name + "_bias_rms_px", std::to_string(rms));
    EXPECT_GT(rms, 0.01) << cam.name;
    EXPECT_LT(largest, 0.1) << cam.name;
  }
}

// A detection whose measured centres are the dots' outline centroids is corrected to the
// projections of the centres; correcting again (with the same camera) changes nothing.
TEST(PerspectiveBias, CorrectionOfADetection) {
  const Target target = paper_target();
  const Point3List world = target.points();
  const Camera cam = paper_rig().right;
  DetectionResult d;
  d.feature = TargetFeature::kDots;
  for (int id = 0; id < 120; ++id) {
    DetectedPoint p;
    p.id = id;
    p.plane = id < 60 ? 0 : 1;
    const auto outline = project_circle(cam, target.planes[p.plane], world[id], 4.0);
    ASSERT_TRUE(outline.has_value());
    p.measured_px = *polygon_centroid(*outline);
    p.image_px = p.measured_px;
    d.points.push_back(p);
  }
  const double largest = correct_perspective_bias(d, target, cam);
  EXPECT_GT(largest, 0.01);
  EXPECT_TRUE(d.bias_corrected);
  for (const auto& p : d.points) {
    EXPECT_LT((p.image_px - *cam.project(world[p.id])).norm(), 1e-9) << p.id;
  }
  const DetectionResult once = d;
  correct_perspective_bias(d, target, cam);
  for (size_t k = 0; k < d.points.size(); ++k) {
    EXPECT_EQ(d.points[k].image_px, once.points[k].image_px);
  }
}

TEST(PerspectiveBias, CornersAreNotCorrected) {
  const Target corners = paper_target(TargetFeature::kCorners);
  DetectionResult d;
  d.feature = TargetFeature::kCorners;
  EXPECT_THROW(correct_perspective_bias(d, corners, paper_rig().left), CalibError);
}

}  // namespace
}  // namespace station::calib
