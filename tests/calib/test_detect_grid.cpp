// Grid identification (calib/target_detect.h) on projected target points: every in-plane rotation,
// missing points, clutter, a strong lens, strong perspective, and each way it must fail.
#include <algorithm>
#include <cmath>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <Eigen/Geometry>

#include "calib/paper_rig.h"
#include "calib/target.h"
#include "calib/target_detect.h"
#include "tests/calib/synthetic.h"

namespace station::calib {
namespace {

constexpr ImageSize kImage{1280, 1024};
// Feature noise: about what the dot and corner detectors measure on renders (0.015-0.02 px RMS),
// tripled.
constexpr double kNoisePx = 0.05;

// The camera turned about its optical axis: R' = Rz(angle) R, t' = Rz(angle) t.
Camera rolled(Camera c, double deg) {
  const Eigen::Matrix3d Rz =
      Eigen::AngleAxisd(deg * M_PI / 180.0, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  c.pose.R = Rz * c.pose.R;
  c.pose.t = Rz * c.pose.t;
  return c;
}

struct Scene {
  std::vector<Eigen::Vector2d> features;
  std::vector<int> truth_id;  // -1 for clutter
  int present = 0;            // target points among the features
};

// The target's points seen by `cam`, with noise; each dropped with probability `drop`, plus
// `clutter` random features anywhere in the image.
Scene observe(const Camera& cam, const Target& target, double drop, int clutter,
              std::mt19937_64& rng) {
  Scene s;
  std::normal_distribution<double> noise(0.0, kNoisePx);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const Point3List world = target.points();
  for (size_t i = 0; i < world.size(); ++i) {
    const auto p = cam.project(world[i]);
    if (!p || u(rng) < drop) continue;
    s.features.push_back(*p + Eigen::Vector2d(noise(rng), noise(rng)));
    s.truth_id.push_back(static_cast<int>(i));
    ++s.present;
  }
  for (int k = 0; k < clutter; ++k) {
    s.features.emplace_back(u(rng) * kImage.width, u(rng) * kImage.height);
    s.truth_id.push_back(-1);
  }
  return s;
}

// Number of identified points whose id is not the truth.
int wrong_ids(const Scene& s, const DetectionResult& d) {
  int wrong = 0;
  for (const auto& p : d.points) {
    const auto it = std::find_if(s.features.begin(), s.features.end(),
                                 [&](const auto& f) { return (f - p.image_px).norm() < 1e-12; });
    EXPECT_NE(it, s.features.end());
    if (it == s.features.end() || s.truth_id[it - s.features.begin()] != p.id) ++wrong;
  }
  return wrong;
}

TEST(DetectGrid, EveryInPlaneRotationOfBothCameras) {
  const StereoRig rig = paper_rig();
  const Target target = paper_target();
  std::mt19937_64 rng(11);
  for (const Camera* base : {&rig.left, &rig.right}) {
    for (int deg = 0; deg < 360; deg += 15) {
      SCOPED_TRACE(base->name + " rolled " + std::to_string(deg) + " degrees");
      const Scene s = observe(rolled(*base, deg), target, 0.0, 0, rng);
      const DetectionResult d = identify_target_points(s.features, target, kImage);
      EXPECT_EQ(d.points.size(), 120u);
      EXPECT_EQ(wrong_ids(s, d), 0);
      // Labellings are told apart by a wide margin (the runner-up is the planes swapped).
      EXPECT_GT(d.diagnostics.runner_up_rms_px, 10.0 * d.diagnostics.best_rms_px);
    }
  }
}

TEST(DetectGrid, RowColumnAndPlaneOfEachPoint) {
  const Target target = paper_target();
  std::mt19937_64 rng(12);
  const Scene s = observe(paper_rig().left, target, 0.0, 0, rng);
  const DetectionResult d = identify_target_points(s.features, target, kImage);
  ASSERT_EQ(d.points.size(), 120u);
  for (const auto& p : d.points) {
    const TargetPlane& plane = target.planes.at(p.plane);
    const int first = p.plane == 0 ? 0 : target.planes[0].rows * target.planes[0].columns;
    EXPECT_EQ(p.id, first + p.row * plane.columns + p.column);
    EXPECT_EQ(p.image_px, p.measured_px);
  }
  EXPECT_EQ(d.world(target).size(), 120u);
  EXPECT_EQ(d.image().size(), 120u);
  ASSERT_NE(d.find(77), nullptr);
  EXPECT_EQ(d.find(77)->id, 77);
  EXPECT_EQ(d.find(120), nullptr);
}

// Random losses (10% of the points) and 20 clutter features: every point identified is the right
// one, and all present points are found whenever at least 80% are present.
TEST(DetectGrid, MissingPointsAndClutter) {
  const StereoRig rig = paper_rig();
  const Target target = paper_target();
  std::mt19937_64 rng(13);
  int runs = 0;
  for (const Camera* base : {&rig.left, &rig.right}) {
    for (int deg = 0; deg < 360; deg += 30) {
      SCOPED_TRACE(base->name + " rolled " + std::to_string(deg) + " degrees");
      const Scene s = observe(rolled(*base, deg), target, 0.1, 20, rng);
      if (s.present < 96) continue;
      ++runs;
      const DetectionResult d = identify_target_points(s.features, target, kImage);
      EXPECT_EQ(wrong_ids(s, d), 0);
      EXPECT_GE(static_cast<int>(d.points.size()), s.present - 2);
    }
  }
  EXPECT_GE(runs, 12);
}

// The brown lens of the other calib tests (barrel distortion the DLT does not model), and the
// rig moved in to 60% of its distance with a shorter lens (strong perspective).
TEST(DetectGrid, StrongLensAndStrongPerspective) {
  const Target target = paper_target();
  std::mt19937_64 rng(14);
  for (int variant = 0; variant < 2; ++variant) {
    StereoRig rig = paper_rig();
    for (Camera* c : {&rig.left, &rig.right}) {
      if (variant == 0) {
        c->model = DistortionModel::kBrown;
        c->dist = testing::brown_camera().dist;
      } else {
        const Eigen::Vector3d aim(60.0, 120.0, 60.0);
        const Eigen::Vector3d centre = aim + 0.6 * (c->pose.center() - aim);
        c->pose.t = -c->pose.R * centre;
        c->intrinsics.fx *= 0.75;
        c->intrinsics.fy *= 0.75;
      }
    }
    for (const Camera* base : {&rig.left, &rig.right}) {
      for (int deg = 0; deg < 360; deg += 45) {
        SCOPED_TRACE((variant == 0 ? "brown lens, " : "close range, ") + base->name + " rolled " +
                     std::to_string(deg) + " degrees");
        const Scene s = observe(rolled(*base, deg), target, 0.0, 0, rng);
        const DetectionResult d = identify_target_points(s.features, target, kImage);
        EXPECT_EQ(d.points.size(), 120u);
        EXPECT_EQ(wrong_ids(s, d), 0);
      }
    }
  }
}

// Why paper_target() starts the wall's rows 10 mm further from the fold than the floor's: with
// identical grids a 180-degree turn about the fold's bisector maps the target onto itself, both
// labellings fit the image exactly, and detection must say so instead of guessing.
TEST(DetectGrid, SymmetricTargetIsAmbiguous) {
  Target symmetric = paper_target();
  symmetric.planes[1].first_offset_mm = symmetric.planes[0].first_offset_mm;
  std::mt19937_64 rng(15);
  const Scene s = observe(paper_rig().left, symmetric, 0.0, 0, rng);
  try {
    identify_target_points(s.features, symmetric, kImage);
    FAIL() << "a symmetric target was identified";
  } catch (const TargetDetectionError& e) {
    EXPECT_EQ(e.failure(), DetectionFailure::kAmbiguous);
    EXPECT_NE(std::string(e.what()).find("ambiguous"), std::string::npos) << e.what();
  }
}

// A target file with more columns than the image shows: the offset cannot be known.
TEST(DetectGrid, GridSmallerThanTheTargetFileIsAmbiguous) {
  const Target target = paper_target();
  Target wider = target;
  for (auto& plane : wider.planes) plane.columns = 12;
  std::mt19937_64 rng(16);
  const Scene s = observe(paper_rig().left, target, 0.0, 0, rng);
  try {
    identify_target_points(s.features, wider, kImage);
    FAIL() << "an offset was guessed";
  } catch (const TargetDetectionError& e) {
    EXPECT_EQ(e.failure(), DetectionFailure::kAmbiguous) << e.what();
  }
}

TEST(DetectGrid, FailuresSayWhy) {
  const Target target = paper_target();
  std::mt19937_64 rng(17);
  const Scene s = observe(paper_rig().left, target, 0.0, 0, rng);
  auto failure_of = [&](const std::vector<Eigen::Vector2d>& f) {
    try {
      identify_target_points(f, target, kImage);
    } catch (const TargetDetectionError& e) {
      EXPECT_EQ(e.partial().diagnostics.failure, e.failure());
      EXPECT_FALSE(e.partial().diagnostics.summary.empty());
      return std::make_pair(e.failure(), std::string(e.what()));
    }
    return std::make_pair(DetectionFailure::kNone, std::string());
  };
  // Nothing at all, and clutter only.
  EXPECT_EQ(failure_of({}).first, DetectionFailure::kNoTarget);
  std::uniform_real_distribution<double> u(0.0, 1000.0);
  std::vector<Eigen::Vector2d> clutter;
  for (int k = 0; k < 300; ++k) clutter.emplace_back(u(rng), u(rng));
  const auto [f_clutter, m_clutter] = failure_of(clutter);
  EXPECT_EQ(f_clutter, DetectionFailure::kNoTarget) << m_clutter;
  EXPECT_NE(m_clutter.find("no target"), std::string::npos) << m_clutter;
  // One plane only.
  const std::vector<Eigen::Vector2d> floor(s.features.begin(), s.features.begin() + 60);
  const auto [f_floor, m_floor] = failure_of(floor);
  EXPECT_EQ(f_floor, DetectionFailure::kIncomplete);
  EXPECT_NE(m_floor.find("two"), std::string::npos) << m_floor;
  // Cropped: the image's right part cut off, 88 of 120 points (73%) left.
  std::vector<Eigen::Vector2d> cropped;
  for (const auto& p : s.features) {
    if (p.x() < 750.0) cropped.push_back(p);
  }
  ASSERT_EQ(cropped.size(), 88u);
  const auto [f_crop, m_crop] = failure_of(cropped);
  EXPECT_EQ(f_crop, DetectionFailure::kIncomplete);
  EXPECT_NE(m_crop.find("88 of 120"), std::string::npos) << m_crop;
  EXPECT_NE(m_crop.find("80%"), std::string::npos) << m_crop;
}

// Down to 80% is accepted: the wall's two far rows and four dots of the floor's last row hidden.
TEST(DetectGrid, EightyPercentIsEnough) {
  const Target target = paper_target();
  std::mt19937_64 rng(18);
  const Scene s = observe(paper_rig().left, target, 0.0, 0, rng);
  std::vector<Eigen::Vector2d> kept;
  for (size_t k = 0; k < s.features.size(); ++k) {
    const int id = s.truth_id[k];
    if (id >= 100 || (id >= 50 && id < 54)) continue;
    kept.push_back(s.features[k]);
  }
  ASSERT_EQ(kept.size(), 96u);
  const DetectionResult d = identify_target_points(kept, target, kImage);
  EXPECT_EQ(d.points.size(), 96u);
  EXPECT_EQ(wrong_ids(s, d), 0);
  EXPECT_DOUBLE_EQ(d.diagnostics.coverage, 0.8);
}

// Both planes' columns run along the fold. With the end columns of both planes out of view, a
// shift of every column index moves the whole target along the fold, which the camera pose
// absorbs exactly: which columns are seen cannot be known, and detection says so.
TEST(DetectGrid, EndColumnsOfBothPlanesHiddenIsAmbiguous) {
  const Target target = paper_target();
  std::mt19937_64 rng(19);
  const Scene s = observe(paper_rig().left, target, 0.0, 0, rng);
  std::vector<Eigen::Vector2d> kept;
  for (size_t k = 0; k < s.features.size(); ++k) {
    if (s.truth_id[k] % 10 != 9) kept.push_back(s.features[k]);  // column 9 of both planes
  }
  ASSERT_EQ(kept.size(), 108u);
  try {
    identify_target_points(kept, target, kImage);
    FAIL() << "a column offset was guessed";
  } catch (const TargetDetectionError& e) {
    EXPECT_EQ(e.failure(), DetectionFailure::kAmbiguous) << e.what();
  }
}

}  // namespace
}  // namespace station::calib
