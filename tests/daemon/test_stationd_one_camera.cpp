// stationd with one camera blind (the sim's blind fault: its view of the stripe blocked): with
// measure.one_camera and a calibration that holds the laser plane, the other camera measures
// through the plane; the result is valid, flagged degraded (PLC status bit 8, cameras_used 1 in
// the store and the history) and within its larger uncertainty of the true diameter. Without the
// plane, or with measure.one_camera off, the same frames give an invalid result and say why.
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "calib/calib_file.h"
#include "tests/daemon/stationd_harness.h"

namespace station::daemon {
namespace {

using namespace harness;
using ::testing::HasSubstr;

constexpr double kTrueDiameterMm = 101.417;  // sim.diameter_mm
constexpr double kSigmas = 4.0;              // within 4 reported uncertainties of the truth
constexpr std::uint16_t kDecisionInvalid = 4;

Eigen::Vector3d vec(const json& j) { return {j[0].get<double>(), j[1].get<double>(), j[2]}; }

// The sim station's true laser sheet, from station-sim's truth of the same scene (the default
// cylinder scene of systemd/stationd.sim.toml: D 101.417, laser tilt 0).
calib::LaserPlane true_sheet(const TempDir& dir) {
  const std::string out = dir.file("truth");
  const CommandResult r = run_command(shell_quote(STATION_BINARY_DIR "/sim/station-sim") +
                                      " render --scene cylinder --noise-scale 0 --out " +
                                      shell_quote(out) + " >/dev/null");
  EXPECT_EQ(r.status, 0) << describe(r);
  const json truth = json::parse(test_support::read_text(out + "/truth.json"));
  calib::LaserPlane plane;
  plane.point = vec(truth["laser_plane"]["point"]);
  plane.normal = vec(truth["laser_plane"]["normal"]).normalized();
  // Sigmas of the order that stationctl calibrate --laser gives on the sim's target images
  // (docs/calibration.md, "The laser plane").
  plane.sigma_offset_mm = 0.0005;
  plane.sigma_tilt_deg = Eigen::Vector2d(0.001, 0.002);
  plane.rms_mm = 0.005;
  plane.points = 600;
  plane.source = "target images";
  return plane;
}

TEST(StationdOneCamera, ABlindCameraGivesADegradedResultThroughTheLaserPlane) {
  TempDir dir;
  const calib::LaserPlane sheet = true_sheet(dir);
  {
    Stationd s(dir, load_margins({"measure.profiles=1", "measure.one_camera=true",
                                  "cameras.left_options.faults=blind@1"}));
    ASSERT_TRUE(s.start_and_wait());
    ASSERT_TRUE(s.calibrate());  // the target, laser off: the blind camera sees it
    // The online calibration holds no laser plane: one camera cannot measure, and the log says
    // what to do.
    EXPECT_TRUE(s.wait_log("has no laser plane")) << s.log();
    EXPECT_THAT(s.log(), HasSubstr("stationctl calibrate --laser"));
    Plc plc(s.port());
    StatusBlock b = plc.cycle(1);
    EXPECT_EQ(b.decision(), kDecisionInvalid);
    EXPECT_FALSE(b.has(status::kResultOneCamera)) << hex16(b.word());

    // The plane put into the file, and the calibration read again.
    calib::CalibrationData data = calib::load_calibration(s.calibration_file());
    data.laser_plane = sheet;
    calib::save_calibration(s.calibration_file(), data);
    const CommandResult reload = s.stationctl("reload");
    ASSERT_EQ(reload.status, 0) << describe(reload) << s.log();
    EXPECT_TRUE(s.wait_log("with the laser plane")) << s.log();

    for (std::uint32_t part = 2; part <= 4; ++part) {
      b = plc.cycle(part);
      SCOPED_TRACE("part " + std::to_string(part) + ", status word " + hex16(b.word()));
      ASSERT_GE(b.decision(), 1);
      ASSERT_LE(b.decision(), 3);  // a diameter: pass, fail-low or fail-high
      EXPECT_TRUE(b.has(status::kResultValid | status::kResultOneCamera));
      const double d_mm = b.diameter_um() / 1000.0;
      const double u_mm = b.uncertainty_um() / 1000.0;
      std::printf(
          "[ figures  ] left camera blind, right alone through the plane: %.3f mm "
          "(error %+.3f) +- %.3f mm\n",
          d_mm, d_mm - kTrueDiameterMm, u_mm);
      EXPECT_LE(std::abs(d_mm - kTrueDiameterMm), kSigmas * std::max(u_mm, 0.001));
    }

    const json history = s.history_json();
    ASSERT_EQ(history.size(), 4u) << history.dump();
    EXPECT_EQ(history[0]["decision"], "invalid");
    EXPECT_THAT(history[0]["reason"].get<std::string>(), HasSubstr("in the right image only"));
    for (int i = 1; i < 4; ++i) EXPECT_EQ(history[i]["cameras_used"], 1) << history[i].dump();
    const CommandResult table = s.history();
    ASSERT_EQ(table.status, 0) << describe(table);
    EXPECT_THAT(table.out, HasSubstr("cameras"));
  }

  // The same blind camera with measure.one_camera off: invalid, naming the camera that sees the
  // stripe, never a degraded figure.
  Stationd off(dir, load_margins({"measure.profiles=1", "measure.one_camera=false",
                                  "cameras.left_options.faults=blind@1"}));
  ASSERT_TRUE(off.start_and_wait());
  Plc plc(off.port());
  const StatusBlock b = plc.cycle(5);
  EXPECT_EQ(b.decision(), kDecisionInvalid);
  EXPECT_FALSE(b.has(status::kResultOneCamera)) << hex16(b.word());
  const json history = off.history_json();
  ASSERT_EQ(history.size(), 5u) << history.dump();
  EXPECT_EQ(history[4]["decision"], "invalid");
  EXPECT_EQ(history[4]["cameras_used"], 2);
  std::printf("[ figures  ] one_camera off: %s\n", history[4]["reason"].dump().c_str());
}

}  // namespace
}  // namespace station::daemon
