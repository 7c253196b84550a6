// stationctl calibrate --points and triangulate with a left-handed world frame, run as a program.
//
// Scenario: the paper's rig and two-plane target (120 points), 1280 x 1024, paper distortion.
// The user's CSV labels the target's v axis the other way (Y negated): a frame that is
// left-handed with respect to the image axes. The pixels are the true rig's.
#include <cmath>
#include <cstdio>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <Eigen/Dense>
#include <nlohmann/json.hpp>

#include "calib/calib_file.h"
#include "calib/camera.h"
#include "calib/paper_rig.h"
#include "calib/stereo.h"
#include "calib/target.h"
#include "tests/support/command_json.h"
#include "tests/support/correspondence_text.h"
#include "tests/support/files.h"
#include "tests/support/run_command.h"

namespace station::daemon {
namespace {

using nlohmann::json;
using ::testing::HasSubstr;
using ::testing::Not;

// Limits, stated up front, against the true rig.
constexpr double kFocalRelTolerance = 1e-4;  // fx, fy within 0.01 % of the truth, noise-free
constexpr double kNoiseFreeRmsPx = 1e-6;     // reprojection RMS, noise-free
constexpr double kCentreMm = 0.01;           // camera centres, in the user's frame, noise-free
constexpr double kRotationDet = 1e-12;       // |det R - 1| of every rotation in the saved file
constexpr double kEndToEndMm = 1e-3;         // calibrate, save, load, triangulate, noise-free
constexpr double kNoisePx = 0.05;            // per-coordinate Gaussian noise, the noisy case
constexpr double kNoisyFocalRel = 5e-3;      // fx within 0.5 % for that noise
constexpr double kNoisyLooMm = 0.1;          // leave-one-out 3D RMS for that noise

const std::string kBinary = STATION_BINARY_DIR "/daemon/stationctl";
constexpr int kExitUsage = 2;

using test_support::number;

// The user's frame: the target's v axis (Y) the other way.
Eigen::Vector3d flip_v(const Eigen::Vector3d& X) { return {X.x(), -X.y(), X.z()}; }

class WorldFrameCtl : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { dir_ = std::make_unique<test_support::TempDir>("ctl_frame"); }
  static void TearDownTestSuite() { dir_.reset(); }

  static std::string path(const std::string& name) { return dir_->file(name); }

  static test_support::CommandResult stationctl(const std::string& args) {
    return test_support::run_command(test_support::shell_quote(kBinary) + " " + args);
  }

  static json parse_json(const test_support::CommandResult& r) {
    return test_support::stdout_json(r.out, r.err);
  }

  static std::string write(const std::string& name, const std::string& text) {
    test_support::write_text(path(name), text);
    return path(name);
  }

  // X,Y,Z as the user labels them (`labelled`), pixels of the true points through the true
  // cameras, with seeded Gaussian noise of sigma_px.
  static std::string write_points(const std::string& name,
                                  const std::vector<const calib::Camera*>& cameras,
                                  const calib::Point3List& truth, const calib::Point3List& labelled,
                                  double sigma_px = 0.0, unsigned seed = 1) {
    return write(name, test_support::correspondence_csv(cameras, truth, labelled, sigma_px, seed));
  }

  // uL,vL,uR,vR of the true points.
  static std::string write_pairs(const std::string& name, const calib::StereoRig& rig,
                                 const calib::Point3List& truth) {
    std::ostringstream s;
    for (const auto& X : truth) {
      const Eigen::Vector2d l = *rig.left.project(X);
      const Eigen::Vector2d r = *rig.right.project(X);
      s << number(l.x()) << "," << number(l.y()) << "," << number(r.x()) << "," << number(r.y())
        << "\n";
    }
    return write(name, s.str());
  }

  static calib::Point3List truth() { return calib::paper_target().points(); }
  static calib::Point3List user() {
    calib::Point3List out;
    for (const auto& X : truth()) out.push_back(flip_v(X));
    return out;
  }

  static std::unique_ptr<test_support::TempDir> dir_;
};

std::unique_ptr<test_support::TempDir> WorldFrameCtl::dir_;

TEST_F(WorldFrameCtl, LeftHandedStereoCalibratesAndTriangulatesInTheUsersFrame) {
  const calib::StereoRig rig = calib::paper_rig();
  const std::string csv = write_points("left_handed.csv", {&rig.left, &rig.right}, truth(), user());
  const std::string yaml = path("left_handed.yaml");
  const auto r = stationctl("calibrate --points '" + csv +
                            "' --model paper --image-size 1280x1024 --out '" + yaml + "' --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const json j = parse_json(r);
  EXPECT_EQ(j["world_frame"], "left-handed");
  EXPECT_EQ(j["world_mirror_axis"], "z");
  ASSERT_EQ(j["cameras"].size(), 2u);
  for (size_t c = 0; c < 2; ++c) {
    const json& cam = j["cameras"][c];
    const calib::Camera& t = c == 0 ? rig.left : rig.right;
    EXPECT_LT(cam["rms_px"].get<double>(), kNoiseFreeRmsPx);
    EXPECT_NEAR(cam["fx"].get<double>(), t.intrinsics.fx, kFocalRelTolerance * t.intrinsics.fx);
    EXPECT_NEAR(cam["fy"].get<double>(), t.intrinsics.fy, kFocalRelTolerance * t.intrinsics.fy);
    // The centre is a point: reported in the user's frame.
    const Eigen::Vector3d centre = flip_v(t.pose.center());
    for (int i = 0; i < 3; ++i) EXPECT_NEAR(cam["center"][i].get<double>(), centre[i], kCentreMm);
  }
  EXPECT_NEAR(j["stereo"]["baseline_mm"].get<double>(),
              calib::rig_geometry(rig.left, rig.right).baseline_mm, 1e-6);

  // The file says left-handed, and its rotations are rotations.
  const std::string text = test_support::read_text(yaml);
  EXPECT_THAT(text, HasSubstr("world_frame: left-handed\n"));
  EXPECT_THAT(text, HasSubstr("world_mirror_axis: z\n"));
  const calib::CalibrationData data = calib::load_calibration(yaml);
  EXPECT_TRUE(data.world_frame.left_handed());
  for (const auto& rec : data.cameras) {
    EXPECT_NEAR(rec.camera.pose.R.determinant(), 1.0, kRotationDet) << rec.camera.name;
  }
  ASSERT_TRUE(data.rig.has_value());
  EXPECT_NEAR(data.rig->R.determinant(), 1.0, kRotationDet);

  // The same pixels triangulate back to the user's own coordinates.
  const std::string pairs = write_pairs("left_handed_pairs.csv", rig, truth());
  const auto t = stationctl("triangulate --calib '" + yaml + "' --points '" + pairs + "' --json");
  ASSERT_EQ(t.status, 0) << t.err;
  const json tj = parse_json(t);
  EXPECT_EQ(tj["world_frame"], "left-handed");
  const calib::Point3List u = user();
  ASSERT_EQ(tj["points"].size(), u.size());
  double worst = 0.0;
  for (size_t i = 0; i < u.size(); ++i) {
    const json& p = tj["points"][i];
    ASSERT_EQ(p["valid"], true) << i;
    const Eigen::Vector3d X(p["X"].get<double>(), p["Y"].get<double>(), p["Z"].get<double>());
    worst = std::max(worst, (X - u[i]).norm());
  }
  EXPECT_LT(worst, kEndToEndMm);

  // The text forms say so too.
  const auto text_report =
      stationctl("calibrate --points '" + csv + "' --model paper --image-size 1280x1024");
  ASSERT_EQ(text_report.status, 0) << text_report.err;
  EXPECT_THAT(text_report.out, HasSubstr("world_frame  left-handed"));
  const auto text_points =
      stationctl("triangulate --calib '" + yaml + "' --points '" + pairs + "'");
  ASSERT_EQ(text_points.status, 0) << text_points.err;
  EXPECT_THAT(text_points.out, HasSubstr("world_frame left-handed"));
}

TEST_F(WorldFrameCtl, LeftHandedNoisyMonoAndLeaveOneOut) {
  const calib::StereoRig rig = calib::paper_rig();
  const std::string mono =
      write_points("left_handed_mono.csv", {&rig.left}, truth(), user(), kNoisePx, 5);
  const auto m = stationctl("calibrate --points '" + mono + "' --model paper --json");
  ASSERT_EQ(m.status, 0) << m.err;
  const json mj = parse_json(m);
  EXPECT_EQ(mj["world_frame"], "left-handed");
  EXPECT_NEAR(mj["cameras"][0]["fx"].get<double>(), rig.left.intrinsics.fx,
              kNoisyFocalRel * rig.left.intrinsics.fx);

  const std::string stereo =
      write_points("left_handed_noisy.csv", {&rig.left, &rig.right}, truth(), user(), kNoisePx, 6);
  const auto s = stationctl("calibrate --points '" + stereo + "' --model paper --loo --json");
  ASSERT_EQ(s.status, 0) << s.err;
  const json sj = parse_json(s);
  EXPECT_EQ(sj["world_frame"], "left-handed");
  ASSERT_TRUE(sj.contains("leave_one_out"));
  EXPECT_EQ(sj["leave_one_out"]["failed"], 0);
  EXPECT_LT(sj["leave_one_out"]["rms_mm"].get<double>(), kNoisyLooMm);
}

TEST_F(WorldFrameCtl, RightHandedDataStillSaysRightHanded) {
  const calib::StereoRig rig = calib::paper_rig();
  const std::string csv =
      write_points("right_handed.csv", {&rig.left, &rig.right}, truth(), truth());
  const std::string yaml = path("right_handed.yaml");
  const auto r = stationctl("calibrate --points '" + csv +
                            "' --model paper --image-size 1280x1024 --out '" + yaml + "' --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const json j = parse_json(r);
  EXPECT_EQ(j["world_frame"], "right-handed");
  EXPECT_TRUE(j["world_mirror_axis"].is_null());
  EXPECT_NEAR(j["cameras"][0]["fx"].get<double>(), rig.left.intrinsics.fx,
              kFocalRelTolerance * rig.left.intrinsics.fx);
  const std::string text = test_support::read_text(yaml);
  EXPECT_THAT(text, HasSubstr("world_frame: right-handed\n"));
  EXPECT_THAT(text, Not(HasSubstr("world_mirror_axis")));
  EXPECT_FALSE(calib::load_calibration(yaml).world_frame.left_handed());
  const std::string pairs = write_pairs("right_handed_pairs.csv", rig, truth());
  const auto t = stationctl("triangulate --calib '" + yaml + "' --points '" + pairs + "' --json");
  ASSERT_EQ(t.status, 0) << t.err;
  const json tj = parse_json(t);
  EXPECT_EQ(tj["world_frame"], "right-handed");
  const calib::Point3List w = truth();
  for (size_t i = 0; i < w.size(); ++i) {
    EXPECT_NEAR(tj["points"][i]["Y"].get<double>(), w[i].y(), kEndToEndMm) << i;
  }
}

TEST_F(WorldFrameCtl, DataNoMirrorExplainsIsRefusedNamingTheFile) {
  const calib::StereoRig rig = calib::paper_rig();
  // One camera right-handed, the other left-handed: the right camera's u mirrored.
  std::ostringstream s;
  s << "X,Y,Z,uL,vL,uR,vR\n";
  for (const auto& X : truth()) {
    const Eigen::Vector2d l = *rig.left.project(X);
    const Eigen::Vector2d r = *rig.right.project(X);
    s << number(X.x()) << "," << number(X.y()) << "," << number(X.z()) << "," << number(l.x())
      << "," << number(l.y()) << "," << number(1280.0 - r.x()) << "," << number(r.y()) << "\n";
  }
  const std::string disagree = write("disagree.csv", s.str());
  const auto d = stationctl("calibrate --points '" + disagree + "' --model paper");
  EXPECT_EQ(d.status, kExitUsage) << d.err;
  EXPECT_THAT(d.err, HasSubstr("stationctl: " + disagree + ": "));
  EXPECT_THAT(d.err, HasSubstr("right-handed"));
  EXPECT_THAT(d.err, HasSubstr("left-handed"));
  EXPECT_THAT(d.err, HasSubstr("check that"));
  EXPECT_EQ(d.out, "");

  // Points mixed up: the floor's rows labelled the user's way, the wall's the true way. Neither
  // the frame nor its mirror puts every point in front: the error names a point and its line.
  calib::Point3List mixed = truth();
  const calib::Point3List u = user();
  for (size_t i = 0; i < mixed.size() / 2; ++i) mixed[i] = u[i];
  for (const bool pair : {false, true}) {
    std::vector<const calib::Camera*> cams = {&rig.left};
    if (pair) cams.push_back(&rig.right);
    const std::string csv =
        write_points(pair ? "mixed_pair.csv" : "mixed_mono.csv", cams, truth(), mixed);
    const auto r = stationctl("calibrate --points '" + csv + "' --model paper --json");
    EXPECT_EQ(r.status, kExitUsage) << r.err;
    EXPECT_THAT(r.err, HasSubstr("stationctl: " + csv + ": "));
    EXPECT_THAT(r.err, HasSubstr("point "));
    EXPECT_THAT(r.err, HasSubstr("(line "));
    EXPECT_THAT(r.err, HasSubstr("check"));
    EXPECT_EQ(r.out, "");
  }
}

}  // namespace
}  // namespace station::daemon
