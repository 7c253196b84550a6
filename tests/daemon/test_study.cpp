// `stationctl study`, the type-1 gauge study: its statistics against hand-computed values and
// Student's t table, the study on stationd's sim backend (a true calibration passes, one scaled by
// 0.05 % fails Cgk by the bias it predicts), the same figures from files, the charts, bad inputs.
//
// Scenario on stationd: systemd/stationd.sim.toml (the paper rig, the sim part of true diameter
// kTrueDiameterMm, circle-axis over kProfiles profiles) with the rig's true calibration
// (station-sim's calib.yaml, the truth the frames are rendered from), measured kRepeats times.
// Limits up front: on the true calibration |bias| <= kMaxTrueBiasMm and Cg, Cgk >= 1.33 at
// T = kToleranceMm; with every camera translation scaled by 1.0005 the diameter scales by 1.0005,
// so the bias grows by 0.0005 x 101.417 = 0.0507 mm: Cgk < 1.33 there (about 0 with the bias
// seen: under 0.5 is asserted), Cg still passes, and the bias's change is asserted within 3 of
// its standard errors.

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "calib/calib_file.h"
#include "calib/stereo.h"
#include "daemon/gauge_study.h"
#include "tests/daemon/stationd_harness.h"
#include "tests/support/command_json.h"

namespace station::daemon {
namespace {

using namespace harness;
using test_support::stdout_json;
using ::testing::HasSubstr;

constexpr double kTrueDiameterMm = 101.417;  // sim.diameter_mm of systemd/stationd.sim.toml
constexpr double kToleranceMm = 0.6;         // T of the study on stationd (see the test)
constexpr double kScale = 1.0005;            // the deliberate scale error: 0.05 %
// The true calibration's bias: what the 4 views' fixed speckle leaves, one profile's 0.024 mm
// (docs/measurement.md) over sqrt(4), 0.012 mm, plus the fit's own few micrometres.
constexpr double kMaxTrueBiasMm = 0.02;
constexpr int kRepeats = 30;     // per study; VDA 5 asks for 25 or more
constexpr int kProfiles = 4;     // measure.profiles, the sim config's
constexpr int kSpecklePool = 4;  // one view per profile: the same part every time
constexpr int kChartWidth = 960, kChartHeight = 600;

const std::string kCtl = stationctl_binary();
const std::string kSim = std::string(STATION_BINARY_DIR) + "/sim/station-sim";

// ---- the statistics ---------------------------------------------------------------------------

// Five values by hand: mean 10.02, deviations -0.02, 0, +0.02, 0, 0, so s^2 = 0.0008 / 4 and
// s = 0.0141421 mm; with x_m = 10.00 and T = 1: Cg = 0.2 / (6 s) = 2.357023, Cgk = (0.1 - 0.02) /
// (3 s) = 1.885618, t = 0.02 / (s / sqrt 5) = sqrt 10. For 4 degrees of freedom Student's
// distribution has a closed form (Abramowitz and Stegun 26.7): P(|T| < t) = sin a (1 + cos^2 a / 2)
// with tan a = t / 2, so for t = sqrt 10 (sin^2 a = 5/7) p = 1 - (8/7) sqrt(5/7) = 0.0341094.
TEST(GaugeStudy, HandComputedFiguresOfFiveValues) {
  GaugeStudyOptions o;
  o.reference_mm = 10.0;
  o.tolerance_mm = 1.0;
  const GaugeStudy g = compute_gauge_study({10.00, 10.02, 10.04, 10.02, 10.02}, o);
  EXPECT_EQ(g.n, 5);
  EXPECT_NEAR(g.mean_mm, 10.02, 1e-12);
  EXPECT_NEAR(g.s_mm, std::sqrt(0.0002), 1e-12);
  EXPECT_NEAR(g.se_mm, std::sqrt(0.0002 / 5), 1e-12);
  EXPECT_NEAR(g.bias_mm, 0.02, 1e-12);
  EXPECT_NEAR(g.cg, 2.357022604, 1e-8);
  EXPECT_NEAR(g.cgk, 1.885618083, 1e-8);
  EXPECT_NEAR(g.t, std::sqrt(10.0), 1e-9);
  EXPECT_NEAR(g.p, 1.0 - 8.0 / 7.0 * std::sqrt(5.0 / 7.0), 1e-10);
  EXPECT_TRUE(g.bias_significant);  // 0.034 < 0.05
  EXPECT_TRUE(g.cg_pass);
  EXPECT_TRUE(g.cgk_pass);
  EXPECT_NEAR(g.resolution_percent, 0.1, 1e-12);  // 0.001 mm of 1 mm
  EXPECT_TRUE(g.pass);
  EXPECT_DOUBLE_EQ(g.min_mm, 10.00);
  EXPECT_DOUBLE_EQ(g.max_mm, 10.04);
}

// The plant's constants: --percent 15, --sigmas 4, --limit 1.67 give Cg = (0.15 T) / (4 s) and
// Cgk = (0.075 T - |bias|) / (2 s): 0.15 / (4 s) = 2.651650 and 0.055 / (2 s) = 1.944544.
TEST(GaugeStudy, PercentSigmasAndLimitAreTheFormulasConstants) {
  GaugeStudyOptions o;
  o.reference_mm = 10.0;
  o.tolerance_mm = 1.0;
  o.percent = 15;
  o.sigmas = 4;
  o.limit = 1.67;
  const GaugeStudy g = compute_gauge_study({10.00, 10.02, 10.04, 10.02, 10.02}, o);
  EXPECT_NEAR(g.cg, 0.15 / (4 * std::sqrt(0.0002)), 1e-10);
  EXPECT_NEAR(g.cg, 2.651650, 1e-6);
  EXPECT_NEAR(g.cgk, 0.055 / (2 * std::sqrt(0.0002)), 1e-10);
  EXPECT_NEAR(g.cgk, 1.944544, 1e-6);
  EXPECT_TRUE(g.pass);
  o.limit = 2.0;  // now Cgk fails, Cg passes
  const GaugeStudy h = compute_gauge_study({10.00, 10.02, 10.04, 10.02, 10.02}, o);
  EXPECT_TRUE(h.cg_pass);
  EXPECT_FALSE(h.cgk_pass);
  EXPECT_FALSE(h.pass);
}

// Two-sided 5 % and 1 % points of Student's t from the table (NIST/SEMATECH e-Handbook of
// Statistical Methods, 1.3.6.7.2; Abramowitz and Stegun, table 26.10), given to 3 or 4 decimals:
// the p there is the table's within what the rounding of t allows.
TEST(GaugeStudy, TTestPValuesMatchTheTable) {
  struct Row {
    double t, dof, p;
  };
  for (const Row& r : {Row{12.706, 1, 0.05}, Row{2.228, 10, 0.05}, Row{2.064, 24, 0.05},
                       Row{2.0096, 49, 0.05}, Row{3.169, 10, 0.01}, Row{2.797, 24, 0.01}}) {
    SCOPED_TRACE("t " + std::to_string(r.t) + ", dof " + std::to_string(r.dof));
    EXPECT_NEAR(student_t_two_sided_p(r.t, r.dof), r.p, r.p * 0.004);
  }
  EXPECT_NEAR(student_t_two_sided_p(1.0, 1), 0.5, 1e-12);  // Cauchy: P(|T| > 1) = 1/2
  EXPECT_NEAR(student_t_two_sided_p(0.0, 7), 1.0, 1e-12);
  EXPECT_NEAR(student_t_two_sided_p(-2.064, 24), student_t_two_sided_p(2.064, 24), 1e-15);
  EXPECT_LT(student_t_two_sided_p(40.0, 49), 1e-30);
}

TEST(GaugeStudy, ResolutionIsAtMostFivePercentOfT) {
  GaugeStudyOptions o;
  o.reference_mm = 10.0;
  o.tolerance_mm = 0.02;  // 0.001 mm is 5 %: just passes
  EXPECT_TRUE(compute_gauge_study({10.0, 10.001, 9.999}, o).resolution_pass);
  o.tolerance_mm = 0.019;  // 5.3 %
  const GaugeStudy g = compute_gauge_study({10.0, 10.001, 9.999}, o);
  EXPECT_NEAR(g.resolution_percent, 5.263158, 1e-6);
  EXPECT_FALSE(g.resolution_pass);
  EXPECT_FALSE(g.pass);
}

TEST(GaugeStudy, RefusesWhatNoStudyCanBeMadeOf) {
  GaugeStudyOptions o;
  o.reference_mm = 10.0;
  o.tolerance_mm = 1.0;
  EXPECT_THROW(compute_gauge_study({10.0}, o), std::invalid_argument);
  EXPECT_THROW(compute_gauge_study({10.0, NAN}, o), std::invalid_argument);
  o.tolerance_mm = 0;
  EXPECT_THROW(compute_gauge_study({10.0, 10.1}, o), std::invalid_argument);
  o.tolerance_mm = 1;
  o.reference_mm = -1;
  EXPECT_THROW(compute_gauge_study({10.0, 10.1}, o), std::invalid_argument);
}

// ---- files for the offline forms --------------------------------------------------------------

// A result as `stationctl measure --json` writes it (measure/result.cpp's keys).
json result_json(std::uint64_t id, double diameter_mm, const std::string& decision = "pass",
                 const std::string& reason = "") {
  return {{"diameter_mm", decision == "invalid" ? json() : json(diameter_mm)},
          {"uncertainty_mm", 0.004},
          {"major_axis_mm", diameter_mm},
          {"model", "circle-axis"},
          {"n_points", 800},
          {"n_profiles", 4},
          {"rms_fit_mm", 0.006},
          {"arc_deg", 130.0},
          {"decision", decision},
          {"reason", reason},
          {"measurement_id", id},
          {"part_id", "type1-study"},
          {"captured_at", "2026-12-24T08:00:00.000000Z"},
          {"completed_at", "2026-12-24T08:00:00.100000Z"},
          {"cycle_time_ms", 100.0},
          {"nominal_mm", 101.417},
          {"tolerance_mm", 0.05}};
}

// 30 values about 101.417 with s near 0.003 mm (a fixed pattern, so the figures are fixed).
std::vector<double> pattern_values(double offset_mm = 0.0) {
  std::vector<double> v;
  for (int i = 0; i < 30; ++i) {
    v.push_back(kTrueDiameterMm + offset_mm + 0.004 * std::sin(1.7 * i) + 0.001 * ((i % 3) - 1));
  }
  return v;
}

// The offline studies: the sim part's reference, the pattern's T.
std::string study_cmd(const std::string& args, double tolerance_mm = 0.2) {
  return shell_quote(kCtl) + " study --reference 101.417 --tolerance " +
         std::to_string(tolerance_mm) + " " + args;
}

// The same values as --values, as result files (one per file in a directory, one array, one
// object per line) give the same figures, and those are compute_gauge_study's.
TEST(StudyFiles, EveryFileFormGivesTheLibrarysFigures) {
  TempDir dir;
  const std::vector<double> v = pattern_values();
  std::string values_text = "# diameters, mm\n\n";
  json array = json::array();
  std::string lines;
  std::filesystem::create_directories(dir.file("each"));
  for (std::size_t i = 0; i < v.size(); ++i) {
    char line[64];
    std::snprintf(line, sizeof line, "%.17g\n", v[i]);
    values_text += line;
    const json r = result_json(100 + i, v[i]);
    array.push_back(r);
    lines += r.dump() + "\n";
    char name[32];
    std::snprintf(name, sizeof name, "each/r%03zu.json", i);
    write_text(dir.file(name), r.dump() + "\n");
  }
  write_text(dir.file("values.csv"), values_text);
  write_text(dir.file("history.json"), array.dump(1));
  write_text(dir.file("lines.json"), lines);

  GaugeStudyOptions o;
  o.reference_mm = kTrueDiameterMm;
  o.tolerance_mm = 0.2;
  const GaugeStudy expected = compute_gauge_study(v, o);
  std::printf(
      "[ figures  ] pattern: n %d, mean %.5f, s %.5f mm, bias %+.5f, t %.3f, p %.3g, "
      "Cg %.3f, Cgk %.3f\n",
      expected.n, expected.mean_mm, expected.s_mm, expected.bias_mm, expected.t, expected.p,
      expected.cg, expected.cgk);
  ASSERT_TRUE(expected.pass);

  for (const std::string& input :
       {"--values " + dir.file("values.csv"), "--results " + dir.file("each"),
        "--results " + dir.file("history.json"), "--results " + dir.file("lines.json")}) {
    SCOPED_TRACE(input);
    const CommandResult r = run_command(study_cmd(input + " --json"));
    ASSERT_EQ(r.status, 0) << describe(r);
    const json j = stdout_json(r.out, r.err);
    EXPECT_EQ(j["n"], 30);
    EXPECT_EQ(j["n_invalid"], 0);
    EXPECT_NEAR(j["mean_mm"].get<double>(), expected.mean_mm, 1e-12);
    EXPECT_NEAR(j["s_mm"].get<double>(), expected.s_mm, 1e-12);
    EXPECT_NEAR(j["bias_mm"].get<double>(), expected.bias_mm, 1e-12);
    EXPECT_NEAR(j["t"].get<double>(), expected.t, 1e-9);
    EXPECT_NEAR(j["p"].get<double>(), expected.p, 1e-12);
    EXPECT_NEAR(j["cg"].get<double>(), expected.cg, 1e-9);
    EXPECT_NEAR(j["cgk"].get<double>(), expected.cgk, 1e-9);
    EXPECT_EQ(j["pass"], true);
    EXPECT_EQ(j["repeats"].size(), 30u);
  }
  // The text form says the same.
  const CommandResult t = run_command(study_cmd("--values " + dir.file("values.csv")));
  ASSERT_EQ(t.status, 0) << describe(t);
  char cg[32];
  std::snprintf(cg, sizeof cg, "Cg           %.3f", expected.cg);
  EXPECT_THAT(t.out, HasSubstr(cg));
  EXPECT_THAT(t.out, HasSubstr("result       capable"));
  EXPECT_THAT(t.out, HasSubstr("(0.2 T) / (6 s)"));
}

// An invalid result is named and fails the study (exit 3) unless --allow-invalid leaves it out;
// a measurement id given twice is refused; a shifted part fails Cgk (exit 5).
TEST(StudyFiles, InvalidResultsAreNamedDuplicatesRefusedAndABiasFailsCgk) {
  TempDir dir;
  const std::vector<double> v = pattern_values();
  json array = json::array();
  for (std::size_t i = 0; i < v.size(); ++i) array.push_back(result_json(1 + i, v[i]));
  array.push_back(result_json(31, 0, "invalid", "too little lit arc: 20.0 deg, the limit 60.0"));
  write_text(dir.file("h.json"), array.dump());

  const CommandResult r = run_command(study_cmd("--results " + dir.file("h.json")));
  EXPECT_EQ(r.status, 3) << describe(r);
  EXPECT_THAT(r.out, HasSubstr("repeat 31 (measurement 31)"));
  EXPECT_THAT(r.err, HasSubstr("too little lit arc"));
  EXPECT_THAT(r.err, HasSubstr("--allow-invalid"));

  const CommandResult a =
      run_command(study_cmd("--allow-invalid --json --results " + dir.file("h.json")));
  ASSERT_EQ(a.status, 0) << describe(a);
  const json j = stdout_json(a.out, a.err);
  EXPECT_EQ(j["n"], 30);
  EXPECT_EQ(j["n_invalid"], 1);
  EXPECT_EQ(j["invalid"][0]["measurement_id"], 31);
  EXPECT_EQ(j["repeats_total"], 31);
  EXPECT_THAT(a.err, HasSubstr("1 of 31 repeats had no valid result"));

  write_text(dir.file("again.json"), array[4].dump());
  const CommandResult d =
      run_command(study_cmd("--results " + dir.file("h.json") + " " + dir.file("again.json")));
  EXPECT_EQ(d.status, 2) << describe(d);
  EXPECT_THAT(d.err, HasSubstr("measurement 5 is given twice"));

  // 0.015 mm off: Cgk = (0.02 - 0.015) / (3 s) < 1.33 while Cg is as before.
  std::string text;
  for (const double x : pattern_values(0.015)) text += std::to_string(x) + "\n";
  write_text(dir.file("shifted.csv"), text);
  const CommandResult s = run_command(study_cmd("--json --values " + dir.file("shifted.csv")));
  EXPECT_EQ(s.status, 5) << describe(s);
  const json k = stdout_json(s.out, s.err);
  EXPECT_EQ(k["cg_pass"], true);
  EXPECT_EQ(k["cgk_pass"], false);
  EXPECT_EQ(k["pass"], false);
  EXPECT_THAT(s.err, HasSubstr("not capable"));
}

// The charts decode, have the documented size, and show the reference (green), the limits (red)
// and the mean (blue) as well as the values (dark grey) on white.
TEST(StudyFiles, ChartsArePngsOfTheDocumentedSizeWithTheirLines) {
  TempDir dir;
  std::string text;
  // 0.006 mm off the reference, so that the mean's line does not cover the reference's.
  for (const double x : pattern_values(0.006)) text += std::to_string(x) + "\n";
  write_text(dir.file("v.csv"), text);
  const std::string out = dir.file("charts");
  const CommandResult r = run_command(study_cmd("--values " + dir.file("v.csv") + " --out " + out));
  ASSERT_EQ(r.status, 0) << describe(r);
  EXPECT_THAT(r.out, HasSubstr(out + "/run_chart.png"));
  for (const char* name : {"run_chart.png", "histogram.png"}) {
    SCOPED_TRACE(name);
    const cv::Mat img = cv::imread(out + "/" + name, cv::IMREAD_COLOR);
    ASSERT_FALSE(img.empty());
    EXPECT_EQ(img.cols, kChartWidth);
    EXPECT_EQ(img.rows, kChartHeight);
    int ink = 0, red = 0, green = 0, blue = 0;
    for (int y = 0; y < img.rows; ++y) {
      for (int x = 0; x < img.cols; ++x) {
        const cv::Vec3b p = img.at<cv::Vec3b>(y, x);  // B, G, R
        ink += p[0] < 128 && p[1] < 128 && p[2] < 128;
        red += p[2] > 180 && p[1] < 80 && p[0] < 80;
        green += p[1] > 110 && p[0] < 60 && p[2] < 60;
        blue += p[0] > 180 && p[2] < 60 && p[1] < 140;
      }
    }
    std::printf("[ figures  ] %s: %d dark, %d red, %d green, %d blue pixels\n", name, ink, red,
                green, blue);
    EXPECT_GT(ink, 3000);  // frame, ticks, tick values, labels, title
    EXPECT_GT(red, 300);   // two dashed limit lines
    EXPECT_GT(green, 300);
    EXPECT_GT(blue, 300);
  }
}

// ---- bad inputs -----------------------------------------------------------------------------

TEST(StudyInputs, EachBadInputIsNamedWithExitTwo) {
  TempDir dir;
  write_text(dir.file("v.csv"), "101.41\n101.42\nabc\n");
  write_text(dir.file("bad.json"), "{\"diameter_mm\": 101.4}\n");
  write_text(dir.file("img.json"), std::string("\x89PNG\r\n\x1a\n\0\0", 10));
  std::filesystem::create_directories(dir.file("empty"));
  const std::string socket = " --socket " + shell_quote(dir.file("no.sock"));
  struct Case {
    std::string args, message;
  };
  const std::vector<Case> cases = {
      {"--reference 101.417 --tolerance 0" + socket, "--tolerance '0' is not above 0"},
      {"--reference 101.417 --tolerance -0.2" + socket, "--tolerance '-0.2' is not above 0"},
      {"--reference 0 --tolerance 0.2" + socket, "--reference '0' is not above 0"},
      {"--reference nan --tolerance 0.2" + socket, "--reference 'nan' is not a finite number"},
      {"--tolerance 0.2" + socket, "--reference MM is required"},
      {"--reference 101.417 --tolerance 0.2 --repeats 1" + socket,
       "--repeats '1' is out of range; give a whole number from 2"},
      {"--reference 101.417 --tolerance 0.2 --percent 120" + socket, "--percent '120'"},
      {"--reference 101.417 --tolerance 0.2 --results " + dir.file("missing.json"),
       "results file '" + dir.file("missing.json") + "' does not exist"},
      {"--reference 101.417 --tolerance 0.2 --results " + dir.file("empty"),
       "is a directory without .json files"},
      {"--reference 101.417 --tolerance 0.2 --results " + dir.file("bad.json"),
       "missing key 'uncertainty_mm'"},
      {"--reference 101.417 --tolerance 0.2 --results " + dir.file("img.json"),
       "is not JSON (it looks like a PNG image)"},
      {"--reference 101.417 --tolerance 0.2 --values " + dir.file("v.csv"),
       "v.csv', line 3: 'abc' is not a number of millimetres"},
      {"--reference 101.417 --tolerance 0.2 --values " + dir.file("v.csv") + " --repeats 30",
       "--repeats belongs to the study on stationd"},
      {"--reference 101.417 --tolerance 0.2 --values " + dir.file("v.csv") + " --out " +
           dir.file("v.csv"),
       "is a file, not a directory"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.args);
    const CommandResult r = run_command(shell_quote(kCtl) + " study " + c.args);
    EXPECT_EQ(r.status, 2) << describe(r);
    EXPECT_THAT(r.err, HasSubstr(c.message));
  }
  // Fewer than 25 repeats: a warning, and the study still runs.
  write_text(dir.file("few.csv"), "101.417\n101.419\n101.415\n101.418\n");
  const CommandResult few = run_command(study_cmd("--values " + dir.file("few.csv")));
  EXPECT_EQ(few.status, 0) << describe(few);
  EXPECT_THAT(few.err, HasSubstr("warning: only 4 valid repeats"));
}

// No stationd: exit 1 as for every online command (docs/operations.md, "Exit codes": stationd
// could not be reached), the socket named and the offline forms offered.
TEST(StudyInputs, NoStationdIsNamedWithTheSocketAndTheOfflineForms) {
  TempDir dir;
  const CommandResult r =
      run_command(study_cmd("--socket " + shell_quote(dir.file("control.sock"))));
  EXPECT_EQ(r.status, 1) << describe(r);
  EXPECT_THAT(r.err, HasSubstr("cannot connect to stationd at " + dir.file("control.sock")));
  EXPECT_THAT(r.err, HasSubstr("is stationd running?"));
  EXPECT_THAT(r.err, HasSubstr("--results FILE... or --values FILE"));
}

// ---- on stationd ----------------------------------------------------------------------------

// The rig's true calibration, as station-sim writes it beside its renders.
std::string true_calibration(const TempDir& dir) {
  const std::string out = dir.file("truth");
  const CommandResult r =
      run_command(shell_quote(kSim) + " render --scene target --out " + shell_quote(out));
  EXPECT_EQ(r.status, 0) << describe(r);
  return out + "/calib.yaml";
}

// The same calibration with every camera's translation (world to camera) scaled: a world point
// X then projects as X / scale did, so every triangulated point, and the diameter, scales.
void write_scaled_calibration(const std::string& from, const std::string& to, double scale) {
  calib::CalibrationData data = calib::load_calibration(from);
  for (calib::CameraRecord& c : data.cameras) c.camera.pose.t *= scale;
  data.rig = calib::rig_geometry(data.find("left")->camera, data.find("right")->camera);
  data.created.clear();
  calib::save_calibration(to, data);
}

struct StudyRun {
  json study;
  std::string err;  // stationctl's stderr
  json history;     // the store's results, by id
  double seconds = 0;
};

// stationd on `calibration`, then `stationctl study` with `args`; the exit status expected.
// `sets`: more --set items for stationd.
StudyRun run_on_stationd(const TempDir& dir, const std::string& calibration, int expected_status,
                         const std::string& args, int repeats = kRepeats,
                         std::vector<std::string> sets = {}) {
  StudyRun run;
  sets.push_back("measure.profiles=" + std::to_string(kProfiles));
  sets.push_back("sim.speckle_pool=" + std::to_string(kSpecklePool));
  Stationd s(dir, load_margins(sets));
  std::filesystem::copy_file(calibration, s.calibration_file(),
                             std::filesystem::copy_options::overwrite_existing);
  EXPECT_TRUE(s.start_and_wait());
  const auto t0 = Clock::now();
  const CommandResult r = s.stationctl(
      "study --json --reference " + std::to_string(kTrueDiameterMm) + " --tolerance " +
      std::to_string(kToleranceMm) + " --repeats " + std::to_string(repeats) + " " + args);
  run.seconds = seconds_since(t0);
  EXPECT_EQ(r.status, expected_status) << describe(r) << s.log();
  run.study = stdout_json(r.out, r.err);
  run.err = r.err;
  run.history = s.history_json();
  return run;
}

// Every repeat is the stored result of its id: the study took each diameter from its own reply.
void expect_repeats_are_the_stored_results(const StudyRun& run) {
  std::map<std::uint64_t, double> stored;
  for (const json& h : run.history) {
    stored[h["measurement_id"].get<std::uint64_t>()] = h["diameter_mm"].get<double>();
  }
  ASSERT_EQ(run.study["repeats"].size(), static_cast<std::size_t>(kRepeats));
  std::uint64_t previous = 0;
  for (const json& rep : run.study["repeats"]) {
    const std::uint64_t id = rep["measurement_id"].get<std::uint64_t>();
    EXPECT_GT(id, previous);
    previous = id;
    ASSERT_TRUE(stored.count(id)) << "measurement " << id << " is not in the store";
    EXPECT_EQ(rep["diameter_mm"].get<double>(), stored[id]) << "measurement " << id;
  }
}

void print_figures(const char* what, const StudyRun& run) {
  const json& j = run.study;
  std::printf(
      "[ figures  ] %s: n %d, mean %.5f, s %.5f, se %.5f mm, bias %+.5f mm, t %.2f, "
      "p %.3g, Cg %.2f, Cgk %.2f, %s; %d repeats in %.1f s\n",
      what, j.value("n", 0), j.value("mean_mm", NAN), j.value("s_mm", NAN), j.value("se_mm", NAN),
      j.value("bias_mm", NAN), j.value("t", NAN), j.value("p", NAN), j.value("cg", NAN),
      j.value("cgk", NAN), j.value("pass", false) ? "capable" : "not capable", kRepeats,
      run.seconds);
}

// T = 0.6 mm (+-0.3 mm, about ISO 286 IT13 at 100 mm): the sim station repeats a part that does
// not move (the same speckle every time) with s = 0.0084 mm and a bias of +0.011 mm (the run's
// figures). Cg passes from T = 6 x 1.33 s / 0.2 = 0.34 mm, Cgk from T = 10 (|bias| + 4 s) =
// 0.44 mm; with the 0.0507 mm of the scale error Cgk passes only from T = 0.95 mm. 0.6 mm sits
// between, with room for the scatter and the speckle's bias to move either way; T = 0.2 mm,
// the first choice, needs s <= 0.005 mm, which 4 profiles of this sim do not give.
TEST(StudyOnStationd, TrueCalibrationPassesAndAScaleErrorOfFiveHundredthsPercentFailsCgk) {
  TempDir dir;
  const std::string truth = true_calibration(dir);
  ASSERT_TRUE(std::filesystem::exists(truth));
  const std::string scaled = dir.file("scaled.yaml");
  write_scaled_calibration(truth, scaled, kScale);

  TempDir good_dir("study_true");
  const std::string charts = dir.file("charts");
  const StudyRun good = run_on_stationd(good_dir, truth, 0, "--out " + shell_quote(charts));
  print_figures("true calibration", good);
  const json& g = good.study;
  ASSERT_EQ(g.value("n", 0), kRepeats) << g.dump();
  EXPECT_EQ(g["n_invalid"], 0);
  EXPECT_LE(std::abs(g["bias_mm"].get<double>()), kMaxTrueBiasMm);
  EXPECT_GE(g["cg"].get<double>(), 1.33);
  EXPECT_GE(g["cgk"].get<double>(), 1.33);
  EXPECT_EQ(g["pass"], true);
  expect_repeats_are_the_stored_results(good);
  EXPECT_FALSE(cv::imread(charts + "/run_chart.png").empty());
  EXPECT_FALSE(cv::imread(charts + "/histogram.png").empty());

  // Offline on the store's results (stationctl history --json): the same figures.
  write_text(dir.file("history.json"), good.history.dump());
  const CommandResult offline = run_command(
      study_cmd("--json --results " + shell_quote(dir.file("history.json")), kToleranceMm));
  ASSERT_EQ(offline.status, 0) << describe(offline);
  const json f = stdout_json(offline.out, offline.err);
  for (const char* key : {"mean_mm", "s_mm", "bias_mm", "t", "p", "cg", "cgk"}) {
    EXPECT_NEAR(f[key].get<double>(), g[key].get<double>(), 1e-12) << key;
  }

  TempDir bad_dir("study_scaled");
  const StudyRun bad = run_on_stationd(bad_dir, scaled, 5, "");
  print_figures("scaled calibration", bad);
  const json& b = bad.study;
  ASSERT_EQ(b.value("n", 0), kRepeats) << b.dump();
  EXPECT_EQ(b["cgk_pass"], false);
  // Cgk = (0.1 T - |bias|) / (3 s): about 0 here, the bias (the chain's own +0.009 mm plus the
  // scale's +0.051) being near 0.1 T = 0.06 mm; it fails the 1.33 by far whichever side of 0.
  EXPECT_LT(b["cgk"].get<double>(), 0.5);
  EXPECT_NEAR(
      b["cgk"].get<double>(),
      (0.1 * kToleranceMm - std::abs(b["bias_mm"].get<double>())) / (3.0 * b["s_mm"].get<double>()),
      1e-9);
  EXPECT_EQ(b["cg_pass"], true);  // the scatter is the true calibration's, scaled
  EXPECT_EQ(b["bias_significant"], true);
  expect_repeats_are_the_stored_results(bad);
  // The bias moved by what 0.05 % of the diameter predicts, within 3 standard errors of the
  // difference of the two means.
  const double predicted = g["bias_mm"].get<double>() + (kScale - 1.0) * g["mean_mm"].get<double>();
  const double se = std::hypot(g["se_mm"].get<double>(), b["se_mm"].get<double>());
  const double bias = b["bias_mm"].get<double>();
  std::printf(
      "[ figures  ] scaled bias %+.5f mm, predicted %+.5f mm (0.05 %% of %.3f mm "
      "= %.5f), difference %.2f standard errors (limit 3)\n",
      bias, predicted, g["mean_mm"].get<double>(), (kScale - 1.0) * g["mean_mm"].get<double>(),
      (bias - predicted) / se);
  EXPECT_LE(std::abs(bias - predicted), 3 * se);
}

// A measurement without a valid result is not skipped: the right camera drops its exposures 20
// to 22 (1 is the warm-up, each profile takes a laser-on and a laser-off one, so measurements 1
// and 2 and measurement 3's first profile take 2 to 19, and a failed attempt ends at its dropped
// frame), the three capture attempts of measurement 3's second profile (docs/operations.md,
// "Fault matrix"). The study names it with its id and reason, computes the figures from the
// other 4 and exits 3.
TEST(StudyOnStationd, AnInvalidMeasurementIsNamedAndFailsTheStudy) {
  TempDir dir;
  const std::string truth = true_calibration(dir);
  TempDir run_dir("study_drop");
  const StudyRun run = run_on_stationd(
      run_dir, truth, 3, "", 5, {"cameras.right_options.faults=\"drop@20,drop@21,drop@22\""});
  const json& j = run.study;
  EXPECT_EQ(j["repeats_total"], 5);
  EXPECT_EQ(j["n"], 4);
  EXPECT_EQ(j["n_invalid"], 1);
  ASSERT_EQ(j["invalid"].size(), 1u) << j.dump();
  EXPECT_EQ(j["invalid"][0]["repeat"], 3);
  EXPECT_EQ(j["invalid"][0]["measurement_id"], 3);
  EXPECT_THAT(j["invalid"][0]["reason"].get<std::string>(), HasSubstr("frame 22"));
  EXPECT_THAT(run.err, HasSubstr("repeat 3 (measurement 3): capture failed"));
  EXPECT_THAT(run.err, HasSubstr("--allow-invalid"));
  // The other four are the store's valid results 1, 2, 4 and 5.
  std::vector<std::uint64_t> valid_ids;
  for (const json& rep : j["repeats"]) {
    if (rep["valid"].get<bool>()) valid_ids.push_back(rep["measurement_id"].get<std::uint64_t>());
  }
  EXPECT_EQ(valid_ids, (std::vector<std::uint64_t>{1, 2, 4, 5}));
  ASSERT_EQ(run.history.size(), 5u);
  EXPECT_EQ(run.history[2]["decision"], "invalid");
}

}  // namespace
}  // namespace station::daemon
