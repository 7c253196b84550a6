// One scene captured in Mono8, Mono12 and Mono16 through the sim backend and station-capture, and
// measured by `stationctl measure`: the three diameters agree, in about the same time.
//
// Scenario: station-capture's sim cameras (the paper rig, station-sim's default cylinder, D =
// 101.417 mm, speckle 0.1, seed 1) in each pixel format: a Mono12 frame is 0..4095 in a 16-bit PNG,
// a Mono16 frame uses the whole 16 bits. The stripe stage scales its thresholds by the frame's bit
// depth, found from the brightest pixel. Limits: every depth within 4 reported sigmas of the truth
// and of the Mono8 diameter (the captures differ only by quantisation and their own read noise),
// and no measurement over 60 s (a normal one takes about 0.3 s; before the scaling a Mono16 capture
// ran for minutes).

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/support/run_command.h"

namespace station {
namespace {

using json = nlohmann::json;
using test_support::CommandResult;
using test_support::run_command;

constexpr double kTrueDiameterMm = 101.417;
const std::string kBin = STATION_BINARY_DIR;

class BitDepth : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    scratch_ = std::make_unique<test_support::TempDir>("stationctl_bit_depth");
    dir_ = scratch_->path().string();
    const CommandResult r = run_command(kBin + "/sim/station-sim render --scene cylinder --out " +
                                        dir_ + "/render >/dev/null");
    ASSERT_EQ(r.status, 0) << r.err;
  }
  static void TearDownTestSuite() { scratch_.reset(); }

  // Captures one cycle in `format` and measures it; returns the JSON result. Two software
  // triggers back to back are stamped apart by however long a loaded host takes between them,
  // more than station-capture's default 10 ms on two busy cores (18.5 ms seen): the skew is not
  // what this test is about, so it allows 1 s, which no load reaches (frame ids and the stale
  // check still pair the frames; tests/drivers/test_stereo_capture.cpp tests the skew check).
  static json capture_and_measure(const std::string& format, double* seconds) {
    const std::string out = dir_ + "/" + format;
    const CommandResult c =
        run_command(kBin +
                    "/drivers/station-capture --backend sim --left left --right right --laser sim "
                    "--cycles 1 --option scene=cylinder --max-skew-us 1000000 --pixel-format " +
                    format + " --out " + out + " >/dev/null");
    EXPECT_EQ(c.status, 0) << c.err;
    const auto start = std::chrono::steady_clock::now();
    const CommandResult m = run_command(kBin + "/daemon/stationctl measure --calib " + dir_ +
                                        "/render/calib.yaml --images " + out + "/left_lit.png " +
                                        out + "/right_lit.png --off " + out + "/left_dark.png " +
                                        out + "/right_dark.png --axis 0,1,0 --json");
    *seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    EXPECT_EQ(m.status, 0) << m.err;
    try {
      return json::parse(m.out);
    } catch (const std::exception& e) {
      ADD_FAILURE() << format << ": no JSON from stationctl measure: " << m.out << m.err;
      return json::object();
    }
  }

  static std::unique_ptr<test_support::TempDir> scratch_;
  static std::string dir_;
};
std::unique_ptr<test_support::TempDir> BitDepth::scratch_;
std::string BitDepth::dir_;

TEST_F(BitDepth, Mono8Mono12AndMono16GiveTheSameDiameter) {
  std::map<std::string, json> results;
  for (const std::string format : {"Mono8", "Mono12", "Mono16"}) {
    double seconds = 0;
    const json j = capture_and_measure(format, &seconds);
    ASSERT_TRUE(j.contains("decision")) << format;
    ASSERT_NE(j["decision"], "invalid") << format << ": " << j.value("reason", "");
    const double d = j["diameter_mm"].get<double>();
    const double u = j["uncertainty_mm"].get<double>();
    std::printf("%-6s D %.4f +- %.4f mm (error %+.4f), %d points, RMS %.4f mm, %.2f s\n",
                format.c_str(), d, u, d - kTrueDiameterMm, j["n_points"].get<int>(),
                j["rms_fit_mm"].get<double>(), seconds);
    EXPECT_GT(u, 0.0) << format;
    EXPECT_LE(std::abs(d - kTrueDiameterMm), 4.0 * u) << format;
    EXPECT_LT(seconds, 60.0) << format;
    results[format] = j;
  }
  const double d8 = results["Mono8"]["diameter_mm"].get<double>();
  const int n8 = results["Mono8"]["n_points"].get<int>();
  for (const char* format : {"Mono12", "Mono16"}) {
    const json& j = results[format];
    const double u = std::hypot(j["uncertainty_mm"].get<double>(),
                                results["Mono8"]["uncertainty_mm"].get<double>());
    EXPECT_LE(std::abs(j["diameter_mm"].get<double>() - d8), 4.0 * u) << format;
    // The same stripe is found: the point counts within 10 % of Mono8's.
    EXPECT_NEAR(j["n_points"].get<int>(), n8, 0.1 * n8) << format;
  }
}

}  // namespace
}  // namespace station
