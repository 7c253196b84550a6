// DLT (paper and normalised) and RQ decomposition on the paper's rig, and their error cases.
#include <random>

#include <Eigen/Dense>
#include <gtest/gtest.h>

#include "calib/decompose.h"
#include "calib/dlt.h"
#include "calib/error.h"
#include "tests/calib/synthetic.h"

namespace station::calib {
namespace {

Camera pinhole(const Camera& c) {
  Camera p = c;
  p.model = DistortionModel::kNone;
  return p;
}

void expect_recovers(const Camera& truth, DltMethod method, double rel_tol) {
  const Point3List world = paper_target().points();
  const Point2List image = testing::project_all(truth, world);
  const Decomposition d = decompose_projection(estimate_projection_dlt(world, image, method));
  const auto want = truth.intrinsics.as_array();
  const auto got = d.intrinsics.as_array();
  for (int i = 0; i < kIntrinsicCount; ++i) {
    EXPECT_NEAR(got[i], want[i], rel_tol * std::abs(want[i])) << "intrinsic " << i;
  }
  EXPECT_LT((d.pose.R - truth.pose.R).cwiseAbs().maxCoeff(), rel_tol);
  EXPECT_LT((d.pose.t - truth.pose.t).norm(), rel_tol * truth.pose.t.norm());
  EXPECT_NEAR(d.pose.R.determinant(), 1.0, 1e-12);
  EXPECT_LT((d.center - truth.pose.center()).norm(), rel_tol * truth.pose.center().norm());
}

TEST(Dlt, NormalizedRecoversPinholeExactly) {
  const StereoRig rig = paper_rig();
  expect_recovers(pinhole(rig.left), DltMethod::kNormalized, 1e-9);
  expect_recovers(pinhole(rig.right), DltMethod::kNormalized, 1e-9);
}

TEST(Dlt, PaperMethodRecoversPinhole) {
  const StereoRig rig = paper_rig();
  expect_recovers(pinhole(rig.left), DltMethod::kPaper, 1e-7);
  expect_recovers(pinhole(rig.right), DltMethod::kPaper, 1e-7);
}

TEST(Dlt, NormalizedIsBetterConditionedUnderNoise) {
  // Same noisy data, both methods: the normalised DLT's focal length error is no worse.
  const Camera truth = pinhole(paper_rig().left);
  const Point3List world = paper_target().points();
  std::mt19937_64 rng(7);
  double err_paper = 0.0, err_norm = 0.0;
  for (int trial = 0; trial < 50; ++trial) {
    const Point2List image = testing::add_noise(testing::project_all(truth, world), 0.2, rng);
    const auto dp = decompose_projection(estimate_projection_dlt(world, image, DltMethod::kPaper));
    const auto dn =
        decompose_projection(estimate_projection_dlt(world, image, DltMethod::kNormalized));
    err_paper += std::pow(dp.intrinsics.fx - truth.intrinsics.fx, 2);
    err_norm += std::pow(dn.intrinsics.fx - truth.intrinsics.fx, 2);
  }
  EXPECT_LE(err_norm, err_paper * 1.05);
  EXPECT_LT(std::sqrt(err_norm / 50), 5.0);  // px of fx at 0.2 px noise
}

TEST(Dlt, PaperMethodFailsWhenOriginIsOnPrincipalPlane) {
  // Move the world so that its origin sits on the camera's principal plane (depth 0): m12 = 0,
  // and the m12 = 1 normalisation cannot represent the camera. The normalised DLT still works.
  Camera cam = pinhole(paper_rig().left);
  const Eigen::Vector3d shift = cam.pose.center() + 150.0 * cam.pose.R.row(0).transpose();
  Point3List world = paper_target().points();
  for (auto& X : world) X -= shift;  // new world coordinates
  cam.pose.t = cam.pose.R * shift + cam.pose.t;
  ASSERT_NEAR((cam.pose.R * Eigen::Vector3d::Zero() + cam.pose.t).z(), 0.0, 1e-9);
  const Point2List image = testing::project_all(cam, world);
  const auto d = decompose_projection(estimate_projection_dlt(world, image, DltMethod::kNormalized));
  EXPECT_NEAR(d.intrinsics.fx, cam.intrinsics.fx, 1e-6 * cam.intrinsics.fx);
  try {
    const auto dp = decompose_projection(estimate_projection_dlt(world, image, DltMethod::kPaper));
    // If the least squares returned at all, it cannot be the camera.
    EXPECT_GT(std::abs(dp.intrinsics.fx - cam.intrinsics.fx), 1.0);
  } catch (const CalibError& e) {
    SUCCEED() << e.what();
  }
}

Point2List some_image(size_t n) {
  Point2List p;
  for (size_t i = 0; i < n; ++i) p.emplace_back(100.0 + i, 200.0 + 3.0 * i);
  return p;
}

void expect_error(const Point3List& world, const Point2List& image, const std::string& needle) {
  try {
    estimate_projection_dlt(world, image);
    ADD_FAILURE() << "no error for " << needle;
  } catch (const CalibError& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(DltErrors, FewerThanSixPoints) {
  Point3List w = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {1, 1, 1}};
  expect_error(w, some_image(5), "at least 6");
}

TEST(DltErrors, CoplanarPoints) {
  Point3List w;
  for (int i = 0; i < 12; ++i) w.emplace_back(i % 4 * 10.0, i / 4 * 10.0, 0.0);
  expect_error(w, some_image(12), "coplanar");
  // A tilted plane with rounding-level noise is still coplanar (tolerance 1e-6 of the largest).
  for (auto& X : w) X = Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()) * X;
  expect_error(w, some_image(12), "coplanar");
}

TEST(DltErrors, CollinearPoints) {
  Point3List w;
  for (int i = 0; i < 10; ++i) w.emplace_back(i, 2.0 * i, 3.0 * i);
  expect_error(w, some_image(10), "collinear");
}

TEST(DltErrors, NonFinite) {
  Point3List w = paper_target().points();
  Point2List im = testing::project_all(paper_rig().left, w);
  w[4].y() = std::numeric_limits<double>::infinity();
  expect_error(w, im, "point 4 has a non-finite");
  w[4].y() = 1.0;
  im[7].x() = std::nan("");
  expect_error(w, im, "point 7 has a non-finite");
}

TEST(DltErrors, DuplicatePoints) {
  Point3List w = paper_target().points();
  const Point2List im = testing::project_all(paper_rig().left, w);
  w[10] = w[3];
  expect_error(w, im, "points 3 and 10 have the same world coordinates");
}

TEST(DltErrors, SizeMismatch) {
  const Point3List w = paper_target().points();
  expect_error(w, some_image(w.size() - 1), "image points");
}

TEST(Decompose, SignsAreFixedForAnyScale) {
  const Camera cam = pinhole(paper_rig().right);
  const ProjectionMatrix P = cam.projection_matrix();
  for (double scale : {1.0, -1.0, 1e-4, -250.0}) {
    const Decomposition d = decompose_projection(scale * P);
    EXPECT_GT(d.intrinsics.fx, 0.0);
    EXPECT_GT(d.intrinsics.fy, 0.0);
    EXPECT_NEAR(d.pose.R.determinant(), 1.0, 1e-12);
    EXPECT_NEAR(d.intrinsics.skew, cam.intrinsics.skew, 1e-9);
    EXPECT_LT((d.pose.t - cam.pose.t).norm(), 1e-9);
  }
}

TEST(Decompose, SingularMatrixIsAnError) {
  ProjectionMatrix P = ProjectionMatrix::Zero();
  P(0, 0) = 1.0;
  P(1, 1) = 1.0;
  EXPECT_THROW(decompose_projection(P), CalibError);
  P(2, 3) = std::nan("");
  EXPECT_THROW(decompose_projection(P), CalibError);
}

}  // namespace
}  // namespace station::calib
