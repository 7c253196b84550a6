// stationctl's outputs against its inputs, run as a program: no fixed names in the shared
// temporary directory, no output on an input or on another output, side outputs that fail
// without losing the result (exit 4), and numeric options refused with the text typed.
//
// Scenes: station-sim's paper target (dots, seed 3) and its default cylinder (seed 2), both
// 1280 x 1024, with the calibration the renderer writes. The cylinder's laser-off frame has no
// target in it, so that calibrating from it fails detection quickly, with an overlay to write.

#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <memory>
#include <regex>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "calib/calib_file.h"
#include "tests/support/run_command.h"

namespace station {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;
using ::testing::Not;
using json = nlohmann::json;
using CtlResult = test_support::CommandResult;
using test_support::read_text;
using test_support::run_command;
using test_support::shell_quote;
using test_support::write_text;

// Exit statuses of stationctl (daemon/command.h), spelled out: scripts rely on the numbers.
constexpr int kUsage = 2;
constexpr int kInvalid = 3;
constexpr int kSideOutput = 4;

const std::string kCtl = std::string(STATION_BINARY_DIR) + "/daemon/stationctl";
const std::string kSim = std::string(STATION_BINARY_DIR) + "/sim/station-sim";

class Outputs : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    // A directory of its own per process: CTest runs the tests of this suite in parallel.
    scratch_ = std::make_unique<test_support::TempDir>("stationctl_outputs");
    dir_ = scratch_->path().string();
    for (const auto& [scene, seed, out] :
         {std::tuple{"target", 3, "target"}, std::tuple{"cylinder", 2, "part"}}) {
      const CtlResult r =
          run_command(kSim + " render --scene " + scene + " --seed " + std::to_string(seed) +
                      " --out " + shell_quote(dir_ + "/" + out) + " >/dev/null");
      ASSERT_EQ(r.status, 0) << r.err;
    }
    const CtlResult r =
        run_command(kSim + " points --out " + shell_quote(dir_ + "/points.csv") + " >/dev/null");
    ASSERT_EQ(r.status, 0) << r.err;
  }
  static void TearDownTestSuite() { scratch_.reset(); }

  // A fresh directory for one test, so that the tests of this suite share nothing but the scenes.
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    work_ = dir_ + "/" + info->name();
    fs::create_directories(work_);
  }

  static std::string scene(const std::string& name) { return dir_ + "/" + name; }
  std::string work(const std::string& name) const { return work_ + "/" + name; }

  static std::string calibrate_images(const std::string& left) {
    return kCtl + " calibrate --images " + shell_quote(left) + " " +
           shell_quote(scene("target/right.png")) + " --target " +
           shell_quote(scene("target/target.yaml")) + " --model paper";
  }
  static std::string measure_part() {
    return kCtl + " measure --calib " + shell_quote(scene("part/calib.yaml")) + " --images " +
           shell_quote(scene("part/left.png")) + " " + shell_quote(scene("part/right.png")) +
           " --off " + shell_quote(scene("part/left_off.png")) + " " +
           shell_quote(scene("part/right_off.png")) + " --axis 0,1,0";
  }
  static std::string calibrate_points() {
    return kCtl + " calibrate --points " + shell_quote(scene("points.csv")) +
           " --model paper --image-size 1280x1024";
  }

  static std::unique_ptr<test_support::TempDir> scratch_;
  static std::string dir_;
  std::string work_;
};
std::unique_ptr<test_support::TempDir> Outputs::scratch_;
std::string Outputs::dir_;

// Item: no file under a fixed name in a shared temporary directory. A link planted at the old
// name ($TMPDIR/left_detection.png) is left alone, and so is what it points to.
TEST_F(Outputs, DetectionOverlayGoesToAPrivateDirectoryNeverThroughALink) {
  const std::string tmp = work("tmp");
  fs::create_directories(tmp);
  const std::string victim = work("victim.txt");
  write_text(victim, "precious\n");
  fs::create_symlink(victim, tmp + "/left_detection.png");
  fs::create_symlink(victim, tmp + "/right_detection.png");

  const CtlResult r = run_command("TMPDIR=" + shell_quote(tmp) + " " +
                                  calibrate_images(scene("part/left_off.png")) + " --out " +
                                  shell_quote(work("never.yaml")));
  EXPECT_EQ(r.status, kUsage) << r.err;
  EXPECT_THAT(r.err, HasSubstr("left image"));
  EXPECT_EQ(read_text(victim), "precious\n");
  EXPECT_TRUE(fs::is_symlink(tmp + "/left_detection.png"));
  EXPECT_FALSE(fs::exists(work("never.yaml")));

  // The message says where the overlay went: a new directory of this user only.
  std::smatch m;
  ASSERT_TRUE(std::regex_search(r.err, m, std::regex("drawn in (\\S+/left_detection\\.png)")))
      << r.err;
  const fs::path overlay = m[1].str();
  EXPECT_EQ(overlay.parent_path().parent_path(), fs::path(tmp));
  EXPECT_THAT(overlay.parent_path().filename().string(), HasSubstr("stationctl-detection-"));
  EXPECT_EQ(fs::status(overlay.parent_path()).permissions() & fs::perms::all, fs::perms::owner_all);
  const cv::Mat drawn = cv::imread(overlay.string(), cv::IMREAD_UNCHANGED);
  EXPECT_EQ(drawn.cols, 1280);
  EXPECT_EQ(drawn.rows, 1024);

  // With --report, a link planted at the overlay's name is refused, not written through.
  const std::string report = work("report");
  fs::create_directories(report);
  fs::create_symlink(victim, report + "/left_detection.png");
  const CtlResult with_report = run_command(calibrate_images(scene("part/left_off.png")) +
                                            " --report " + shell_quote(report));
  EXPECT_EQ(with_report.status, kUsage) << with_report.err;
  EXPECT_THAT(with_report.err, HasSubstr("no overlay was drawn"));
  EXPECT_EQ(read_text(victim), "precious\n");
}

// Item: an output naming an input, or two outputs naming one file, is refused before any work,
// with both options named; the input is byte for byte what it was.
TEST_F(Outputs, OutputOnAnInputOrAnotherOutputIsRefusedBeforeAnyWork) {
  const std::string points = scene("points.csv");
  fs::create_symlink(points, work("link.yaml"));
  fs::create_hard_link(points, work("hard.yaml"));
  // An existing --out is kept as .bak, which would replace an input of that name.
  const std::string bak_input = work("old.yaml.bak");
  fs::copy_file(points, bak_input);
  write_text(work("old.yaml"), "an older calibration\n");
  // Inputs that sit where the overlays would go.
  const std::string report = work("report");
  fs::create_directories(report);
  fs::copy_file(scene("target/left.png"), report + "/left_overlay.png");
  fs::copy_file(scene("part/right_off.png"), report + "/right_overlay.png");

  struct Case {
    std::string args;
    std::vector<std::string> expect;
    std::string input;  // must keep its bytes
  };
  const std::vector<Case> cases = {
      {calibrate_points() + " --out " + shell_quote(points), {"--out", "--points"}, points},
      {calibrate_points() + " --out " + shell_quote(work("link.yaml")),
       {"--out", "--points"},
       points},
      {calibrate_points() + " --out " + shell_quote(work("hard.yaml")),
       {"--out", "--points"},
       points},
      {kCtl + " calibrate --points " + shell_quote(bak_input) + " --model paper --out " +
           shell_quote(work("old.yaml")),
       {"--out", "old.yaml.bak", "--points"},
       bak_input},
      {calibrate_images(scene("target/left.png")) + " --out " +
           shell_quote(scene("target/target.yaml")),
       {"--out", "--target"},
       scene("target/target.yaml")},
      {calibrate_images(scene("target/left.png")) + " --out " +
           shell_quote(scene("target/right.png")),
       {"--out", "--images"},
       scene("target/right.png")},
      {calibrate_images(report + "/left_overlay.png") + " --report " + shell_quote(report),
       {"--report", "left_overlay.png", "--images"},
       report + "/left_overlay.png"},
      {kCtl + " measure --calib " + shell_quote(scene("part/calib.yaml")) + " --images " +
           shell_quote(scene("part/left.png")) + " " + shell_quote(scene("part/right.png")) +
           " --off " + shell_quote(scene("part/left_off.png")) + " " +
           shell_quote(report + "/right_overlay.png") + " --axis 0,1,0 --overlay " +
           shell_quote(report),
       {"--overlay", "right_overlay.png", "--off"},
       report + "/right_overlay.png"},
      {kCtl + " measure --calib " + shell_quote(report + "/left_overlay.png") + " --images " +
           shell_quote(scene("part/left.png")) + " " + shell_quote(scene("part/right.png")) +
           " --axis 0,1,0 --overlay " + shell_quote(report),
       {"--overlay", "--calib"},
       report + "/left_overlay.png"},
  };
  for (const Case& c : cases) {
    const std::string before = read_text(c.input);
    ASSERT_FALSE(before.empty()) << c.input;
    const CtlResult r = run_command(c.args);
    EXPECT_EQ(r.status, kUsage) << c.args << "\n" << r.err;
    for (const auto& word : c.expect) EXPECT_THAT(r.err, HasSubstr(word)) << c.args;
    EXPECT_THAT(r.err, HasSubstr("destroy that input")) << c.args;
    EXPECT_EQ(r.out, "") << c.args;  // refused before any work: no report, no result
    EXPECT_EQ(read_text(c.input), before) << c.input;
  }
  EXPECT_EQ(read_text(work("old.yaml")), "an older calibration\n");

  // Two outputs on one file; the directory that --report would create is not even made.
  const std::string fresh = work("fresh");
  const CtlResult two =
      run_command(calibrate_images(scene("target/left.png")) + " --report " + shell_quote(fresh) +
                  " --out " + shell_quote(fresh + "/left_overlay.png"));
  EXPECT_EQ(two.status, kUsage) << two.err;
  EXPECT_THAT(two.err, HasSubstr("--out"));
  EXPECT_THAT(two.err, HasSubstr("--report"));
  EXPECT_THAT(two.err, HasSubstr("name the same file"));
  EXPECT_FALSE(fs::exists(fresh));

  // --out that cannot be a file is refused up front too.
  const CtlResult is_dir = run_command(calibrate_points() + " --out " + shell_quote(work_));
  EXPECT_EQ(is_dir.status, kUsage);
  EXPECT_THAT(is_dir.err, HasSubstr("is a directory"));
  const CtlResult no_dir =
      run_command(calibrate_points() + " --out " + shell_quote(work("no/c.yaml")));
  EXPECT_EQ(no_dir.status, kUsage);
  EXPECT_THAT(no_dir.err, HasSubstr("does not exist"));
}

// Item: a side output that cannot be written does not lose the result; exit 4 says so.
TEST_F(Outputs, FailedOverlayKeepsTheMeasurement) {
  // --overlay naming a regular file (a typo for its directory).
  const std::string file = work("a_file");
  write_text(file, "not a directory\n");
  const CtlResult r = run_command(measure_part() + " --overlay " + shell_quote(file) + " --json");
  EXPECT_EQ(r.status, kSideOutput) << r.err;
  const json j = json::parse(r.out);
  EXPECT_EQ(j["decision"], "pass");
  EXPECT_NEAR(j["diameter_mm"].get<double>(), 101.417, 0.2);
  EXPECT_THAT(r.err, HasSubstr("warning: --overlay"));
  EXPECT_THAT(r.err, HasSubstr("is a file, not a directory"));
  EXPECT_EQ(read_text(file), "not a directory\n");

  // A path under a regular file (as /etc/passwd/x would be), in text form.
  const CtlResult under = run_command(measure_part() + " --overlay " + shell_quote(file + "/x"));
  EXPECT_EQ(under.status, kSideOutput) << under.err;
  EXPECT_THAT(under.out, HasSubstr("diameter     101.4"));

  // A full disk, as the file-size limit makes it: the overlays fail, the result is printed.
  const CtlResult full = run_command("trap '' XFSZ; ulimit -f 4; exec " + measure_part() +
                                     " --overlay " + shell_quote(work("full")));
  EXPECT_EQ(full.status, kSideOutput) << full.err;
  EXPECT_THAT(full.out, HasSubstr("decision     pass"));
  EXPECT_THAT(full.err, HasSubstr("File too large"));

  // No valid result and no overlay: 3, since the result itself is what failed.
  const CtlResult invalid = run_command(
      kCtl + " measure --calib " + shell_quote(scene("part/calib.yaml")) + " --images " +
      shell_quote(scene("part/left_off.png")) + " " + shell_quote(scene("part/right_off.png")) +
      " --axis 0,1,0 --overlay " + shell_quote(file));
  EXPECT_EQ(invalid.status, kInvalid) << invalid.err;
  EXPECT_THAT(invalid.out, HasSubstr("decision     invalid"));
}

TEST_F(Outputs, FailedReportKeepsTheCalibration) {
  const std::string file = work("a_file");
  write_text(file, "not a directory\n");
  const std::string out = work("calib.yaml");
  const CtlResult r =
      run_command(calibrate_images(scene("target/left.png")) + " --out " + shell_quote(out) +
                  " --report " + shell_quote(file + "/x") + " --json");
  EXPECT_EQ(r.status, kSideOutput) << r.err;
  const json j = json::parse(r.out);
  EXPECT_EQ(j["saved_to"], out);
  EXPECT_THAT(r.err, HasSubstr("warning: --report"));
  EXPECT_THAT(r.err, HasSubstr("only the overlays are missing"));
  const calib::CalibrationData saved = calib::load_calibration(out);
  ASSERT_NE(saved.find("left"), nullptr);
  EXPECT_EQ(saved.find("left")->camera.image_size.width, 1280);

  // A directory without write permission: root is not held back by modes, so only as a user.
  if (geteuid() != 0) {
    const std::string locked = work("locked");
    fs::create_directories(locked);
    fs::permissions(locked, fs::perms::owner_read | fs::perms::owner_exec);
    const CtlResult ro = run_command(calibrate_images(scene("target/left.png")) + " --out " +
                                     shell_quote(out) + " --report " + shell_quote(locked));
    EXPECT_EQ(ro.status, kSideOutput) << ro.err;
    fs::permissions(locked, fs::perms::owner_all);
  }
}

// The calibration file is the main output: if it cannot be saved the report is still printed,
// then the error (exit 2), and an older file of that name is unchanged.
TEST_F(Outputs, UnsavableCalibrationIsPrintedAndSaysSo) {
  const std::string out = work("calib.yaml");
  write_text(out, "an older calibration\n");
  const CtlResult r = run_command("trap '' XFSZ; ulimit -f 4; exec " + calibrate_points() +
                                  " --json --out " + shell_quote(out));
  EXPECT_EQ(r.status, kUsage) << r.err;
  const json j = json::parse(r.out);
  EXPECT_TRUE(j["saved_to"].is_null());
  EXPECT_EQ(j["cameras"].size(), 2u);
  EXPECT_THAT(r.err, HasSubstr("NOT saved"));
  EXPECT_THAT(r.err, HasSubstr("File too large"));
  EXPECT_EQ(read_text(out), "an older calibration\n");
}

// Item: numbers are refused with the text typed and what to give instead.
TEST_F(Outputs, NumericOptionsNameTheTextTyped) {
  const std::string measure = kCtl + " measure --calib " + shell_quote(scene("part/calib.yaml")) +
                              " --images " + shell_quote(scene("part/left.png")) + " " +
                              shell_quote(scene("part/right.png")) + " --axis 0,1,0";
  const std::string points = kCtl + " calibrate --points " + shell_quote(scene("points.csv"));
  const std::string history = kCtl + " history --database " + shell_quote(work("none.db"));
  const std::vector<std::pair<std::string, std::string>> cases = {
      {measure + " --nominal nan --tolerance 0.2",
       "--nominal 'nan' is not a finite number of millimetres"},
      {measure + " --nominal inf --tolerance 0.2",
       "--nominal 'inf' is not a finite number of millimetres"},
      {measure + " --nominal 1e400 --tolerance 0.2",
       "--nominal '1e400' is not a finite number of millimetres"},
      {measure + " --nominal -5 --tolerance 0.2", "--nominal '-5' is not above 0"},
      {measure + " --nominal 0 --tolerance 0.2", "--nominal '0' is not above 0"},
      {measure + " --nominal 12mm --tolerance 0.2", "--nominal '12mm' is not a number"},
      {measure + " --nominal 101 --tolerance nan",
       "--tolerance 'nan' is not a finite number of millimetres"},
      {measure + " --nominal 101 --tolerance -0.1", "--tolerance '-0.1' is negative"},
      {measure + " --nominal 101", "together"},
      {points + " --loss huber --loss-scale nan", "--loss-scale 'nan' is not a finite number"},
      {points + " --loss huber --loss-scale -1", "--loss-scale '-1' is not above 0"},
      {points + " --image-size -1x1024", "between 1 and 65536"},
      {points + " --image-size 99999999999x1024", "between 1 and 65536"},
      {history + " --limit -1", "--limit '-1' is out of range; give a whole number from 1"},
      {history + " --limit 99999999999999999999", "--limit '99999999999999999999' is out of range"},
      {history + " --limit nan", "--limit 'nan' is not a whole number"},
      {history + " --limit 2.5", "--limit '2.5' is not a whole number"},
  };
  for (const auto& [args, message] : cases) {
    const CtlResult r = run_command(args);
    EXPECT_EQ(r.status, kUsage) << args << "\n" << r.err;
    EXPECT_THAT(r.err, HasSubstr(message)) << args;
    EXPECT_THAT(r.err, Not(HasSubstr("unexpected"))) << args;
    EXPECT_EQ(r.out, "") << args;
  }
}

}  // namespace
}  // namespace station
