// stationctl calibrate --points F --model auto, run as a program: the candidates' table, the
// JSON's model_selection, and a saved file identical to the chosen --model and --terms.
//
// Scenario: the paper's rig and two-plane target (120 points), 1280 x 1024, each camera with a
// decentred brown lens (radial terms, and tangential ones moving the corners by up to 1.5 px),
// Gaussian pixel noise of 0.05 px per coordinate.
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "calib/camera.h"
#include "calib/model_selection.h"
#include "calib/paper_rig.h"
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

// Limits, stated up front.
constexpr double kNoisePx = 0.05;  // per coordinate
constexpr double kLooRmsMm = 0.1;  // the chosen candidate's LOO RMS for that noise
constexpr double kTolerance = calib::kModelSelectionTolerance;  // the JSON says it too
constexpr int kExitUsage = 2;

const std::string kBinary = STATION_BINARY_DIR "/daemon/stationctl";

test_support::CommandResult stationctl(const std::string& args) {
  return test_support::run_command(test_support::shell_quote(kBinary) + " " + args);
}

calib::StereoRig tangential_rig() {
  calib::StereoRig rig = calib::paper_rig();
  rig.left.model = rig.right.model = calib::DistortionModel::kBrown;
  rig.left.dist = {-0.12, 0.08, 0.003, -0.002, 0.0};
  rig.right.dist = {-0.10, 0.06, 0.002, 0.003, 0.0};
  return rig;
}

// The file without its creation time, the one line that differs between two saves.
std::string without_created(const std::string& text) {
  std::string out;
  size_t start = 0;
  while (start < text.size()) {
    size_t end = text.find('\n', start);
    end = end == std::string::npos ? text.size() : end + 1;
    const std::string line = text.substr(start, end - start);
    if (line.rfind("created:", 0) != 0) out += line;
    start = end;
  }
  return out;
}

std::string terms_text(const json& terms) {
  std::string s;
  for (const auto& t : terms) s += (s.empty() ? "" : ",") + t.get<std::string>();
  return s.empty() ? "none" : s;
}

class CalibrateAuto : public ::testing::Test {
 protected:
  test_support::TempDir dir_;
  std::string csv(const std::vector<const calib::Camera*>& cameras,
                  const calib::Point3List& labelled, const std::string& name = "points.csv") {
    const calib::Point3List truth = calib::paper_target().points();
    test_support::write_text(
        dir_.file(name), test_support::correspondence_csv(cameras, truth, labelled, kNoisePx, 3));
    return test_support::shell_quote(dir_.file(name));
  }
};

// The JSON's model_selection: one row per candidate, exactly one chosen, within the tolerance of
// every other eligible one; returns the chosen row.
json check_model_selection(const json& j, const std::string& criterion) {
  EXPECT_TRUE(j.contains("model_selection")) << j.dump(1);
  const json& s = j.value("model_selection", json::object());
  EXPECT_EQ(s.value("criterion", ""), criterion);
  EXPECT_THAT(s.value("rule", ""), HasSubstr("leave-one-out"));
  EXPECT_DOUBLE_EQ(s.value("tolerance", 0.0), kTolerance);
  const json candidates = s.value("candidates", json::array());
  EXPECT_EQ(candidates.size(), calib::model_candidates().size());
  json chosen;
  for (const auto& c : candidates) {
    if (c.value("chosen", false)) {
      EXPECT_TRUE(chosen.is_null()) << "two chosen";
      chosen = c;
    }
  }
  EXPECT_FALSE(chosen.is_null());
  // A pair's score is its LOO mm; one camera's, its LOO px (an array of one).
  const auto score = [&](const json& c) {
    const json& v = c[criterion];
    return v.is_array() ? v[0].get<double>() : v.get<double>();
  };
  for (const auto& c : candidates) {
    if (!c.value("ok", false) || chosen.is_null()) continue;
    EXPECT_LE(score(chosen), score(c) * (1.0 + kTolerance)) << c.dump();
  }
  EXPECT_EQ(s["chosen"].value("model", ""), chosen.value("model", "?"));
  EXPECT_EQ(s["chosen"]["terms"], chosen["terms"]);
  EXPECT_EQ(j["options"]["model"], chosen["model"]);
  EXPECT_EQ(j["options"]["terms"], chosen["terms"]);
  return chosen;
}

TEST_F(CalibrateAuto, PointsPrintsTheTableAndSavesWhatTheChosenModelSaves) {
  const calib::StereoRig rig = tangential_rig();
  const std::string points = csv({&rig.left, &rig.right}, calib::paper_target().points());
  const std::string out_auto = dir_.file("auto.yaml");
  const auto text =
      stationctl("calibrate --points " + points + " --model auto --image-size 1280x1024 --out " +
                 test_support::shell_quote(out_auto));
  ASSERT_EQ(text.status, 0) << test_support::describe(text);
  EXPECT_THAT(text.out, HasSubstr("model choice (--model auto"));
  EXPECT_THAT(text.out, HasSubstr("reproj px L/R"));
  EXPECT_THAT(text.out, HasSubstr("LOO mm RMS"));
  EXPECT_THAT(text.out, HasSubstr("<- chosen"));
  EXPECT_THAT(text.out, HasSubstr("rule: the smallest leave-one-out RMS triangulation error"));
  EXPECT_THAT(text.out, HasSubstr("(chosen by --model auto, table below)"));
  for (const char* row : {"  none   -", "  brown  k1 ", "  paper  k1,k2 ", "  brown  k1,k2 ",
                          "  brown  k1,k2,p1,p2 ", "  brown  k1,k2,p1,p2,k3 "}) {
    EXPECT_THAT(text.out, HasSubstr(row));
  }
  std::printf("%s", text.out.substr(0, text.out.find("camera left")).c_str());

  const auto r = stationctl("calibrate --points " + points +
                            " --model auto --image-size 1280x1024 --loo --json");
  ASSERT_EQ(r.status, 0) << test_support::describe(r);
  const json j = test_support::stdout_json(r.out, r.err);
  const json chosen = check_model_selection(j, "loo_rms_mm");
  // True tangential terms: a model with them wins.
  EXPECT_EQ(chosen.value("model", ""), "brown");
  EXPECT_THAT(terms_text(chosen["terms"]), HasSubstr("p1,p2"));
  EXPECT_LT(chosen.value("loo_rms_mm", 1e9), kLooRmsMm);
  // --loo reports the chosen candidate's leave-one-out, not a second run of it.
  EXPECT_DOUBLE_EQ(j["leave_one_out"].value("rms_mm", 0.0), chosen.value("loo_rms_mm", 1.0));

  // The same points with the chosen --model and --terms: the same file but for its time.
  const std::string out_direct = dir_.file("direct.yaml");
  const auto direct =
      stationctl("calibrate --points " + points + " --model " + chosen["model"].get<std::string>() +
                 " --terms " + terms_text(chosen["terms"]) + " --image-size 1280x1024 --out " +
                 test_support::shell_quote(out_direct));
  ASSERT_EQ(direct.status, 0) << test_support::describe(direct);
  const std::string a = test_support::read_text(out_auto);
  ASSERT_THAT(a, HasSubstr("created:"));
  EXPECT_EQ(without_created(a), without_created(test_support::read_text(out_direct)));
}

TEST_F(CalibrateAuto, LeftHandedPointsGoThroughAuto) {
  // The user's frame labels the target's v axis the other way: left-handed, calibrated mirrored.
  const calib::StereoRig rig = tangential_rig();
  calib::Point3List user;
  for (const auto& X : calib::paper_target().points()) user.emplace_back(X.x(), -X.y(), X.z());
  const auto r = stationctl("calibrate --points " + csv({&rig.left, &rig.right}, user) +
                            " --model auto --image-size 1280x1024 --json");
  ASSERT_EQ(r.status, 0) << test_support::describe(r);
  const json j = test_support::stdout_json(r.out, r.err);
  EXPECT_EQ(j.value("world_frame", ""), "left-handed");
  const json chosen = check_model_selection(j, "loo_rms_mm");
  EXPECT_THAT(terms_text(chosen["terms"]), HasSubstr("p1,p2"));
  EXPECT_LT(chosen.value("loo_rms_mm", 1e9), kLooRmsMm);
}

TEST_F(CalibrateAuto, OneCameraIsChosenByReprojection) {
  const calib::StereoRig rig = tangential_rig();
  const auto r =
      stationctl("calibrate --points " + csv({&rig.left}, calib::paper_target().points()) +
                 " --model auto --fix-skew --json");
  ASSERT_EQ(r.status, 0) << test_support::describe(r);
  const json j = test_support::stdout_json(r.out, r.err);
  check_model_selection(j, "loo_rms_px");
  EXPECT_TRUE(j["options"].value("fix_skew", false));  // the other options are kept
}

TEST_F(CalibrateAuto, WithTermsIsAUsageError) {
  const calib::StereoRig rig = tangential_rig();
  const auto r = stationctl("calibrate --points " +
                            csv({&rig.left, &rig.right}, calib::paper_target().points()) +
                            " --model auto --terms k1");
  EXPECT_EQ(r.status, kExitUsage) << test_support::describe(r);
  EXPECT_THAT(r.err, HasSubstr("--model auto and --terms do not go together"));
  EXPECT_THAT(r.err, HasSubstr("leave out --terms"));
  EXPECT_THAT(r.out, Not(HasSubstr("model choice")));  // refused before any work
}

TEST_F(CalibrateAuto, EveryCandidateFailingNamesTheFileAndWhatToDo) {
  // Six points: every calibration without one of them has five, too few.
  const calib::StereoRig rig = tangential_rig();
  const calib::Point3List all = calib::paper_target().points();
  calib::Point3List six;
  for (int i : {0, 5, 27, 60, 66, 93}) six.push_back(all[i]);
  const std::string name = dir_.file("six.csv");
  test_support::write_text(name,
                           test_support::correspondence_csv({&rig.left, &rig.right}, six, six));
  const auto r =
      stationctl("calibrate --points " + test_support::shell_quote(name) + " --model auto");
  EXPECT_EQ(r.status, kExitUsage) << test_support::describe(r);
  EXPECT_THAT(r.err, HasSubstr(name + ": --model auto: no distortion model candidate"));
  EXPECT_THAT(r.err, HasSubstr("brown k1,k2,p1,p2: "));
  EXPECT_THAT(r.err, HasSubstr("give --model and --terms yourself"));
}

TEST(CalibrateAutoHelp, HelpNamesAuto) {
  const auto r = stationctl("calibrate --help");
  EXPECT_EQ(r.status, 0);
  EXPECT_THAT(r.out, HasSubstr("or auto: the candidate with the smallest leave-one-out error"));
  EXPECT_THAT(r.out, HasSubstr("not with --model auto"));
}

}  // namespace
}  // namespace station::daemon
