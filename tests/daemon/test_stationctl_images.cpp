// `stationctl calibrate --images L R --target T`: the whole path from two rendered images of the
// paper's target to a calibration file, with its report overlays and its error cases.

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "calib/calib_file.h"
#include "tests/support/run_command.h"

namespace station {
namespace {

using ::testing::HasSubstr;
using json = nlohmann::json;

// Limits (docs/calibration.md, "How good is good"): rms_px at most 0.1, fx and fy within 0.1% of
// the truth, the principal point within 1 px (renders at the default sensor noise of station-sim).
constexpr double kMaxRmsPx = 0.1;
constexpr double kFocalRel = 0.001;
constexpr double kPrincipalPx = 1.0;

using CtlResult = test_support::CommandResult;
using test_support::run_command;

const std::string kCtl = std::string(STATION_BINARY_DIR) + "/daemon/stationctl";
const std::string kSim = std::string(STATION_BINARY_DIR) + "/sim/station-sim";

class CalibrateImages : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    // A directory of its own per process: CTest runs the tests of this suite in parallel.
    scratch_ = std::make_unique<test_support::TempDir>("stationctl_images");
    dir_ = scratch_->path().string();
    for (const char* variant : {"dots", "corners"}) {
      const CtlResult r = run_command(kSim + " render --scene target --variant " + variant +
                                      " --seed 3 --out " + dir_ + "/" + variant + " >/dev/null");
      ASSERT_EQ(r.status, 0) << r.err;
    }
  }
  static void TearDownTestSuite() { scratch_.reset(); }
  static std::unique_ptr<test_support::TempDir> scratch_;
  static std::string dir_;
};
std::unique_ptr<test_support::TempDir> CalibrateImages::scratch_;
std::string CalibrateImages::dir_;

void expect_close_to_truth(const std::string& scene_dir, const json& out) {
  const calib::CalibrationData truth = calib::load_calibration(scene_dir + "/calib.yaml");
  ASSERT_EQ(out["cameras"].size(), 2u);
  for (const auto& cam : out["cameras"]) {
    const calib::CameraRecord* t = truth.find(cam["name"].get<std::string>());
    ASSERT_NE(t, nullptr);
    const auto& k = t->camera.intrinsics;
    EXPECT_LE(cam["rms_px"].get<double>(), kMaxRmsPx);
    EXPECT_NEAR(cam["fx"].get<double>(), k.fx, kFocalRel * k.fx);
    EXPECT_NEAR(cam["fy"].get<double>(), k.fy, kFocalRel * k.fy);
    EXPECT_NEAR(cam["cx"].get<double>(), k.cx, kPrincipalPx);
    EXPECT_NEAR(cam["cy"].get<double>(), k.cy, kPrincipalPx);
    EXPECT_EQ(cam["n_points"], 120);
    EXPECT_EQ(cam["image_size"], json::array({1280, 1024}));
  }
}

TEST_F(CalibrateImages, DotsGiveTheTrueRigWithOverlaysAndAFile) {
  const std::string s = dir_ + "/dots";
  const CtlResult r = run_command(
      kCtl + " calibrate --images " + s + "/left.png " + s + "/right.png --target " + s +
      "/target.yaml --model paper --json --report " + s + "/report --out " + s + "/out.yaml");
  ASSERT_EQ(r.status, 0) << r.err;
  const json out = json::parse(r.out);
  expect_close_to_truth(s, out);
  EXPECT_EQ(out["target_id"], "paper-two-plane-dots");
  for (const char* f : {"left_overlay.png", "right_overlay.png"}) {
    const cv::Mat overlay = cv::imread(s + "/report/" + f, cv::IMREAD_UNCHANGED);
    ASSERT_FALSE(overlay.empty()) << f;
    EXPECT_EQ(overlay.cols, 1280);
    EXPECT_EQ(overlay.channels(), 3);
  }
  const calib::CalibrationData saved = calib::load_calibration(s + "/out.yaml");
  EXPECT_EQ(saved.cameras.size(), 2u);
  EXPECT_NEAR(saved.rig->baseline_mm, out["stereo"]["baseline_mm"].get<double>(), 1e-9);
}

TEST_F(CalibrateImages, CornersGiveTheTrueRig) {
  const std::string s = dir_ + "/corners";
  const CtlResult r = run_command(kCtl + " calibrate --images " + s + "/left.png " + s +
                                  "/right.png --target " + s + "/target.yaml --model paper --json");
  ASSERT_EQ(r.status, 0) << r.err;
  expect_close_to_truth(s, json::parse(r.out));
}

TEST_F(CalibrateImages, AnImageWithNoTargetIsExit2WithAnOverlay) {
  const std::string s = dir_ + "/dots";
  const std::string blank = dir_ + "/blank.png";
  cv::imwrite(blank, cv::Mat(1024, 1280, CV_8U, cv::Scalar(12)));
  const std::string report = dir_ + "/blank_report";
  const CtlResult r = run_command(kCtl + " calibrate --images " + blank + " " + s +
                                  "/right.png --target " + s + "/target.yaml --report " + report);
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("left image"));
  EXPECT_THAT(r.err, HasSubstr("left_detection.png"));
  EXPECT_TRUE(std::filesystem::exists(report + "/left_detection.png"));
  EXPECT_TRUE(r.out.empty());
}

TEST_F(CalibrateImages, ACroppedTargetBelow80PercentIsExit2) {
  const std::string s = dir_ + "/dots";
  cv::Mat img = cv::imread(s + "/right.png", cv::IMREAD_UNCHANGED);
  ASSERT_FALSE(img.empty());
  img(cv::Rect(0, 0, 560, img.rows)).setTo(cv::Scalar(12));  // blank the left part of the target
  const std::string cropped = dir_ + "/cropped.png";
  cv::imwrite(cropped, img);
  const CtlResult r = run_command(kCtl + " calibrate --images " + s + "/left.png " + cropped +
                                  " --target " + s + "/target.yaml");
  EXPECT_EQ(r.status, 2) << r.out;
  EXPECT_THAT(r.err, HasSubstr("right image"));
}

TEST_F(CalibrateImages, UnreadableImageAndBadTargetFileAreExit2) {
  const std::string s = dir_ + "/dots";
  const std::string junk = dir_ + "/junk.png";
  std::ofstream(junk) << "not a png";
  CtlResult r = run_command(kCtl + " calibrate --images " + junk + " " + s +
                            "/right.png --target " + s + "/target.yaml");
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr(junk));
  r = run_command(kCtl + " calibrate --images " + s + "/missing.png " + s + "/right.png --target " +
                  s + "/target.yaml");
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("missing.png"));

  // A target file whose pitch is not a number.
  std::ifstream in(s + "/target.yaml");
  std::string text((std::istreambuf_iterator<char>(in)), {});
  const size_t at = text.find("pitch_mm:");
  ASSERT_NE(at, std::string::npos);
  const size_t eol = text.find('\n', at);
  text.replace(at, eol - at, "pitch_mm: twenty");
  const std::string bad = dir_ + "/bad_target.yaml";
  std::ofstream(bad) << text;
  r = run_command(kCtl + " calibrate --images " + s + "/left.png " + s + "/right.png --target " +
                  bad);
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("bad_target.yaml"));
  EXPECT_THAT(r.err, HasSubstr("pitch_mm"));
}

TEST_F(CalibrateImages, OptionMisuseIsExit2) {
  const std::string s = dir_ + "/dots";
  CtlResult r = run_command(kCtl + " calibrate --images " + s + "/left.png " + s + "/right.png");
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("--target"));
  // --target without images is not a request to the daemon (the online form).
  r = run_command(kCtl + " calibrate --target " + s + "/target.yaml");
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("--images"));
  EXPECT_THAT(r.err, HasSubstr("--target"));
  r = run_command(kCtl + " calibrate --images " + s + "/left.png");
  EXPECT_EQ(r.status, 2);
}

}  // namespace
}  // namespace station
