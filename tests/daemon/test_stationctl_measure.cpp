// `stationctl measure`: rendered parts (station-sim) measured from the command line, one pair of
// frames or several profiles, with its JSON, overlays, decisions and error cases.
//
// Scenario: station-sim's default cylinder (the paper rig, D = 101.417 mm, axis along world Y,
// speckle 0.1, default sensor) rendered with seeds 2, 3 and 4: three independent profiles of the
// part, each with its laser-off frames and the renderer's calib.yaml. Limits: a one-pair
// circle-axis diameter within 4 reported sigmas of the truth (and within 0.1 mm), the ellipse
// within 1 mm; three profiles fitted together report an uncertainty at most 0.8 times one
// profile's (1 / sqrt(3) = 0.58 for independent profiles).

#include <cmath>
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

constexpr double kTrueDiameterMm = 101.417;

using CtlResult = test_support::CommandResult;
using test_support::run_command;

const std::string kCtl = std::string(STATION_BINARY_DIR) + "/daemon/stationctl";
const std::string kSim = std::string(STATION_BINARY_DIR) + "/sim/station-sim";

class MeasureCli : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    // A directory of its own per process: CTest runs the tests of this suite in parallel.
    scratch_ = std::make_unique<test_support::TempDir>("stationctl_measure");
    dir_ = scratch_->path().string();
    for (int seed : {2, 3, 4}) {
      const CtlResult r =
          run_command(kSim + " render --scene cylinder --seed " + std::to_string(seed) + " --out " +
                      part(seed) + " >/dev/null");
      ASSERT_EQ(r.status, 0) << r.err;
    }
  }
  static void TearDownTestSuite() { scratch_.reset(); }

  static std::string part(int seed) { return dir_ + "/part" + std::to_string(seed); }
  static std::string on(int seed) {
    return " " + part(seed) + "/left.png " + part(seed) + "/right.png";
  }
  static std::string off(int seed) {
    return " " + part(seed) + "/left_off.png " + part(seed) + "/right_off.png";
  }
  static std::string calib() { return " --calib " + part(2) + "/calib.yaml"; }
  static std::string measure() { return kCtl + " measure" + calib(); }

  static std::unique_ptr<test_support::TempDir> scratch_;
  static std::string dir_;
};
std::unique_ptr<test_support::TempDir> MeasureCli::scratch_;
std::string MeasureCli::dir_;

TEST_F(MeasureCli, OnePairGivesTheDiameterAndTheResultFields) {
  const CtlResult r = run_command(measure() + " --images" + on(2) + " --off" + off(2) +
                                  " --axis 0,1,0 --nominal 101.417 --tolerance 0.2 --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const json j = json::parse(r.out);
  for (const char* key : {"diameter_mm", "uncertainty_mm", "major_axis_mm", "model", "n_points",
                          "n_profiles", "rms_fit_mm", "arc_deg", "decision"}) {
    EXPECT_TRUE(j.contains(key)) << key;
  }
  EXPECT_EQ(j["model"], "circle-axis");
  EXPECT_EQ(j["decision"], "pass");
  EXPECT_EQ(j["n_profiles"], 1);
  EXPECT_GT(j["n_points"].get<int>(), 200);
  EXPECT_GT(j["arc_deg"].get<double>(), 110.0);
  const double d = j["diameter_mm"].get<double>();
  const double u = j["uncertainty_mm"].get<double>();
  std::printf("one pair: D %.4f +- %.4f mm (error %+.4f), %d points\n", d, u, d - kTrueDiameterMm,
              j["n_points"].get<int>());
  EXPECT_GT(u, 0.0);
  EXPECT_LE(std::abs(d - kTrueDiameterMm), 4.0 * u);
  EXPECT_LE(std::abs(d - kTrueDiameterMm), 0.1);
}

TEST_F(MeasureCli, TheEllipseNeedsNoAxis) {
  const CtlResult r =
      run_command(measure() + " --images" + on(2) + " --off" + off(2) + " --model ellipse --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const json j = json::parse(r.out);
  EXPECT_EQ(j["model"], "ellipse");
  EXPECT_LE(std::abs(j["diameter_mm"].get<double>() - kTrueDiameterMm), 1.0);
}

TEST_F(MeasureCli, ADiameterOutOfToleranceFailsWithExit0) {
  const CtlResult r = run_command(measure() + " --images" + on(2) + " --off" + off(2) +
                                  " --axis 0,1,0 --nominal 101.0 --tolerance 0.1");
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("decision     fail-high"));
  EXPECT_THAT(r.out, HasSubstr("tolerance    101.0000 +- 0.1000 mm"));
}

TEST_F(MeasureCli, OverlaysShowTheStripeCentres) {
  const std::string out = dir_ + "/overlay_one";
  const CtlResult r = run_command(measure() + " --images" + on(2) + " --off" + off(2) +
                                  " --axis 0,1,0 --overlay " + out);
  ASSERT_EQ(r.status, 0) << r.err;
  for (const char* f : {"left_overlay.png", "right_overlay.png"}) {
    const cv::Mat overlay = cv::imread(out + "/" + f, cv::IMREAD_UNCHANGED);
    ASSERT_FALSE(overlay.empty()) << f;
    EXPECT_EQ(overlay.cols, 1280);
    EXPECT_EQ(overlay.rows, 1024);
    ASSERT_EQ(overlay.channels(), 3);
    // The centres are drawn in green, the fitted section in red.
    int green = 0, red = 0;
    for (int y = 0; y < overlay.rows; ++y) {
      for (int x = 0; x < overlay.cols; ++x) {
        const cv::Vec3b p = overlay.at<cv::Vec3b>(y, x);
        if (p[1] > 200 && p[0] < 60 && p[2] < 60) ++green;
        if (p[2] > 200 && p[0] < 60 && p[1] < 60) ++red;
      }
    }
    EXPECT_GT(green, 200) << f;
    EXPECT_GT(red, 200) << f;
  }
}

TEST_F(MeasureCli, SeveralProfilesAreFittedTogether) {
  const CtlResult one =
      run_command(measure() + " --images" + on(2) + " --off" + off(2) + " --axis 0,1,0 --json");
  ASSERT_EQ(one.status, 0) << one.err;
  const std::string out = dir_ + "/overlay_three";
  const CtlResult three =
      run_command(measure() + " --images" + on(2) + on(3) + on(4) + " --off" + off(2) + off(3) +
                  off(4) + " --axis 0,1,0 --json --overlay " + out);
  ASSERT_EQ(three.status, 0) << three.err;
  const json j1 = json::parse(one.out);
  const json j3 = json::parse(three.out);
  EXPECT_EQ(j3["n_profiles"], 3);
  EXPECT_GT(j3["n_points"].get<int>(), 2 * j1["n_points"].get<int>());
  const double u1 = j1["uncertainty_mm"].get<double>();
  const double u3 = j3["uncertainty_mm"].get<double>();
  const double d3 = j3["diameter_mm"].get<double>();
  std::printf("three profiles: D %.4f +- %.4f mm (error %+.4f); one profile: +- %.4f mm\n", d3, u3,
              d3 - kTrueDiameterMm, u1);
  EXPECT_LE(u3, 0.8 * u1);
  EXPECT_LE(std::abs(d3 - kTrueDiameterMm), 4.0 * u3);
  for (int i = 1; i <= 3; ++i) {
    for (const char* side : {"left", "right"}) {
      const std::string f = out + "/" + side + "_overlay_" + std::to_string(i) + ".png";
      EXPECT_TRUE(std::filesystem::exists(f)) << f;
    }
  }
  // One laser-off pair serves every profile.
  const CtlResult shared = run_command(measure() + " --images" + on(2) + on(3) + " --off" + off(2) +
                                       " --axis 0,1,0 --json");
  ASSERT_EQ(shared.status, 0) << shared.err;
  EXPECT_EQ(json::parse(shared.out)["n_profiles"], 2);
}

TEST_F(MeasureCli, NoStripeIsAnInvalidResultWithItsReason) {
  // The laser-off frames given as laser-on frames: nothing to measure, exit 3, no number.
  const CtlResult r =
      run_command(measure() + " --images" + off(2) + " --off" + off(2) + " --axis 0,1,0 --json");
  EXPECT_EQ(r.status, 3) << r.err;
  const json j = json::parse(r.out);
  EXPECT_EQ(j["decision"], "invalid");
  EXPECT_TRUE(j["diameter_mm"].is_null());
  EXPECT_THAT(j["reason"].get<std::string>(), HasSubstr("no laser stripe found in either image"));
  EXPECT_THAT(r.err, HasSubstr("no valid measurement"));
}

TEST_F(MeasureCli, AStripeInOneImageOnlyIsInvalid) {
  const CtlResult r = run_command(measure() + " --images " + part(2) + "/left.png " + part(2) +
                                  "/right_off.png --off" + off(2) + " --axis 0,1,0");
  EXPECT_EQ(r.status, 3) << r.err;
  EXPECT_THAT(r.out, HasSubstr("decision     invalid"));
  EXPECT_THAT(r.out, HasSubstr("laser stripe found in the left image only"));
}

// --one-camera: with the calibration's laser plane (here the renderer's true sheet from
// truth.json, with a plane known to 0.005 mm and 0.005 degrees), a pair whose right image shows no
// stripe is measured from the left camera alone, and says so; without the plane it is a usage
// error naming what to do. Limits: within 3 reported standard uncertainties of the true 101.417
// mm, the uncertainty above the stereo one's (0.027 mm). On this rig one camera scatters 0.02 to
// 0.07 mm (docs/measurement.md, "One camera").
TEST_F(MeasureCli, OneCameraThroughTheLaserPlane) {
  calib::CalibrationData data = calib::load_calibration(part(2) + "/calib.yaml");
  std::ifstream truth_file(part(2) + "/truth.json");
  const nlohmann::json truth = nlohmann::json::parse(truth_file);
  const auto xyz = [](const nlohmann::json& v) {
    return Eigen::Vector3d(v[0].get<double>(), v[1].get<double>(), v[2].get<double>());
  };
  calib::LaserPlane sheet;
  sheet.point = xyz(truth["laser_plane"]["point"]);
  sheet.normal = xyz(truth["laser_plane"]["normal"]).normalized();
  if (sheet.normal.maxCoeff() < -sheet.normal.minCoeff()) sheet.normal = -sheet.normal;
  sheet.sigma_offset_mm = 0.005;
  sheet.sigma_tilt_deg = Eigen::Vector2d(0.005, 0.005);
  sheet.points = 500;
  sheet.source = "target images";
  data.laser_plane = sheet;
  const std::string with_plane = dir_ + "/calib_with_plane.yaml";
  calib::save_calibration(with_plane, data);

  const std::string left_only =
      " --images " + part(2) + "/left.png " + part(2) + "/right_off.png --off" + off(2);
  const std::string right_only =
      " --images " + part(2) + "/left_off.png " + part(2) + "/right.png --off" + off(2);
  for (const std::string* images : {&left_only, &right_only}) {
    const char* seen = images == &left_only ? "left" : "right";
    SCOPED_TRACE(seen);
    const CtlResult r = run_command(kCtl + " measure --calib " + with_plane + *images +
                                    " --axis 0,1,0 --one-camera --json");
    ASSERT_EQ(r.status, 0) << r.err << r.out;
    const nlohmann::json j = nlohmann::json::parse(r.out);
    EXPECT_EQ(j.at("cameras_used"), 1);
    const double d = j.at("diameter_mm").get<double>();
    const double u = j.at("uncertainty_mm").get<double>();
    std::printf("%s camera only, through the true laser plane: D %.4f mm (error %+.4f) +- %.4f\n",
                seen, d, d - 101.417, u);
    EXPECT_LE(std::abs(d - 101.417), 3.0 * u);
    EXPECT_GT(u, 0.027);
  }
  const CtlResult text = run_command(kCtl + " measure --calib " + with_plane + left_only +
                                     " --axis 0,1,0 --one-camera");
  EXPECT_THAT(text.out, HasSubstr("cameras      1 (degraded"));
  // Both cameras: stereo, the plane unused.
  const CtlResult both = run_command(kCtl + " measure --calib " + with_plane + " --images" + on(2) +
                                     " --off" + off(2) + " --axis 0,1,0 --one-camera --json");
  ASSERT_EQ(both.status, 0) << both.err;
  EXPECT_EQ(nlohmann::json::parse(both.out).at("cameras_used"), 2);
  // Without the plane in the file.
  const CtlResult no_plane = run_command(measure() + left_only + " --axis 0,1,0 --one-camera");
  EXPECT_EQ(no_plane.status, 2);
  EXPECT_THAT(no_plane.err, HasSubstr("--one-camera needs the laser plane"));
  EXPECT_THAT(no_plane.err, HasSubstr("--laser"));
}

TEST_F(MeasureCli, AFailedProfileIsNamed) {
  const CtlResult r = run_command(measure() + " --images" + on(2) + off(3) + on(4) + " --off" +
                                  off(2) + " --axis 0,1,0 --json");
  EXPECT_EQ(r.status, 3) << r.err;
  const json j = json::parse(r.out);
  EXPECT_EQ(j["decision"], "invalid");
  EXPECT_THAT(j["reason"].get<std::string>(), HasSubstr("profile 2 of 3: no laser stripe"));
}

TEST_F(MeasureCli, BadOptionsAndFilesAreExit2NamingTheProblem) {
  const std::string missing = dir_ + "/no_such.png";
  const std::string text = dir_ + "/not_an_image.png";
  {
    std::ofstream f(text);
    f << "not a PNG\n";
  }
  const std::string small = dir_ + "/small.png";
  cv::imwrite(small, cv::Mat(100, 100, CV_8UC1, cv::Scalar(0)));
  // The calibration's size, but 16-bit where the other images are 8-bit.
  const std::string deep = dir_ + "/deep.png";
  cv::imwrite(deep, cv::Mat(1024, 1280, CV_16UC1, cv::Scalar(0)));
  struct Case {
    std::string args, message;
  };
  const Case cases[] = {
      {" --images" + on(2) + " " + part(3) + "/left.png --axis 0,1,0",
       "--images takes pairs of files, left then right: 3 given"},
      {" --images" + on(2) + on(3) + " --off" + off(2) + off(3) + off(4) + " --axis 0,1,0",
       "--off takes the left and the right laser-off image, once for all the --images pairs or "
       "once per pair: 6 files for 2 pairs"},
      {" --images" + on(2) + on(3) + " --model ellipse",
       "--model ellipse fits one section: give one --images pair"},
      {" --images" + on(2), "--model circle-axis needs the cylinder's axis direction"},
      {" --images" + on(2) + " --axis 0,0", "--axis '0,0' is not a direction"},
      {" --images" + on(2) + " --axis 0,1,0 --nominal 101",
       "give --nominal MM and --tolerance MM together"},
      {" --images " + missing + " " + part(2) + "/right.png --axis 0,1,0",
       "left image '" + missing + "' does not exist"},
      {" --images " + part(2) + "/left.png " + text + " --axis 0,1,0",
       "right image '" + text + "' is not a PNG or PNM image"},
      // The size is checked against the calibration's, from the header.
      {" --images " + part(2) + "/left.png " + small + " --axis 0,1,0",
       "right image '" + small +
           "' is 100 x 100 pixels (from its PNG header), but the calibration's images are 1280 x "
           "1024"},
      {" --images" + on(2) + " --off " + part(2) + "/left_off.png " + small + " --axis 0,1,0",
       "right laser-off image '" + small + "' is 100 x 100 pixels"},
      {" --images " + part(2) + "/left.png " + deep + " --axis 0,1,0",
       "(1280 x 1024, 8-bit) and '" + deep +
           "' (1280 x 1024, 16-bit) differ in size or pixel type"},
      {" --images" + on(2) + " --off " + part(2) + "/left_off.png " + deep + " --axis 0,1,0",
       "must have the size and pixel type of the laser-on images"},
      {" --images" + on(2) + " --model sphere", "sphere"},
  };
  for (const Case& c : cases) {
    const CtlResult r = run_command(measure() + c.args);
    EXPECT_EQ(r.status, 2) << c.args << "\n" << r.err;
    EXPECT_THAT(r.err, HasSubstr(c.message)) << c.args;
    EXPECT_TRUE(r.out.empty()) << c.args << ": " << r.out;
  }
  // A calibration file that does not exist.
  const CtlResult r = run_command(kCtl + " measure --calib " + dir_ + "/none.yaml --images" +
                                  on(2) + " --axis 0,1,0");
  EXPECT_EQ(r.status, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("none.yaml"));
}

}  // namespace
}  // namespace station
