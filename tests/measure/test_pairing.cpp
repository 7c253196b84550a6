// Epipolar pairing and triangulation of stripes projected from the paper rig.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <vector>

#include <gtest/gtest.h>
#include <Eigen/Geometry>

#include "calib/paper_rig.h"
#include "calib/stereo.h"
#include "calib/triangulate.h"
#include "measure/cylinder_section.h"
#include "measure/error.h"
#include "measure/pairing.h"
#include "measure/triangulate_pairs.h"

namespace station::measure {
namespace {

// Scene: the paper rig (calib/paper_rig.h) looking at a cylinder of diameter 101.417 mm lying along
// the world Y axis 55 mm above the floor plane, cut by a laser plane nearly normal to the baseline
// (world Y), tilted 10 degrees; the lit arc spans 140 degrees around the direction of the cameras.
constexpr double kDiameterMm = 101.417;
constexpr double kArcDeg = 140.0;
// Limits: the right point of a pair lies within 0.001 px of the true projection (a cubic through
// right stripe points 0.5 to 1 px apart; measured 1.1e-4 px), and its triangulation on the
// section curve within 1e-4 mm (measured 3.4e-5 mm).
constexpr double kMaxRightErrorPx = 0.001;
constexpr double kMaxCurveErrorMm = 1e-4;

struct Scene {
  calib::StereoRig rig = calib::paper_rig();
  Cylinder cylinder{{60.0, 0.0, 55.0}, Eigen::Vector3d::UnitY(), 0.5 * kDiameterMm};
  Plane laser;
  SectionEllipse section;
  double t_centre = 0.0;

  Scene() {
    laser.point = {60.0, 140.0, 55.0};
    laser.normal = Eigen::AngleAxisd(10.0 * std::numbers::pi / 180.0, Eigen::Vector3d::UnitZ()) *
                   Eigen::Vector3d::UnitY();
    section = *cylinder_plane_section(cylinder, laser);
    const Eigen::Vector3d cameras = 0.5 * (rig.left.pose.center() + rig.right.pose.center());
    t_centre = section.parameter_facing(cameras - section.centre);
  }

  // Points of the lit arc at n + 1 parameters, shifted by `phase` steps.
  std::vector<Eigen::Vector3d> arc(int n, double phase = 0.0, double arc_deg = kArcDeg) const {
    std::vector<Eigen::Vector3d> out;
    const double half = 0.5 * arc_deg * std::numbers::pi / 180.0;
    for (int i = 0; i <= n; ++i) {
      const double t = t_centre - half + 2.0 * half * (i + phase) / n;
      out.push_back(section.point(t));
    }
    return out;
  }
};

Polylines project(const calib::Camera& cam, const std::vector<Eigen::Vector3d>& pts) {
  Polylines lines;
  lines.begin_polyline();
  for (const auto& X : pts) {
    const auto p = cam.project(X);
    EXPECT_TRUE(p.has_value());
    lines.push_back({p->x(), p->y(), 180.0, 3.0});
  }
  return lines;
}

double distance_to_section(const Scene& s, const Eigen::Vector3d& X) {
  const Eigen::Vector3d w = X - s.cylinder.point;
  const double radial = (w - w.dot(s.cylinder.direction) * s.cylinder.direction).norm();
  return std::hypot(radial - s.cylinder.radius_mm, s.laser.signed_distance(X));
}

// Each pair carries the stripes' strength and width for the points' expected precision
// (measure/point_precision.h): the left point's own, the right interpolated along the crossed
// segment. Both stripes' strength and width are the same linear function of the arc's parameter
// (strength 100 to 300 DN, width 2 to 4 px), sampled at 301 and 401 points, so a right point at
// the left point's surface point has the left's values. Limits: within 0.01 DN and 1e-4 px (a
// step of the right stripe changes them by 0.5 DN and 0.005 px; measured 0.0013 DN, 1e-5 px).
TEST(Pairs, CarryTheStripesStrengthAndWidth) {
  const Scene s;
  const auto lines = [&](const calib::Camera& cam, int n) {
    Polylines out;
    out.begin_polyline();
    const auto pts = s.arc(n);
    for (int i = 0; i <= n; ++i) {
      const auto p = cam.project(pts[i]);
      EXPECT_TRUE(p.has_value());
      const double u = static_cast<double>(i) / n;
      out.push_back({p->x(), p->y(), 100.0 + 200.0 * u, 2.0 + 2.0 * u});
    }
    return out;
  };
  const Polylines left = lines(s.rig.left, 300);
  const Polylines right = lines(s.rig.right, 400);
  const auto pairs = pair_stripes(s.rig.left, s.rig.right, left, right);
  ASSERT_GT(pairs.size(), 200u);
  double worst_strength = 0.0, worst_width = 0.0;
  for (const StripePair& p : pairs) {
    worst_strength = std::max(worst_strength, std::abs(p.right_strength_dn - p.left_strength_dn));
    worst_width = std::max(worst_width, std::abs(p.right_width_px - p.left_width_px));
    EXPECT_GE(p.left_strength_dn, 100.0);
  }
  std::printf("%zu pairs: right strength within %.4f DN, width within %.5f px of the left's\n",
              pairs.size(), worst_strength, worst_width);
  EXPECT_LT(worst_strength, 0.01);
  EXPECT_LT(worst_width, 1e-4);
}

TEST(Scene, TheArcIsSeenByBothCamerasAndCrossesTheEpipolarLines) {
  const Scene s;
  for (const auto& X : s.arc(200)) {
    for (const auto* cam : {&s.rig.left, &s.rig.right}) {
      const auto p = cam->project(X);
      ASSERT_TRUE(p.has_value());
      EXPECT_GT(p->x(), 0.0);
      EXPECT_LT(p->x(), 1280.0);
      EXPECT_GT(p->y(), 0.0);
      EXPECT_LT(p->y(), 1024.0);
    }
  }
  // Seen from the front: every point's outward normal faces both cameras.
  const int n = 200;
  const auto pts = s.arc(n);
  for (int i = 0; i <= n; ++i) {
    const double t = s.t_centre + (i / double(n) - 0.5) * kArcDeg * std::numbers::pi / 180.0;
    for (const auto* cam : {&s.rig.left, &s.rig.right}) {
      EXPECT_GT(s.section.radial(t).dot(cam->pose.center() - pts[i]), 0.0);
    }
  }
}

TEST(Pairing, RecoversThePairsOfTheProjectedSection) {
  const Scene s;
  const auto left_pts = s.arc(600);
  const Polylines left = project(s.rig.left, left_pts);
  // The right stripe is sampled at other points of the curve than the left one.
  const Polylines right = project(s.rig.right, s.arc(450, 0.37));
  PairingStats stats;
  const auto pairs = pair_stripes(s.rig.left, s.rig.right, left, right, {}, &stats);
  EXPECT_EQ(stats.left_points, 601);
  EXPECT_GE(stats.pairs, 590);  // all but the ends, where the right stripe may stop short
  EXPECT_EQ(stats.ambiguous, 0);
  EXPECT_EQ(stats.tangent, 0);
  double worst_px = 0.0, worst_mm = 0.0;
  for (const auto& p : pairs) {
    // The left point is one of the samples; its 3D point gives the true right point.
    int best = 0;
    for (int i = 0; i < static_cast<int>(left_pts.size()); ++i) {
      if ((s.rig.left.project(left_pts[i]).value() - p.left_px).norm() <
          (s.rig.left.project(left_pts[best]).value() - p.left_px).norm()) {
        best = i;
      }
    }
    const Eigen::Vector2d truth = s.rig.right.project(left_pts[best]).value();
    worst_px = std::max(worst_px, (p.right_px - truth).norm());
    const auto t = calib::triangulate(s.rig.left, s.rig.right, p.left_px, p.right_px);
    ASSERT_TRUE(t.valid);
    worst_mm = std::max(worst_mm, distance_to_section(s, t.point));
  }
  EXPECT_LT(worst_px, kMaxRightErrorPx);
  EXPECT_LT(worst_mm, kMaxCurveErrorMm);
  std::printf("pairing: %d pairs, worst right error %.2e px, worst distance to the curve %.2e mm\n",
              stats.pairs, worst_px, worst_mm);
}

TEST(Pairing, TwoBranchesCrossingTheSameLinesAreRejected) {
  const Scene s;
  const auto left_pts = s.arc(300);
  const Polylines left = project(s.rig.left, left_pts);
  // A reflection of the middle third of the stripe, 15 px to the right in the right image.
  Polylines right = project(s.rig.right, s.arc(300, 0.5));
  std::vector<Eigen::Vector2d> reflection;
  right.begin_polyline();
  for (const auto& X : s.arc(100, 0.0, kArcDeg / 3.0)) {
    const Eigen::Vector2d p = s.rig.right.project(X).value() + Eigen::Vector2d(15.0, 0.0);
    right.push_back({p.x(), p.y(), 120.0, 3.0});
    reflection.push_back(p);
  }
  PairingStats stats;
  const auto pairs = pair_stripes(s.rig.left, s.rig.right, left, right, {}, &stats);
  EXPECT_GT(stats.ambiguous, 80);  // about a third of the 301 points
  EXPECT_LT(stats.ambiguous, 120);
  EXPECT_EQ(stats.pairs + stats.ambiguous + stats.no_crossing, stats.left_points);
  for (const auto& p : pairs) {
    const auto t = calib::triangulate(s.rig.left, s.rig.right, p.left_px, p.right_px);
    EXPECT_LT(distance_to_section(s, t.point), kMaxCurveErrorMm);
    for (const auto& r : reflection) EXPECT_GT((p.right_px - r).norm(), 5.0);
  }
}

TEST(Pairing, AStripeThatFoldsBackIsAmbiguousWhereItOverlaps) {
  const Scene s;
  const Polylines left = project(s.rig.left, s.arc(300));
  // One polyline that runs along the stripe and back along a parallel copy 10 px away, over the
  // first half: a hairpin.
  const auto full = s.arc(300, 0.5);
  Polylines right;
  right.begin_polyline();
  for (auto it = full.rbegin(); it != full.rend(); ++it) {
    const Eigen::Vector2d p = s.rig.right.project(*it).value();
    right.push_back({p.x(), p.y(), 180.0, 3.0});
  }
  for (size_t i = 0; i < full.size() / 2; ++i) {
    const Eigen::Vector2d p = s.rig.right.project(full[i]).value() + Eigen::Vector2d(-10.0, 0.0);
    right.push_back({p.x(), p.y(), 180.0, 3.0});
  }
  PairingStats stats;
  pair_stripes(s.rig.left, s.rig.right, left, right, {}, &stats);
  EXPECT_GT(stats.ambiguous, 130);
  EXPECT_LT(stats.ambiguous, 170);
  EXPECT_GT(stats.pairs, 130);
}

TEST(Pairing, GapsAndShallowCrossingsAreRejected) {
  const Scene s;
  const Polylines left = project(s.rig.left, s.arc(300));
  // A right stripe with 20 of its 301 points missing in the middle: a gap of ~20 px.
  const auto pts = s.arc(300, 0.5);
  Polylines right;
  right.begin_polyline();
  for (size_t i = 0; i < pts.size(); ++i) {
    if (i >= 140 && i < 160) continue;
    const Eigen::Vector2d p = s.rig.right.project(pts[i]).value();
    right.push_back({p.x(), p.y(), 180.0, 3.0});
  }
  PairingStats stats;
  pair_stripes(s.rig.left, s.rig.right, left, right, {}, &stats);
  EXPECT_GE(stats.gap, 18);
  EXPECT_LE(stats.gap, 22);

  // A right "stripe" along an epipolar line: every crossing is too shallow.
  const Eigen::Matrix3d F = calib::fundamental_matrix(s.rig.left, s.rig.right);
  const Eigen::Vector2d pl(600.0, 500.0);
  const Eigen::Vector3d l = F * s.rig.left.undistort_pixel(pl)->homogeneous();
  Polylines along;
  along.begin_polyline();
  const Eigen::Vector2d dir = Eigen::Vector2d(-l.y(), l.x()).normalized();
  const Eigen::Vector2d normal = Eigen::Vector2d(l.x(), l.y()).normalized();
  const Eigen::Vector2d foot = -l.z() / l.head<2>().squaredNorm() * l.head<2>();
  for (int i = -50; i <= 50; ++i) {
    // Slightly rotated (5 degrees) so that it does cross the line once.
    const Eigen::Vector2d p = foot + i * dir + 0.087 * i * normal;
    along.push_back({p.x(), p.y(), 180.0, 3.0});
  }
  // The polyline is in ideal pixels; the paper lens moves it by well under a pixel here.
  Polylines one;
  one.begin_polyline();
  one.push_back({pl.x(), pl.y(), 180.0, 3.0});
  pair_stripes(s.rig.left, s.rig.right, one, along, {}, &stats);
  EXPECT_EQ(stats.tangent, 1);
  EXPECT_EQ(stats.pairs, 0);
}

TEST(Pairing, MaxPairsSpreadsTheChosenPoints) {
  const Scene s;
  const Polylines left = project(s.rig.left, s.arc(999));
  const Polylines right = project(s.rig.right, s.arc(999, 0.5));
  PairingOptions o;
  o.max_pairs = 250;
  PairingStats stats;
  const auto pairs = pair_stripes(s.rig.left, s.rig.right, left, right, o, &stats);
  EXPECT_LE(stats.left_points, 250);
  EXPECT_GE(stats.left_points, 240);
  EXPECT_GE(stats.pairs, 235);
  // Spread over the whole stripe: the first and last are near its two ends.
  EXPECT_LT((pairs.front().left_px - s.rig.left.project(s.arc(999).front()).value()).norm(), 10.0);
  EXPECT_LT((pairs.back().left_px - s.rig.left.project(s.arc(999).back()).value()).norm(), 10.0);
}

// The steps that let two threads share the pairing (StereoPairer::prepare, plan, search in parts,
// merge) give pair()'s pairs in its order and its statistics, for every split and with
// max_pairs's stride, also when the parts are uneven (7 parts of 601 or of 201 points).
TEST(Pairing, ThePartsOfTheSearchGiveWhatOnePairGives) {
  const Scene s;
  const Polylines left = project(s.rig.left, s.arc(600));
  const Polylines right = project(s.rig.right, s.arc(450, 0.37));
  for (const int max_pairs : {0, 250}) {
    PairingOptions o;
    o.max_pairs = max_pairs;
    StereoPairer whole(s.rig.left, s.rig.right, o);
    std::vector<StripePair> expected;
    whole.pair(left, right, &expected);
    ASSERT_GT(expected.size(), 150u);
    for (const int parts : {1, 2, 3, 7}) {
      SCOPED_TRACE("max_pairs " + std::to_string(max_pairs) + ", " + std::to_string(parts) +
                   " parts");
      StereoPairer split(s.rig.left, s.rig.right, o);
      split.prepare(right);
      PairingStats total = split.plan(left);
      std::vector<StripePair> all;
      for (int k = 0; k < parts; ++k) {
        std::vector<StripePair> out;
        PairingStats part;
        split.search(left, k, parts, &out, &part);
        EXPECT_EQ(part.pairs, static_cast<int>(out.size()));
        all.insert(all.end(), out.begin(), out.end());
        StereoPairer::merge(part, &total);
      }
      ASSERT_EQ(all.size(), expected.size());
      for (size_t i = 0; i < all.size(); ++i) {
        EXPECT_EQ(all[i].left_px, expected[i].left_px) << i;
        EXPECT_EQ(all[i].right_px, expected[i].right_px) << i;
      }
      const PairingStats& w = whole.stats();
      EXPECT_EQ(total.left_points, w.left_points);
      EXPECT_EQ(total.pairs, w.pairs);
      EXPECT_EQ(total.no_crossing, w.no_crossing);
      EXPECT_EQ(total.gap, w.gap);
      EXPECT_EQ(total.tangent, w.tangent);
      EXPECT_EQ(total.ambiguous, w.ambiguous);
      EXPECT_EQ(total.undistort_failed, w.undistort_failed);
      EXPECT_EQ(total.segment_tests, w.segment_tests);
    }
  }
}

TEST(Pairing, EpipoleInsideTheImageFallsBackToTestingEverySegment) {
  // The right camera 150 mm behind the left one and 10 mm aside: the left centre projects near
  // the middle of the right image, the epipolar lines fan out from there over all directions.
  calib::Camera left;
  left.image_size = {1280, 1024};
  left.intrinsics = {1600.0, 1600.0, 0.0, 640.0, 512.0};
  calib::Camera right = left;
  right.pose.t = {10.0, 0.0, 150.0};
  const Eigen::Vector2d e = right.project(left.pose.center()).value();
  ASSERT_GT(e.x(), 0.0);
  ASSERT_LT(e.x(), 1280.0);
  // A stripe on a tilted plane 600 mm away, to the side of the epipole.
  std::vector<Eigen::Vector3d> curve;
  for (int i = 0; i <= 400; ++i) {
    const double t = -0.6 + 1.2 * i / 400.0;
    curve.emplace_back(60.0 + 40.0 * std::cos(t), 40.0 * std::sin(t), 600.0 + 30.0 * std::sin(t));
  }
  Polylines l, r;
  l.begin_polyline();
  r.begin_polyline();
  for (const auto& X : curve) {
    const Eigen::Vector2d pl = left.project(X).value();
    l.push_back({pl.x(), pl.y(), 180.0, 3.0});
  }
  for (int i = 0; i < static_cast<int>(curve.size()) - 1; ++i) {
    const Eigen::Vector2d pr = right.project(0.5 * (curve[i] + curve[i + 1])).value();
    r.push_back({pr.x(), pr.y(), 180.0, 3.0});
  }
  PairingStats stats;
  const auto pairs = pair_stripes(left, right, l, r, {}, &stats);
  EXPECT_GT(stats.pairs, 300);
  for (const auto& p : pairs) {
    const auto t =
        calib::triangulate(left, right, p.left_px, p.right_px, calib::TriangulationMethod::kLinear);
    ASSERT_TRUE(t.valid);
    double best = 1e9;
    for (const auto& X : curve) best = std::min(best, (X - t.point).norm());
    EXPECT_LT(best, 0.5);  // on the curve (the samples are 0.2 mm apart)
  }
}

TEST(Pairing, BadOptionsAreErrors) {
  const Scene s;
  PairingOptions o;
  o.max_gap_px = 0.0;
  EXPECT_THROW(StereoPairer(s.rig.left, s.rig.right, o), MeasureError);
  o = PairingOptions{};
  o.min_crossing_angle_deg = 95.0;
  EXPECT_THROW(StereoPairer(s.rig.left, s.rig.right, o), MeasureError);
}

TEST(TriangulatePairs, BothMethodsPutThePointsOnTheCurve) {
  const Scene s;
  const Polylines left = project(s.rig.left, s.arc(300));
  const Polylines right = project(s.rig.right, s.arc(300, 0.5));
  const auto pairs = pair_stripes(s.rig.left, s.rig.right, left, right);
  for (auto method : {calib::TriangulationMethod::kOptimal, calib::TriangulationMethod::kLinear}) {
    TriangulationOptions o;
    o.method = method;
    std::vector<Eigen::Vector3d> points;
    TriangulationStats stats;
    triangulate_pairs(s.rig.left, s.rig.right, pairs, o, &points, &stats);
    EXPECT_EQ(stats.points, static_cast<int>(pairs.size()));
    EXPECT_LT(stats.rms_reprojection_px, 1e-3);
    for (const auto& X : points) EXPECT_LT(distance_to_section(s, X), kMaxCurveErrorMm);
  }
  // A mismatched pair (right point 5 px off its epipolar line) is rejected.
  std::vector<StripePair> bad = {pairs[10]};
  bad[0].right_px.y() += 5.0;
  std::vector<Eigen::Vector3d> points;
  TriangulationStats stats;
  triangulate_pairs(s.rig.left, s.rig.right, bad, {}, &points, &stats);
  EXPECT_EQ(stats.rejected, 1);
  EXPECT_TRUE(points.empty());
}

}  // namespace
}  // namespace station::measure
