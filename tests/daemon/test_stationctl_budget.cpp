// `stationctl calibrate --images` writes each camera's covariance, and `stationctl measure` with
// that file prints and reports the uncertainty budget with both cameras' shares; with the
// simulator's own calibration file (no covariance) the budget says the shares are missing.
//
// Scenario: station-sim's dots target (seed 3) and default cylinder (seed 5), the paper rig;
// calibrated with --model paper, measured circle-axis with the axis along Y. Limits: the cameras'
// shares between 0.5 and 10 um (the Monte Carlo in tests/measure/test_calibration_share.cpp has
// them near 2.5 um each, and its coverage check is the accuracy test); the components in
// quadrature within 1e-6 mm of uncertainty_mm (printed and JSON rounding) and the expanded
// uncertainty twice it.
#include <cmath>
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "calib/calib_file.h"
#include "tests/support/run_command.h"

namespace station {
namespace {

using ::testing::HasSubstr;
using json = nlohmann::json;
using test_support::CommandResult;
using test_support::run_command;

constexpr double kMinShareMm = 0.0005;
constexpr double kMaxShareMm = 0.010;

const std::string kCtl = std::string(STATION_BINARY_DIR) + "/daemon/stationctl";
const std::string kSim = std::string(STATION_BINARY_DIR) + "/sim/station-sim";

TEST(StationctlBudget, CalibrateWritesTheCovarianceAndMeasureReportsTheBudget) {
  test_support::TempDir scratch("stationctl_budget");
  const std::string d = scratch.path().string();
  for (const std::string& cmd :
       {kSim + " render --scene target --seed 3 --out " + d + "/t >/dev/null",
        kSim + " render --scene cylinder --seed 5 --out " + d + "/c >/dev/null",
        kCtl + " calibrate --images " + d + "/t/left.png " + d + "/t/right.png --target " + d +
            "/t/target.yaml --model paper --out " + d + "/calib.yaml >/dev/null"}) {
    const CommandResult r = run_command(cmd);
    ASSERT_EQ(r.status, 0) << cmd << "\n" << r.err;
  }
  const calib::CalibrationData data = calib::load_calibration(d + "/calib.yaml");
  for (const char* name : {"left", "right"}) {
    ASSERT_NE(data.find(name), nullptr);
    ASSERT_TRUE(data.find(name)->covariance.has_value()) << name;
    EXPECT_GT((*data.find(name)->covariance)(calib::kCovFx, calib::kCovFx), 0.0) << name;
  }
  const std::string frames = " --images " + d + "/c/left.png " + d + "/c/right.png --off " + d +
                             "/c/left_off.png " + d + "/c/right_off.png --axis 0,1,0";
  const CommandResult text = run_command(kCtl + " measure --calib " + d + "/calib.yaml" + frames);
  ASSERT_EQ(text.status, 0) << text.err;
  EXPECT_THAT(text.out, HasSubstr("expanded     +- "));
  EXPECT_THAT(text.out, HasSubstr("(k = 2)"));
  EXPECT_THAT(text.out, HasSubstr("budget       stripe noise  "));
  EXPECT_THAT(text.out, HasSubstr("budget       left camera   "));
  EXPECT_THAT(text.out, HasSubstr("budget       right camera  "));

  const CommandResult r =
      run_command(kCtl + " measure --calib " + d + "/calib.yaml" + frames + " --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const json j = json::parse(r.out);
  const json& b = j.at("uncertainty_budget");
  ASSERT_EQ(b.size(), 3u) << b.dump();
  double sum = 0.0;
  for (const auto& [name, mm] : b.items()) sum += mm.get<double>() * mm.get<double>();
  for (const char* name : {"left camera", "right camera"}) {
    EXPECT_GE(b.at(name).get<double>(), kMinShareMm) << name;
    EXPECT_LE(b.at(name).get<double>(), kMaxShareMm) << name;
  }
  const double u = j.at("uncertainty_mm").get<double>();
  EXPECT_NEAR(std::sqrt(sum), u, 1e-6);
  EXPECT_EQ(j.at("coverage_factor").get<double>(), 2.0);
  EXPECT_NEAR(j.at("expanded_uncertainty_mm").get<double>(), 2.0 * u, 1e-6);
  EXPECT_EQ(j.at("uncertainty_note").get<std::string>(), "");

  // station-sim's calibration file is the truth, without a covariance: no cameras' shares.
  const CommandResult plain =
      run_command(kCtl + " measure --calib " + d + "/c/calib.yaml" + frames + " --json");
  ASSERT_EQ(plain.status, 0) << plain.err;
  const json p = json::parse(plain.out);
  EXPECT_EQ(p.at("uncertainty_budget").size(), 1u);
  EXPECT_THAT(p.at("uncertainty_note").get<std::string>(),
              HasSubstr("left camera and right camera: not in the calibration file"));
}

}  // namespace
}  // namespace station
