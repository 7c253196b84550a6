// Distortion models: brown against OpenCV, paper round trip, project/undistort inverses, and the
// models' table.
#include <random>
#include <set>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/calib3d.hpp>

#include "calib/camera.h"
#include "calib/paper_rig.h"
#include "calib/refine.h"
#include "tests/calib/synthetic.h"

namespace station::calib {
namespace {

constexpr double kTolPx = 1e-9;

Camera opencv_like_brown() {
  Camera c = testing::brown_camera();
  c.intrinsics.skew = 0.0;  // cv::projectPoints ignores K(0,1)
  c.dist = {-0.21, 0.09, 0.0012, -0.0008, -0.015};
  return c;
}

TEST(Brown, ProjectMatchesOpenCvOn1000RandomPoints) {
  const Camera cam = opencv_like_brown();
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> xy(-0.45, 0.45), z(400.0, 900.0);
  std::vector<cv::Point3d> obj;
  std::vector<Eigen::Vector3d> pc;
  for (int i = 0; i < 1000; ++i) {
    const double Z = z(rng);
    pc.emplace_back(xy(rng) * Z, xy(rng) * Z, Z);
    obj.emplace_back(pc.back().x(), pc.back().y(), pc.back().z());
  }
  const cv::Matx33d K(cam.intrinsics.fx, 0, cam.intrinsics.cx, 0, cam.intrinsics.fy,
                      cam.intrinsics.cy, 0, 0, 1);
  const std::vector<double> D(cam.dist.begin(), cam.dist.end());
  std::vector<cv::Point2d> cv_px;
  cv::projectPoints(obj, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), K, D, cv_px);
  Camera ident = cam;
  ident.pose = Pose{};
  double worst = 0.0;
  for (int i = 0; i < 1000; ++i) {
    const auto p = ident.project(pc[i]);
    ASSERT_TRUE(p.has_value());
    worst = std::max(worst, (p.value() - Eigen::Vector2d(cv_px[i].x, cv_px[i].y)).norm());
  }
  EXPECT_LT(worst, kTolPx);
}

TEST(Brown, UndistortMatchesOpenCvOn1000RandomPixels) {
  const Camera cam = opencv_like_brown();
  std::mt19937_64 rng(2);
  std::uniform_real_distribution<double> u(0.0, 1280.0), v(0.0, 1024.0);
  std::vector<cv::Point2d> px;
  for (int i = 0; i < 1000; ++i) px.emplace_back(u(rng), v(rng));
  const cv::Matx33d K(cam.intrinsics.fx, 0, cam.intrinsics.cx, 0, cam.intrinsics.fy,
                      cam.intrinsics.cy, 0, 0, 1);
  const std::vector<double> D(cam.dist.begin(), cam.dist.end());
  // OpenCV's iteration converges to the same point when given enough iterations.
  std::vector<cv::Point2d> cv_norm;
  cv::undistortPoints(
      px, cv_norm, K, D, cv::noArray(), cv::noArray(),
      cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 1000, 1e-15));
  double worst_px = 0.0;
  for (int i = 0; i < 1000; ++i) {
    const auto n = cam.undistort({px[i].x, px[i].y});
    ASSERT_TRUE(n.has_value());
    // Compare in pixel units: the normalised difference times the focal length.
    const Eigen::Vector2d d = n.value() - Eigen::Vector2d(cv_norm[i].x, cv_norm[i].y);
    worst_px = std::max(worst_px, std::hypot(d.x() * cam.intrinsics.fx, d.y() * cam.intrinsics.fy));
  }
  EXPECT_LT(worst_px, kTolPx);
}

// project(undistort(p)) == p over the whole 1280 x 1024 image, for a model.
double worst_round_trip_px(const Camera& cam) {
  Camera ident = cam;
  ident.pose = Pose{};
  double worst = 0.0;
  for (double v = 0.0; v <= 1024.0; v += 16.0) {
    for (double u = 0.0; u <= 1280.0; u += 16.0) {
      const auto n = ident.undistort({u, v});
      EXPECT_TRUE(n.has_value()) << u << "," << v;
      if (!n) continue;
      const auto p = ident.project(Eigen::Vector3d(n->x(), n->y(), 1.0) * 600.0);
      EXPECT_TRUE(p.has_value()) << u << "," << v;
      if (!p) continue;
      worst = std::max(worst, (p.value() - Eigen::Vector2d(u, v)).norm());
    }
  }
  return worst;
}

TEST(Paper, RoundTripOverWholeImage) {
  const StereoRig rig = paper_rig();
  EXPECT_LT(worst_round_trip_px(rig.left), kTolPx);
  EXPECT_LT(worst_round_trip_px(rig.right), kTolPx);
  // Ten times the published distortion is still exact.
  Camera strong = rig.left;
  strong.dist = {-1.3228e-8, 2.2160e-8, 0, 0, 0};
  EXPECT_LT(worst_round_trip_px(strong), kTolPx);
}

TEST(Brown, RoundTripOverWholeImage) {
  EXPECT_LT(worst_round_trip_px(testing::brown_camera()), kTolPx);
  EXPECT_LT(worst_round_trip_px(opencv_like_brown()), kTolPx);
}

TEST(None, RoundTripWithSkew) {
  Camera cam = paper_rig().left;
  cam.model = DistortionModel::kNone;
  EXPECT_LT(worst_round_trip_px(cam), kTolPx);
}

TEST(Paper, MatchesTheClosedFormUndistortion) {
  // The measured pixel maps to the ideal one by x - u0 = (x^ - u0)(1 + k1 d^2) (paper sec. 2.2).
  Camera cam = paper_rig().left;
  cam.pose = Pose{};
  const Eigen::Vector2d measured(1200.0, 80.0);
  const double a = measured.x() - cam.intrinsics.cx, b = measured.y() - cam.intrinsics.cy;
  const double d2 = a * a + b * b;
  const Eigen::Vector2d ideal(cam.intrinsics.cx + a * (1 + cam.dist[0] * d2),
                              cam.intrinsics.cy + b * (1 + cam.dist[1] * d2));
  const auto got = cam.undistort_pixel(measured);
  ASSERT_TRUE(got.has_value());
  EXPECT_LT((got.value() - ideal).norm(), 1e-9);
}

TEST(Camera, BehindTheCameraDoesNotProject) {
  Camera cam = paper_rig().left;
  cam.pose = Pose{};
  EXPECT_FALSE(cam.project({0.0, 0.0, -10.0}).has_value());
  EXPECT_FALSE(cam.project({0.0, 0.0, 0.0}).has_value());
}

TEST(Camera, NonFinitePixelDoesNotUndistort) {
  const Camera cam = testing::brown_camera();
  EXPECT_FALSE(cam.undistort({std::nan(""), 3.0}).has_value());
}

// Every user of a model's derivative (the refinement, the optimal triangulation) takes it from
// the templated model with ceres::Jet; through the paper model's Newton inversion as well.
TEST(Jet, DerivativesMatchCentralDifferencesForEveryModel) {
  using Jet = ceres::Jet<double, 2>;
  Camera none = paper_rig().left;
  none.model = DistortionModel::kNone;
  Camera strong_paper = paper_rig().left;
  strong_paper.dist = {-1.3228e-8, 2.2160e-8, 0, 0, 0};
  for (const Camera& cam :
       {none, paper_rig().left, strong_paper, testing::brown_camera(), opencv_like_brown()}) {
    const auto intr_d = cam.intrinsics.as_array();
    Jet intr[kIntrinsicCount], dist[5];
    for (int k = 0; k < kIntrinsicCount; ++k) intr[k] = Jet(intr_d[k]);
    for (int k = 0; k < 5; ++k) dist[k] = Jet(cam.dist[k]);
    for (const double x : {-0.4, -0.05, 0.0, 0.3}) {
      for (const double y : {-0.3, 0.0, 0.02, 0.35}) {
        Jet u, v;
        ASSERT_TRUE(normalized_to_pixel(cam.model, intr, dist, Jet(x, 0), Jet(y, 1), &u, &v));
        constexpr double h = 1e-6;
        double d[2][2];  // d(u, v) / d(x, y) by central differences
        for (int k = 0; k < 2; ++k) {
          double up, vp, um, vm;
          const double dx = k == 0 ? h : 0.0, dy = k == 1 ? h : 0.0;
          ASSERT_TRUE(normalized_to_pixel(cam.model, intr_d.data(), cam.dist.data(), x + dx, y + dy,
                                          &up, &vp));
          ASSERT_TRUE(normalized_to_pixel(cam.model, intr_d.data(), cam.dist.data(), x - dx, y - dy,
                                          &um, &vm));
          d[0][k] = (up - um) / (2 * h);
          d[1][k] = (vp - vm) / (2 * h);
        }
        // The derivatives are ~2000 px per unit; differences of h = 1e-6 carry ~1e-4 px/unit of
        // rounding.
        for (int k = 0; k < 2; ++k) {
          EXPECT_NEAR(u.v[k], d[0][k], 1e-3) << to_string(cam.model) << " " << x << " " << y;
          EXPECT_NEAR(v.v[k], d[1][k], 1e-3) << to_string(cam.model) << " " << x << " " << y;
        }
      }
    }
  }
}

TEST(Names, ParseAndPrint) {
  for (auto m : {DistortionModel::kNone, DistortionModel::kPaper, DistortionModel::kBrown}) {
    EXPECT_EQ(parse_distortion_model(to_string(m)), m);
  }
  EXPECT_FALSE(parse_distortion_model("fisheye").has_value());
  EXPECT_EQ(distortion_size(DistortionModel::kBrown), 5);
  EXPECT_EQ(distortion_size(DistortionModel::kPaper), 2);
  EXPECT_EQ(distortion_size(DistortionModel::kNone), 0);
}

// The model table (distortion.cpp) is where the names, coefficients and solve scales live: each
// model once, its entry consistent with itself, and the figures the files and the refinement use.
TEST(Table, OneConsistentEntryPerModel) {
  std::set<DistortionModel> seen;
  for (const DistortionModelInfo& m : distortion_models()) {
    EXPECT_TRUE(seen.insert(m.model).second) << m.name;
    EXPECT_EQ(&distortion_info(m.model), &m) << m.name;
    EXPECT_EQ(parse_distortion_model(m.name), m.model) << m.name;
    EXPECT_GE(m.size, 0) << m.name;
    EXPECT_LE(m.size, static_cast<int>(DistortionCoeffs().size())) << m.name;
    EXPECT_LE(m.default_terms, m.size) << m.name;
    EXPECT_GT(m.solve_scale, 0.0) << m.name;
    for (int i = 0; i < static_cast<int>(m.terms.size()); ++i) {
      EXPECT_EQ(m.terms[i].empty(), i >= m.size) << m.name << " term " << i;
    }
  }
  EXPECT_EQ(seen.size(), 3u);
  EXPECT_EQ(distortion_model_choices(), "paper, brown or none");
  EXPECT_EQ(distortion_term_names(DistortionModel::kBrown),
            (std::vector<std::string>{"k1", "k2", "p1", "p2", "k3"}));
  EXPECT_EQ(distortion_term_names(DistortionModel::kPaper), (std::vector<std::string>{"k1", "k2"}));
  EXPECT_TRUE(distortion_term_names(DistortionModel::kNone).empty());
  EXPECT_EQ(default_terms(DistortionModel::kBrown), (std::vector<std::string>{"k1", "k2"}));
  EXPECT_EQ(default_terms(DistortionModel::kPaper), (std::vector<std::string>{"k1", "k2"}));
  EXPECT_TRUE(default_terms(DistortionModel::kNone).empty());
  // The paper's coefficients (~1e-9 px^-2) are solved in units of 1e-6 px^-2.
  EXPECT_EQ(distortion_info(DistortionModel::kPaper).solve_scale, 1e-6);
  EXPECT_EQ(distortion_info(DistortionModel::kBrown).solve_scale, 1.0);
}

}  // namespace
}  // namespace station::calib
