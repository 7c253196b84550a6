// The target scene: dot edges integrate without bias, corners sit where the truth says.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "calib/target.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_target.h"
#include "sim/truth.h"

namespace station::sim {
namespace {

// Scenario: the paper rig (PSF sigma 0.7 px, 8 bits), the paper's two-plane target with 8 mm
// black dots (20 DN) on a white plate (200 DN), rendered noise-free and quantised. For every dot:
// the background-subtracted intensity-weighted centroid of its blob, in a window 4 px larger
// than the dot's image, lies within 0.01 px of the area centroid of the dot's exact image (the
// projected circle: truth.json's "left_centroid"/"right_centroid"), and its dark area matches
// that image's area to 0.2%.
//
// The area centroid is not the projection of the dot's centre (truth.json's "left"/"right"):
// perspective moves it, on this rig by 0.045 px on average and 0.068 px at most (measured here),
// so the goal "within 0.02 px of the projected centre" cannot hold for 8 mm dots and the
// comparison is made against the area centroid instead. The test pins that perspective offset
// between 0.02 and 0.08 px so that a change of the truth's meaning shows.
constexpr double kCentroidVsAreaCentroidPx = 0.01;
constexpr double kAreaRelative = 0.002;
constexpr double kPerspectiveMinPx = 0.02;
constexpr double kPerspectiveMaxPx = 0.08;
constexpr int kWindowMarginPx = 4;

struct DotMeasure {
  Eigen::Vector2d centroid;
  double area_px = 0;
};

// Polygon of the dot's projected boundary.
std::vector<Eigen::Vector2d> dot_outline(const calib::Camera& cam, const calib::TargetPlane& pl,
                                         const Eigen::Vector3d& X, double radius, int n = 4096) {
  std::vector<Eigen::Vector2d> poly;
  for (int k = 0; k < n; ++k) {
    const double a = 2.0 * std::numbers::pi * k / n;
    poly.push_back(*cam.project(X + radius * (std::cos(a) * pl.axis_u + std::sin(a) * pl.axis_v)));
  }
  return poly;
}

double polygon_area(const std::vector<Eigen::Vector2d>& p) {
  double a = 0;
  for (size_t k = 0; k < p.size(); ++k) {
    const auto& q = p[(k + 1) % p.size()];
    a += p[k].x() * q.y() - q.x() * p[k].y();
  }
  return 0.5 * std::abs(a);
}

DotMeasure measure_dot(const cv::Mat& image, const std::vector<Eigen::Vector2d>& outline,
                       double white, double black) {
  double u0 = 1e9, u1 = -1e9, v0 = 1e9, v1 = -1e9;
  for (const auto& p : outline) {
    u0 = std::min(u0, p.x());
    u1 = std::max(u1, p.x());
    v0 = std::min(v0, p.y());
    v1 = std::max(v1, p.y());
  }
  const int x0 = static_cast<int>(std::floor(u0)) - kWindowMarginPx;
  const int x1 = static_cast<int>(std::ceil(u1)) + kWindowMarginPx;
  const int y0 = static_cast<int>(std::floor(v0)) - kWindowMarginPx;
  const int y1 = static_cast<int>(std::ceil(v1)) + kWindowMarginPx;
  double s = 0, sx = 0, sy = 0;
  for (int y = y0; y <= y1; ++y) {
    for (int x = x0; x <= x1; ++x) {
      const double w = white - image.at<std::uint8_t>(y, x);
      s += w;
      sx += w * x;
      sy += w * y;
    }
  }
  return {{sx / s, sy / s}, s / (white - black)};
}

struct Stats {
  double worst_area_centroid = 0;
  double worst_area = 0;
  std::vector<double> truth_offsets;  // |centroid - projected centre|
  std::vector<double> perspective;    // |area centroid - projected centre|
  int dots = 0;
};

Stats measure_all(const SimRig& rig, bool right) {
  const SimCamera& cam = right ? rig.right : rig.left;
  const calib::Target target = calib::paper_target(calib::TargetFeature::kDots);
  const TargetScene scene(target);
  const CameraRays rays(cam.camera);
  const RenderedScene clean = render_clean(rays, cam.sensor, scene, 1);
  ExposeOptions noise_free;
  noise_free.noise_scale = 0.0;
  const cv::Mat image = expose(clean, 1, noise_free);
  const double k = cam.sensor.exposure_us * cam.sensor.dn_per_electron();
  const double white = std::round(scene.look().white_e_per_us * k);
  const double black = std::round(scene.look().black_e_per_us * k);
  Stats st;
  for (const auto& t : target_truth(rig, scene)) {
    const auto& uv = right ? t.right : t.left;
    const auto& area_centroid = right ? t.right_centroid : t.left_centroid;
    if (!uv || !area_centroid) continue;
    const calib::TargetPlane& pl = t.plane == "floor" ? target.planes[0] : target.planes[1];
    const auto outline = dot_outline(cam.camera, pl, t.X, 0.5 * target.dot_diameter_mm);
    const DotMeasure m = measure_dot(image, outline, white, black);
    st.worst_area_centroid = std::max(st.worst_area_centroid, (m.centroid - *area_centroid).norm());
    st.worst_area = std::max(st.worst_area, std::abs(m.area_px / polygon_area(outline) - 1.0));
    st.truth_offsets.push_back((m.centroid - *uv).norm());
    st.perspective.push_back((*area_centroid - *uv).norm());
    ++st.dots;
  }
  return st;
}

void report_and_check(const Stats& st, const char* what) {
  std::vector<double> offsets = st.truth_offsets;
  std::sort(offsets.begin(), offsets.end());
  const double bias_max = *std::max_element(st.perspective.begin(), st.perspective.end());
  double bias_mean = 0;
  for (double v : st.perspective) bias_mean += v / st.perspective.size();
  std::printf(
      "%s: %d dots; centroid - area centroid max %.4f px; area error max %.4f%%; "
      "perspective offset (area centroid - projected centre) mean %.4f max %.4f px; "
      "centroid - projected centre median %.4f max %.4f px\n",
      what, st.dots, st.worst_area_centroid, 100 * st.worst_area, bias_mean, bias_max,
      offsets[offsets.size() / 2], offsets.back());
  EXPECT_EQ(st.dots, 120);
  EXPECT_LT(st.worst_area_centroid, kCentroidVsAreaCentroidPx);
  EXPECT_LT(st.worst_area, kAreaRelative);
  EXPECT_GT(bias_mean, kPerspectiveMinPx);
  EXPECT_LT(bias_max, kPerspectiveMaxPx);
}

TEST(TargetRender, DotCentroidsAreUnbiased) {
  const SimRig rig = default_rig();
  report_and_check(measure_all(rig, false), "left");
  report_and_check(measure_all(rig, true), "right");
}

TEST(TargetRender, BrownDistortionIsRenderedExactly) {
  // Scenario: the left camera with strong barrel distortion (OpenCV k1 = -0.25, k2 = 0.1,
  // p1 = 1e-3, p2 = -5e-4, k3 = 0): the dots move by up to ~30 px, and the blob centroids
  // still match the distorted truth to 0.01 px.
  SimRig rig = default_rig();
  rig.left.camera.model = calib::DistortionModel::kBrown;
  rig.left.camera.dist = {-0.25, 0.1, 1e-3, -5e-4, 0.0};
  const Stats st = measure_all(rig, false);
  std::printf("brown: centroid - area centroid max %.4f px, area error max %.4f%%\n",
              st.worst_area_centroid, 100 * st.worst_area);
  EXPECT_EQ(st.dots, 120);
  EXPECT_LT(st.worst_area_centroid, kCentroidVsAreaCentroidPx);
  EXPECT_LT(st.worst_area, kAreaRelative);
}

TEST(TargetRender, CheckerboardFollowsTheFileConvention) {
  // Scenario: the corners variant in the left camera, noise-free. The square whose lower-left
  // corner is grid point (r, c) is black when (r + c) is even (calib/target_file.h), one square
  // beyond the grid on every side; cv::cornerSubPix started 1.5 px off finds every corner
  // within 0.05 px of truth.json's position.
  constexpr double kCornerLimitPx = 0.05;
  const SimRig rig = default_rig();
  const calib::Target target = calib::paper_target(calib::TargetFeature::kCorners);
  const TargetScene scene(target);
  const CameraRays rays(rig.left.camera);
  ExposeOptions noise_free;
  noise_free.noise_scale = 0.0;
  const cv::Mat image = expose(render_clean(rays, rig.left.sensor, scene, 1), 1, noise_free);
  for (const auto& plane : target.planes) {
    for (int r = -1; r < plane.rows; ++r) {
      for (int c = -1; c < plane.columns; ++c) {
        const Eigen::Vector3d centre =
            calib::grid_point(plane, r, c) + 0.5 * plane.pitch_mm * (plane.axis_u + plane.axis_v);
        const auto uv = visible_projection(rig.left.camera, scene, centre);
        if (!uv) continue;
        const int value = image.at<std::uint8_t>(static_cast<int>(std::lround(uv->y())),
                                                 static_cast<int>(std::lround(uv->x())));
        EXPECT_EQ(value, ((r + c) % 2 + 2) % 2 == 0 ? 20 : 200)
            << plane.name << " square (" << r << ", " << c << ")";
      }
    }
  }
  std::vector<cv::Point2f> found, truth;
  for (const auto& t : target_truth(rig, scene)) {
    ASSERT_TRUE(t.left.has_value());
    truth.emplace_back(static_cast<float>(t.left->x()), static_cast<float>(t.left->y()));
    found.emplace_back(truth.back().x + 1.0f, truth.back().y - 1.2f);
  }
  cv::cornerSubPix(image, found, cv::Size(5, 5), cv::Size(-1, -1),
                   cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 100, 1e-4));
  double worst = 0, sum2 = 0;
  for (size_t i = 0; i < found.size(); ++i) {
    const double e = std::hypot(found[i].x - truth[i].x, found[i].y - truth[i].y);
    worst = std::max(worst, e);
    sum2 += e * e;
  }
  std::printf("corners: cornerSubPix - truth rms %.4f px, max %.4f px over %zu corners\n",
              std::sqrt(sum2 / found.size()), worst, found.size());
  EXPECT_LT(worst, kCornerLimitPx);
}

}  // namespace
}  // namespace station::sim
