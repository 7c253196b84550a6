// Left-handed world frames: correspondences whose target axes are mirrored with respect to the
// image axes are calibrated in the mirrored frame, with proper rotations, and triangulate back into
// the user's own frame; data that no mirror explains still fails with the point or camera named.
#include <cmath>
#include <fstream>
#include <iterator>
#include <random>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <Eigen/Dense>
#include <opencv2/calib3d.hpp>

#include "calib/calib_file.h"
#include "calib/error.h"
#include "calib/refine.h"
#include "calib/stereo.h"
#include "calib/triangulate.h"
#include "calib/world_frame.h"
#include "tests/calib/synthetic.h"
#include "tests/support/files.h"

namespace station::calib {
namespace {

using ::testing::HasSubstr;

// Scenario: the paper's rig and two-plane target (120 points). The user labels the target's v
// axis the other way (Y negated), so their frame is left-handed with respect to the image axes.
// Limits, stated up front, against the synthetic truth.
constexpr double kNoisePx = 0.05;               // per-coordinate Gaussian pixel noise, noisy cases
constexpr double kNoiseFreeFocalRel = 1e-6;     // fx, fy relative error, noise-free
constexpr double kNoiseFreePrincipalPx = 1e-3;  // cx, cy, skew, noise-free
constexpr double kNoiseFreeRmsPx = 1e-6;        // reprojection RMS, noise-free
constexpr double kNoiseFreeTriangulationMm = 1e-6;  // triangulated target points, noise-free
constexpr double kNoisyFocalRel = 5e-3;             // fx, fy within 0.5 % for kNoisePx
constexpr double kNoisyRmsPx = 0.1;               // reprojection RMS for kNoisePx (expected ~0.07)
constexpr double kNoisyBaselineMm = 0.5;          // baseline error for kNoisePx
constexpr double kNoisyTriangulationRmsMm = 0.1;  // RMS 3D error of the target points (~0.07)
// The mirrored calibration is the right-handed one rotated: the same noisy pixels triangulate to
// the same points, mirrored, within this.
constexpr double kSameAsRightHandedMm = 1e-4;
constexpr double kRotationDetTolerance = 1e-12;  // |det R - 1| of every stored rotation
constexpr double kVsOpenCvFocalRel = 5e-3;  // our fx, fy against OpenCV's on the same noisy data

// The user's frame: the true target frame with its Y (the target's v axis) negated.
Eigen::Vector3d flip_v(const Eigen::Vector3d& X) { return {X.x(), -X.y(), X.z()}; }

Point3List user_points(const Point3List& truth) {
  Point3List out;
  for (const auto& X : truth) out.push_back(flip_v(X));
  return out;
}

RefineOptions paper_options() {
  RefineOptions o;
  o.model = DistortionModel::kPaper;
  return o;
}

struct Scenario {
  StereoRig rig = paper_rig();
  Point3List truth = paper_target().points();
  Point3List user = user_points(truth);
  Point2List left, right;

  explicit Scenario(double noise_px, unsigned seed = 7) {
    std::mt19937_64 rng(seed);
    left = testing::project_all(rig.left, truth);
    right = testing::project_all(rig.right, truth);
    if (noise_px > 0.0) {
      left = testing::add_noise(left, noise_px, rng);
      right = testing::add_noise(right, noise_px, rng);
    }
  }
};

// What `stationctl calibrate --points` does: detect the frame, calibrate in it.
struct FramedStereo {
  WorldFrame frame;
  StereoCalibration stereo;
};

FramedStereo calibrate_in_any_frame(const Point3List& world, const Point2List& left,
                                    const Point2List& right, const RefineOptions& o) {
  FramedStereo f;
  f.frame = detect_world_frame(world, {left, right}, {"left", "right"}, o.dlt);
  f.stereo = calibrate_stereo(f.frame.to_calibration_frame(world), left, right, {1280, 1024},
                              {1280, 1024}, o);
  return f;
}

void expect_intrinsics_near(const Camera& got, const Camera& truth, double focal_rel,
                            double principal_px) {
  const Intrinsics& g = got.intrinsics;
  const Intrinsics& t = truth.intrinsics;
  EXPECT_NEAR(g.fx, t.fx, focal_rel * t.fx) << got.name;
  EXPECT_NEAR(g.fy, t.fy, focal_rel * t.fy) << got.name;
  EXPECT_NEAR(g.cx, t.cx, principal_px) << got.name;
  EXPECT_NEAR(g.cy, t.cy, principal_px) << got.name;
}

TEST(WorldFrame, MirrorIsItsOwnInverseAndNamesItsAxis) {
  WorldFrame f;
  const Eigen::Vector3d X(1.0, -2.0, 3.0);
  EXPECT_EQ(f.to_calibration_frame(X), X);  // right-handed: no change
  f.handedness = Handedness::kLeft;
  f.mirrored_axis = 2;
  EXPECT_EQ(f.to_calibration_frame(X), Eigen::Vector3d(1.0, -2.0, -3.0));
  EXPECT_EQ(f.to_user_frame(f.to_calibration_frame(X)), X);
  EXPECT_EQ(f.axis_name(), 'z');
  EXPECT_EQ(to_string(Handedness::kLeft), "left-handed");
  EXPECT_EQ(parse_handedness("right-handed"), Handedness::kRight);
  EXPECT_FALSE(parse_handedness("left").has_value());
  EXPECT_EQ(parse_axis_name("y"), 1);
  EXPECT_FALSE(parse_axis_name("w").has_value());
}

TEST(WorldFrame, RightHandedDataStaysRightHanded) {
  const Scenario s(0.0);
  EXPECT_EQ(world_handedness(s.truth, s.left), Handedness::kRight);
  EXPECT_EQ(world_handedness(s.truth, s.right), Handedness::kRight);
  const WorldFrame f = detect_world_frame(s.truth, {s.left, s.right}, {"left", "right"});
  EXPECT_FALSE(f.left_handed());
}

TEST(WorldFrame, MirroredTargetCalibratesNoiseFree) {
  const Scenario s(0.0);
  // The strict chain refuses the user's frame, and says what it is.
  try {
    calibrate_camera(s.user, s.left, {1280, 1024}, paper_options(), "left");
    ADD_FAILURE() << "a left-handed frame calibrated without its mirror";
  } catch (const CalibError& e) {
    EXPECT_THAT(e.what(), HasSubstr("left-handed"));
  }
  EXPECT_EQ(world_handedness(s.user, s.left), Handedness::kLeft);
  EXPECT_EQ(world_handedness(s.user, s.right), Handedness::kLeft);

  const FramedStereo f = calibrate_in_any_frame(s.user, s.left, s.right, paper_options());
  ASSERT_TRUE(f.frame.left_handed());
  EXPECT_EQ(f.frame.axis_name(), 'z');
  // Mirroring the user's v axis and then z is a rotation of the true frame by 180 degrees about
  // x: the intrinsics, the distortion and the rig are the truth's.
  for (const auto* pair : {&f.stereo.left, &f.stereo.right}) {
    const Camera& truth = pair == &f.stereo.left ? s.rig.left : s.rig.right;
    expect_intrinsics_near(pair->camera, truth, kNoiseFreeFocalRel, kNoiseFreePrincipalPx);
    EXPECT_NEAR(pair->camera.intrinsics.skew, truth.intrinsics.skew, kNoiseFreePrincipalPx);
    EXPECT_LT(pair->rms_px, kNoiseFreeRmsPx);
    EXPECT_NEAR(pair->camera.pose.R.determinant(), 1.0, kRotationDetTolerance);
  }
  const RigGeometry g = rig_geometry(s.rig.left, s.rig.right);
  EXPECT_NEAR(f.stereo.geometry.baseline_mm, g.baseline_mm, 1e-6);
  EXPECT_NEAR(f.stereo.geometry.R.determinant(), 1.0, kRotationDetTolerance);

  // Triangulated through the calibration and mirrored back: the user's own coordinates.
  double worst = 0.0;
  for (size_t i = 0; i < s.user.size(); ++i) {
    const Triangulated t =
        triangulate(f.stereo.left.camera, f.stereo.right.camera, s.left[i], s.right[i]);
    ASSERT_TRUE(t.valid) << i;
    worst = std::max(worst, (f.frame.to_user_frame(t.point) - s.user[i]).norm());
  }
  EXPECT_LT(worst, kNoiseFreeTriangulationMm);
}

TEST(WorldFrame, MirroredTargetCalibratesWithNoise) {
  const Scenario s(kNoisePx, 42);
  const FramedStereo f = calibrate_in_any_frame(s.user, s.left, s.right, paper_options());
  ASSERT_TRUE(f.frame.left_handed());
  expect_intrinsics_near(f.stereo.left.camera, s.rig.left, kNoisyFocalRel, 5.0);
  expect_intrinsics_near(f.stereo.right.camera, s.rig.right, kNoisyFocalRel, 5.0);
  EXPECT_LT(f.stereo.left.rms_px, kNoisyRmsPx);
  EXPECT_LT(f.stereo.right.rms_px, kNoisyRmsPx);
  EXPECT_NEAR(f.stereo.geometry.baseline_mm, rig_geometry(s.rig.left, s.rig.right).baseline_mm,
              kNoisyBaselineMm);
  const StereoCalibration right_handed =
      calibrate_stereo(s.truth, s.left, s.right, {1280, 1024}, {1280, 1024}, paper_options());
  double sum_sq = 0.0, worst_vs_right_handed = 0.0;
  for (size_t i = 0; i < s.user.size(); ++i) {
    const Triangulated t =
        triangulate(f.stereo.left.camera, f.stereo.right.camera, s.left[i], s.right[i]);
    const Triangulated r =
        triangulate(right_handed.left.camera, right_handed.right.camera, s.left[i], s.right[i]);
    ASSERT_TRUE(t.valid && r.valid) << i;
    sum_sq += (f.frame.to_user_frame(t.point) - s.user[i]).squaredNorm();
    worst_vs_right_handed =
        std::max(worst_vs_right_handed, (f.frame.to_user_frame(t.point) - flip_v(r.point)).norm());
  }
  EXPECT_LT(worst_vs_right_handed, kSameAsRightHandedMm);
  const double rms_mm = std::sqrt(sum_sq / static_cast<double>(s.user.size()));
  std::printf(
      "left-handed, %.2f px noise: fx %.3f (truth %.3f), 3D RMS %.4f mm, %.2g mm from the "
      "right-handed calibration\n",
      kNoisePx, f.stereo.left.camera.intrinsics.fx, s.rig.left.intrinsics.fx, rms_mm,
      worst_vs_right_handed);
  EXPECT_LT(rms_mm, kNoisyTriangulationRmsMm);
}

// "A v axis that points up": the image mirrored instead of the target. The mirrored camera has
// the true fx, fy and distortion, cy reflected about the image's middle and the skew negated.
TEST(WorldFrame, ImageVAxisUpCalibratesAsAMirror) {
  const Scenario s(0.0);
  Point2List up = s.left;
  for (auto& p : up) p.y() = 1024.0 - p.y();
  ASSERT_EQ(world_handedness(s.truth, up), Handedness::kLeft);
  const WorldFrame f = detect_world_frame(s.truth, {up}, {"camera"});
  ASSERT_TRUE(f.left_handed());
  const CameraCalibration c =
      calibrate_camera(f.to_calibration_frame(s.truth), up, {1280, 1024}, paper_options());
  const Intrinsics& t = s.rig.left.intrinsics;
  const Intrinsics& k = c.camera.intrinsics;
  EXPECT_NEAR(k.fx, t.fx, kNoiseFreeFocalRel * t.fx);
  EXPECT_NEAR(k.fy, t.fy, kNoiseFreeFocalRel * t.fy);
  EXPECT_NEAR(k.cx, t.cx, kNoiseFreePrincipalPx);
  EXPECT_NEAR(k.cy, 1024.0 - t.cy, kNoiseFreePrincipalPx);
  EXPECT_NEAR(k.skew, -t.skew, kNoiseFreePrincipalPx);
  EXPECT_LT(c.rms_px, kNoiseFreeRmsPx);
  EXPECT_NEAR(c.camera.pose.R.determinant(), 1.0, kRotationDetTolerance);
}

TEST(WorldFrame, CamerasThatDisagreeAreAnError) {
  // The left camera sees the true frame, the right one a mirror image (its u flipped): no one
  // world frame explains both.
  const Scenario s(0.0);
  Point2List mirrored = s.right;
  for (auto& p : mirrored) p.x() = 1280.0 - p.x();
  try {
    detect_world_frame(s.truth, {s.left, mirrored}, {"left", "right"});
    ADD_FAILURE() << "cameras of opposite handedness were accepted";
  } catch (const CalibError& e) {
    EXPECT_THAT(e.what(), HasSubstr("left camera's points imply a right-handed world frame"));
    EXPECT_THAT(e.what(), HasSubstr("right camera's a left-handed one"));
    EXPECT_THAT(e.what(), HasSubstr("check that"));
  }
}

// Points mixed up: the floor's pixels given with the user's frame and the wall's with the true
// one. Neither the frame nor its mirror puts every point in front of the camera.
TEST(WorldFrame, MixedUpPointsStillFailWithAPointNamed) {
  const Scenario s(0.0);
  Point3List mixed = s.truth;
  for (size_t i = 0; i < mixed.size() / 2; ++i) mixed[i] = s.user[i];
  EXPECT_FALSE(world_handedness(mixed, s.left).has_value());
  const WorldFrame f = detect_world_frame(mixed, {s.left, s.right}, {"left", "right"});
  EXPECT_FALSE(f.left_handed());
  try {
    calibrate_camera_blaming(f.to_calibration_frame(mixed), s.left, {1280, 1024}, paper_options(),
                             "left");
    ADD_FAILURE() << "mixed-up points calibrated";
  } catch (const CalibError& e) {
    EXPECT_THAT(e.what(), HasSubstr("left: point "));
  }
}

TEST(WorldFrame, CalibrationFileKeepsTheFrameAndProperRotations) {
  const Scenario s(0.0);
  const FramedStereo f = calibrate_in_any_frame(s.user, s.left, s.right, paper_options());
  CalibrationData d = make_calibration_data(f.stereo, "paper-two-plane-dots");
  d.world_frame = f.frame;
  test_support::TempDir dir("world_frame_test");
  const std::string path = dir.file("left_handed.yaml");
  save_calibration(path, d);
  const CalibrationData back = load_calibration(path);
  EXPECT_TRUE(back.world_frame.left_handed());
  EXPECT_EQ(back.world_frame.mirrored_axis, 2);
  for (const auto& r : back.cameras) {
    EXPECT_NEAR(r.camera.pose.R.determinant(), 1.0, kRotationDetTolerance) << r.camera.name;
  }
  // A right-handed calibration says so, and loads as right-handed.
  CalibrationData right = d;
  right.world_frame = WorldFrame{};
  const std::string right_path = dir.file("right_handed.yaml");
  save_calibration(right_path, right);
  EXPECT_FALSE(load_calibration(right_path).world_frame.left_handed());
}

// The frame's fields are checked like every other: the message names the file, the field, the fix.
TEST(WorldFrame, CalibrationFileRefusesBadFrameFields) {
  const Scenario s(0.0);
  const FramedStereo f = calibrate_in_any_frame(s.user, s.left, s.right, paper_options());
  CalibrationData d = make_calibration_data(f.stereo, "paper-two-plane-dots");
  d.world_frame = f.frame;
  test_support::TempDir dir("world_frame_fields");
  const std::string good = dir.file("good.yaml");
  save_calibration(good, d);
  std::ifstream in(good, std::ios::binary);
  const std::string text((std::istreambuf_iterator<char>(in)), {});
  const auto error_for = [&](const std::string& from, const std::string& to) {
    std::string edited = text;
    const size_t at = edited.find(from);
    EXPECT_NE(at, std::string::npos) << from;
    if (at != std::string::npos) edited.replace(at, from.size(), to);
    const std::string path = dir.file("edited.yaml");
    std::ofstream(path, std::ios::binary) << edited;
    try {
      load_calibration(path);
    } catch (const CalibError& e) {
      EXPECT_THAT(e.what(), HasSubstr(path + ": "));
      return std::string(e.what());
    }
    ADD_FAILURE() << "loaded with " << to;
    return std::string();
  };
  EXPECT_THAT(error_for("world_frame: left-handed", "world_frame: sideways"),
              HasSubstr("world_frame: expected right-handed or left-handed, got \"sideways\""));
  EXPECT_THAT(error_for("world_mirror_axis: z\n", ""), HasSubstr("world_mirror_axis: missing"));
  EXPECT_THAT(error_for("world_mirror_axis: z", "world_mirror_axis: w"),
              HasSubstr("world_mirror_axis: expected x, y or z"));
  EXPECT_THAT(error_for("world_frame: left-handed", "world_frame: right-handed"),
              HasSubstr("world_mirror_axis: present, but the world frame is right-handed"));
  // Without the field a file is right-handed, as every file before it.
  std::string old = text;
  old.erase(old.find("world_frame: left-handed\n"),
            std::string("world_frame: left-handed\n").size());
  old.erase(old.find("world_mirror_axis: z\n"), std::string("world_mirror_axis: z\n").size());
  const std::string old_path = dir.file("old.yaml");
  std::ofstream(old_path, std::ios::binary) << old;
  EXPECT_FALSE(load_calibration(old_path).world_frame.left_handed());
}

// OpenCV's calibrateCamera takes a planar view in any labelling: each plane of the target, in the
// user's own (left-handed) coordinates, is one view. Same lens model (brown k1 k2, no skew) and the
// same noisy pixels as our calibration in the mirrored frame.
TEST(WorldFrame, AgreesWithOpenCvOnPlanarViewsOfTheMirroredTarget) {
  Camera truth = testing::brown_camera();
  truth.dist = {-0.12, 0.08, 0.0, 0.0, 0.0};
  truth.intrinsics.skew = 0.0;
  const Point3List world = paper_target().points();
  std::mt19937_64 rng(3);
  const Point2List px = testing::add_noise(testing::project_all(truth, world), kNoisePx, rng);
  const Point3List user = user_points(world);

  RefineOptions o;  // brown, k1 k2
  o.fix_skew = true;
  const WorldFrame frame = detect_world_frame(user, {px}, {"camera"});
  ASSERT_TRUE(frame.left_handed());
  const CameraCalibration ours =
      calibrate_camera(frame.to_calibration_frame(user), px, {1280, 1024}, o);

  // The floor (z = 0) and the wall (x = 0), each in its own plane coordinates.
  std::vector<std::vector<cv::Point3f>> obj(2);
  std::vector<std::vector<cv::Point2f>> img(2);
  for (size_t i = 0; i < user.size(); ++i) {
    const Eigen::Vector3d& X = user[i];
    const int view = i < user.size() / 2 ? 0 : 1;
    ASSERT_NEAR(view == 0 ? X.z() : X.x(), 0.0, 1e-12) << "point " << i << " is off its plane";
    if (view == 0) obj[0].emplace_back(X.x(), X.y(), 0.0f);
    if (view == 1) obj[1].emplace_back(X.y(), X.z(), 0.0f);
    img[view].emplace_back(px[i].x(), px[i].y());
  }
  cv::Mat K, D;
  std::vector<cv::Mat> rvecs, tvecs;
  const double cv_rms = cv::calibrateCamera(obj, img, cv::Size(1280, 1024), K, D, rvecs, tvecs,
                                            cv::CALIB_ZERO_TANGENT_DIST | cv::CALIB_FIX_K3);
  const double cv_fx = K.at<double>(0, 0);
  const Intrinsics& t = truth.intrinsics;
  const Intrinsics& k = ours.camera.intrinsics;
  const double cv_fy = K.at<double>(1, 1);
  std::printf(
      "fx, fy: truth %.3f %.3f, ours %.3f %.3f (rms %.4f px), OpenCV planar views %.3f %.3f "
      "(rms %.4f px)\n",
      t.fx, t.fy, k.fx, k.fy, ours.rms_px, cv_fx, cv_fy, cv_rms);
  EXPECT_LT(ours.rms_px, kNoisyRmsPx);
  EXPECT_LT(cv_rms, kNoisyRmsPx);
  EXPECT_NEAR(k.fx, t.fx, kNoisyFocalRel * t.fx);
  EXPECT_NEAR(k.fy, t.fy, kNoisyFocalRel * t.fy);
  EXPECT_NEAR(cv_fx, t.fx, kNoisyFocalRel * t.fx);
  EXPECT_NEAR(cv_fy, t.fy, kNoisyFocalRel * t.fy);
  EXPECT_NEAR(k.fx, cv_fx, kVsOpenCvFocalRel * cv_fx);
  EXPECT_NEAR(k.fy, cv_fy, kVsOpenCvFocalRel * cv_fy);
  EXPECT_NEAR(ours.camera.dist[0], D.at<double>(0), 0.01);
}

}  // namespace
}  // namespace station::calib
