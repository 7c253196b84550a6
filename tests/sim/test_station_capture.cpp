// The station-capture tool run as a child process against the sim backend (--backend sim
// --laser sim): the report's figures, the four PNG frames, a fault, bad input and the help text.
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "tests/support/child_process.h"
#include "tests/support/command_json.h"
#include "tests/support/files.h"

namespace station::sim {
namespace {

using nlohmann::json;

// The rig's sensor, and what the default cylinder scene gives at the default exposure.
constexpr int kWidth = 1280;
constexpr int kHeight = 1024;
constexpr int kCycles = 5;
constexpr int kFramesPerCycle = 2;          // Lit pair and dark pair: one frame of each per camera.
constexpr double kStripeOverDarkDn = 60.0;  // Lit minus dark where the stripe lies, at least.
constexpr double kLitMaxOverDarkMaxDn = 150.0;  // The lit frame's brightest pixel over the dark's.
constexpr int kStripeMinLines = 200;  // Image rows (or columns) the stripe crosses, at least.
// Two software triggers back to back are stamped apart by however long the host takes between
// them: tens of microseconds idle, but more than the tool's default 10 ms limit when ctest -j
// loads a two-core host (18.5 ms seen), and more again under heavier load. The skew is not what
// these tests check: they allow 1 s, which no load reaches (the frame ids and the stale check
// still pair; the skew check itself is tested on constructed stamps in
// tests/drivers/test_stereo_capture.cpp); one pulse of the sim trigger output stamps both
// exposures alike, so that test asks for 0.
constexpr int kMaxSkewUs = 1'000'000;
const std::string kSoftwareTriggerArgs = " --max-skew-us " + std::to_string(kMaxSkewUs);

const std::string kTool = STATION_BINARY_DIR "/drivers/station-capture";

struct ToolRun {
  int status = -1;
  std::string out;
  std::string err;
};

class StationCaptureSim : public ::testing::Test {
 protected:
  void SetUp() override {
    if (access(kTool.c_str(), X_OK) != 0) {
      GTEST_SKIP() << "station-capture not built: " << kTool
                   << " (cmake --build <build> --target station-capture)";
    }
  }

  // Runs station-capture with `args` (shell words, already quoted where needed). The frame
  // timeout is only a guard (10 s instead of the tool's 2 s): a sim frame comes in milliseconds,
  // but a loaded host can delay the first one, which renders the scene, past 2 s.
  ToolRun station_capture(const std::string& args) {
    const std::string out = dir_.file("stdout.txt");
    const std::string err = dir_.file("stderr.txt");
    ToolRun r;
    r.status = test_support::run_program(
        {"/bin/sh", "-c",
         "'" + kTool + "' --timeout-ms 10000 " + args + " >'" + out + "' 2>'" + err + "'"},
        std::chrono::seconds(120));
    r.out = test_support::read_text(out);
    r.err = test_support::read_text(err);
    return r;
  }

  static json parse(const ToolRun& r) { return test_support::stdout_json(r.out, r.err); }

  test_support::TempDir dir_{"station-capture"};
};

// Rows or columns with at least one pixel of `mask` set, whichever is more: the stripe's extent
// whatever its direction in the image.
int lines_crossed(const cv::Mat& mask) {
  cv::Mat rows, cols;
  cv::reduce(mask, rows, 1, cv::REDUCE_MAX);
  cv::reduce(mask, cols, 0, cv::REDUCE_MAX);
  return std::max(cv::countNonZero(rows), cv::countNonZero(cols));
}

TEST_F(StationCaptureSim, CyclesReportFiguresAndWriteFrames) {
  const std::string out_dir = dir_.file("frames");
  const ToolRun r = station_capture(
      "--backend sim --left left --right right --laser sim --cycles " + std::to_string(kCycles) +
      " --out '" + out_dir + "' --json" + kSoftwareTriggerArgs);
  ASSERT_EQ(r.status, 0) << r.out << r.err;
  const json report = parse(r);
  EXPECT_EQ(report.value("backend", ""), "sim");
  EXPECT_EQ(report.value("cycles", 0), kCycles);
  EXPECT_EQ(report.value("cycles_good", 0), kCycles);
  EXPECT_EQ(report.value("pairs", 0), kCycles * 2);
  EXPECT_EQ(report.value("desyncs", -1), 0);
  EXPECT_EQ(report.value("stale_frames", -1), 0);
  EXPECT_EQ(report.value("laser", ""), "sim:default");
  EXPECT_TRUE(report.value("problems", json::array()).empty()) << report.dump(2);
  EXPECT_GT(report.value("cycles_per_second", 0.0), 0.0);
  EXPECT_GE(report.value("worst_skew_ms", -1.0), 0.0);
  EXPECT_LE(report.value("worst_skew_ms", 1e9), kMaxSkewUs / 1000.0);
  for (const char* side : {"left", "right"}) {
    SCOPED_TRACE(side);
    ASSERT_TRUE(report.contains(side)) << report.dump(2);
    const json& camera = report[side];
    EXPECT_EQ(camera.value("id", ""), side);
    EXPECT_EQ(camera.value("serial", ""), std::string(side) == "left" ? "SIM-LEFT" : "SIM-RIGHT");
    EXPECT_FALSE(camera.value("model", "").empty());
    EXPECT_EQ(camera.value("pixel_format", ""), "Mono8");
    EXPECT_EQ(camera.value("width", 0), kWidth);
    EXPECT_EQ(camera.value("height", 0), kHeight);
    // The warm-up pair is left out of the figures.
    EXPECT_EQ(camera.value("frames_completed", 0), kCycles * kFramesPerCycle);
    EXPECT_EQ(camera.value("frames_failed", -1), 0);
    EXPECT_EQ(camera.value("missing_packets", -1), 0);
    EXPECT_EQ(camera.value("resent_packets", -1), 0);
  }
  ASSERT_EQ(report.value("images", json::array()).size(), 4u) << report.dump(2);
  EXPECT_EQ(report.value("images_cycle", -1), kCycles - 1);

  for (const char* side : {"left", "right"}) {
    SCOPED_TRACE(side);
    const std::string lit_path = out_dir + "/" + side + "_lit.png";
    const std::string dark_path = out_dir + "/" + side + "_dark.png";
    const cv::Mat lit = cv::imread(lit_path, cv::IMREAD_UNCHANGED);
    const cv::Mat dark = cv::imread(dark_path, cv::IMREAD_UNCHANGED);
    ASSERT_FALSE(lit.empty()) << lit_path;
    ASSERT_FALSE(dark.empty()) << dark_path;
    for (const cv::Mat* image : {&lit, &dark}) {
      EXPECT_EQ(image->type(), CV_8UC1);
      EXPECT_EQ(image->cols, kWidth);
      EXPECT_EQ(image->rows, kHeight);
    }
    double lit_max = 0, dark_max = 0;
    cv::minMaxLoc(lit, nullptr, &lit_max);
    cv::minMaxLoc(dark, nullptr, &dark_max);
    cv::Mat diff;
    cv::subtract(lit, dark, diff, cv::noArray(), CV_16S);
    const cv::Mat stripe = diff > kStripeOverDarkDn;
    const int crossed = lines_crossed(stripe);
    std::printf("[  FIGURES ] %s: lit max %.0f DN, dark max %.0f DN, stripe %d px over %d lines\n",
                side, lit_max, dark_max, cv::countNonZero(stripe), crossed);
    EXPECT_GE(lit_max - dark_max, kLitMaxOverDarkMaxDn);
    EXPECT_GE(crossed, kStripeMinLines);
  }
}

// A dropped frame on both cameras (their 4th exposure: the warm-up takes the first, so the lit
// pair of cycle 1) fails that cycle only: exit 1, the failure counted and listed, and the frames
// of the last cycle still written.
TEST_F(StationCaptureSim, DroppedFrameFailsOneCycleAndExitsOne) {
  const std::string out_dir = dir_.file("frames");
  const ToolRun r = station_capture(
      "--backend sim --left left --right right --laser sim --cycles " + std::to_string(kCycles) +
      " --option faults=drop@4 --out '" + out_dir + "' --json" + kSoftwareTriggerArgs);
  EXPECT_EQ(r.status, 1) << r.out << r.err;
  const json report = parse(r);
  EXPECT_EQ(report.value("cycles_good", 0), kCycles - 1);
  const json problems = report.value("problems", json::array());
  ASSERT_EQ(problems.size(), 1u) << report.dump(2);
  EXPECT_NE(problems[0].get<std::string>().find("cycle 1: "), std::string::npos) << problems[0];
  EXPECT_NE(problems[0].get<std::string>().find("incomplete"), std::string::npos) << problems[0];
  for (const char* side : {"left", "right"}) {
    SCOPED_TRACE(side);
    EXPECT_EQ(report[side].value("frames_failed", 0), 1);
    EXPECT_EQ(report[side].value("frames_completed", 0), (kCycles - 1) * kFramesPerCycle);
  }
  EXPECT_EQ(report.value("images_cycle", -1), kCycles - 1);
  EXPECT_TRUE(std::filesystem::exists(out_dir + "/left_lit.png"));
  EXPECT_NE(r.err.find("cycle 1: sim:left: frame 4 arrived incomplete"), std::string::npos)
      << r.err;
}

// The sim trigger output's pulse triggers both cameras at one instant: no skew at all.
TEST_F(StationCaptureSim, HardwareTriggerThroughSimOutputHasNoSkew) {
  const ToolRun r = station_capture(
      "--backend sim --left left --right right --laser sim --trigger hardware --trigger-output sim "
      "--cycles " +
      std::to_string(kCycles) + " --json");
  ASSERT_EQ(r.status, 0) << r.out << r.err;
  const json report = parse(r);
  EXPECT_EQ(report.value("cycles_good", 0), kCycles);
  EXPECT_EQ(report.value("worst_skew_ms", -1.0), 0.0);
  EXPECT_EQ(report.value("stale_frames", -1), 0);
  for (const char* side : {"left", "right"}) {
    EXPECT_EQ(report[side].value("frames_completed", 0), kCycles * kFramesPerCycle) << side;
  }
}

// Bad input: exit 2, a message naming the input, and {"error", "kind"} with --json.
TEST_F(StationCaptureSim, BadInputExitsTwoNamingIt) {
  ToolRun r = station_capture("--backend sim --left middle --right right --json");
  EXPECT_EQ(r.status, 2) << r.out << r.err;
  json error = parse(r);
  EXPECT_NE(error.value("error", "").find("'middle'"), std::string::npos) << r.out;
  EXPECT_EQ(error.value("kind", ""), "not-found") << r.out;

  r = station_capture("--backend nosuch --left left --right right");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("--backend nosuch: unknown camera backend 'nosuch'"), std::string::npos)
      << r.err;
  EXPECT_NE(r.err.find("sim"), std::string::npos) << r.err;

  r = station_capture("--backend sim --left left --right right --laser sim:colour=green");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("colour"), std::string::npos) << r.err;

  r = station_capture("--backend sim --left left --right right --option faults");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("--option faults"), std::string::npos) << r.err;
}

TEST_F(StationCaptureSim, HelpListsTheBackendsOfThisBuild) {
  const ToolRun r = station_capture("--help");
  EXPECT_EQ(r.status, 0);
  std::vector<std::string> expected = {"sim"};
  if (STATION_DRIVERS_WITH_ARAVIS) expected.push_back("aravis");
  if (STATION_DRIVERS_WITH_V4L2) expected.push_back("v4l2");
  const auto at = r.out.find("this build has: ");
  ASSERT_NE(at, std::string::npos) << r.out;
  const std::string listed = r.out.substr(at, r.out.find('\n', at) - at);
  for (const auto& name : expected) {
    EXPECT_NE(listed.find(name), std::string::npos) << name << " not in " << listed;
  }
}

}  // namespace
}  // namespace station::sim
