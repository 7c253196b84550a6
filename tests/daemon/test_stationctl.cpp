// stationctl calibrate and triangulate, run as a program on synthetic CSVs of the paper's rig.
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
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

// Limits, stated up front.
constexpr double kNoiseFreeRmsPx = 1e-6;     // noise-free data with the true model
constexpr double kFocalRelTolerance = 1e-3;  // fx within 0.1 % of the truth, noise-free
constexpr double kNoisePx = 0.05;            // per-coordinate Gaussian noise where noisy
constexpr double kNoisyRmsPx = 0.1;          // RMS for that noise (expected ~0.07)
constexpr double kNoisyBaselineMm = 0.5;     // baseline error for that noise
constexpr double kTriangulationMm = 1e-6;    // noise-free triangulation
constexpr double kEndToEndMm = 1e-3;         // calibrate, save, load, triangulate, noise-free

const std::string kBinary = STATION_BINARY_DIR "/daemon/stationctl";

using CtlRun = test_support::CommandResult;

using test_support::number;

class Stationctl : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = std::make_unique<test_support::TempDir>("stationctl_test");
  }
  static void TearDownTestSuite() { dir_.reset(); }

  static std::string path(const std::string& name) { return dir_->file(name); }

  // Runs stationctl with `args` (already shell-quoted where needed). A signal (a crash) leaves
  // status -1, which every test treats as a failure.
  static CtlRun stationctl(const std::string& args) {
    return test_support::run_command(test_support::shell_quote(kBinary) + " " + args);
  }

  static json parse_json(const CtlRun& r) { return test_support::stdout_json(r.out, r.err); }

  static std::string write(const std::string& name, const std::string& text) {
    test_support::write_text(path(name), text);
    return path(name);
  }

  // X,Y,Z,u,v (one camera) or X,Y,Z,uL,vL,uR,vR, with seeded Gaussian noise of sigma_px.
  static std::string write_points(const std::string& name,
                                  const std::vector<const calib::Camera*>& cameras,
                                  const calib::Point3List& world, double sigma_px = 0.0,
                                  unsigned seed = 1) {
    return write(name, test_support::correspondence_csv(cameras, world, world, sigma_px, seed));
  }

  static calib::Point3List target() { return calib::paper_target().points(); }

  static std::unique_ptr<test_support::TempDir> dir_;
};

std::unique_ptr<test_support::TempDir> Stationctl::dir_;

void expect_keys(const json& j, const std::vector<std::string>& keys) {
  for (const auto& k : keys) EXPECT_TRUE(j.contains(k)) << "missing key " << k << " in " << j;
}

void expect_camera_shape(const json& cam, size_t dist_size) {
  expect_keys(cam, {"name",     "image_size", "model",        "fx",        "fy",
                    "skew",     "cx",         "cy",           "dist",      "R",
                    "t",        "center",     "rms_px",       "n_points",  "std",
                    "outliers", "sigma_px",   "n_parameters", "converged", "iterations"});
  ASSERT_EQ(cam["image_size"].size(), 2u);
  ASSERT_EQ(cam["dist"].size(), dist_size);
  ASSERT_EQ(cam["R"].size(), 3u);
  for (const auto& row : cam["R"]) ASSERT_EQ(row.size(), 3u);
  ASSERT_EQ(cam["t"].size(), 3u);
  ASSERT_EQ(cam["center"].size(), 3u);
  expect_keys(cam["std"], {"fx", "fy", "skew", "cx", "cy", "dist"});
  ASSERT_EQ(cam["std"]["dist"].size(), dist_size);
  EXPECT_TRUE(cam["outliers"].is_array());
}

// The camera centre -R^T t, from the JSON, against a camera.
void expect_center_near(const json& cam, const calib::Camera& truth, double tol_mm) {
  const Eigen::Vector3d c = truth.pose.center();
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(cam["center"][i].get<double>(), c[i], tol_mm);
}

TEST_F(Stationctl, MonoJsonNoiseFreePaperModel) {
  const calib::StereoRig rig = calib::paper_rig();
  const std::string csv = write_points("mono.csv", {&rig.left}, target());
  const CtlRun r =
      stationctl("calibrate --points '" + csv + "' --model paper --image-size 1280x1024 --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const json j = parse_json(r);
  ASSERT_TRUE(j.contains("cameras"));
  EXPECT_FALSE(j.contains("stereo"));
  ASSERT_EQ(j["cameras"].size(), 1u);
  const json& cam = j["cameras"][0];
  expect_camera_shape(cam, 2);
  EXPECT_EQ(cam["name"], "camera");
  EXPECT_EQ(cam["model"], "paper");
  EXPECT_EQ(cam["image_size"], json::array({1280, 1024}));
  EXPECT_EQ(cam["n_points"], 120);
  EXPECT_EQ(cam["n_parameters"], 13);  // 5 intrinsics, 2 distortion terms, 6 pose
  EXPECT_EQ(cam["converged"], true);
  EXPECT_GT(cam["iterations"].get<int>(), 0);
  EXPECT_LT(cam["rms_px"].get<double>(), kNoiseFreeRmsPx);
  const calib::Intrinsics& k = rig.left.intrinsics;
  EXPECT_NEAR(cam["fx"].get<double>(), k.fx, kFocalRelTolerance * k.fx);
  EXPECT_NEAR(cam["fy"].get<double>(), k.fy, kFocalRelTolerance * k.fy);
  EXPECT_NEAR(cam["cx"].get<double>(), k.cx, 0.5);
  EXPECT_NEAR(cam["dist"][0].get<double>(), rig.left.dist[0], 1e-11);
  expect_center_near(cam, rig.left, 0.1);
  EXPECT_TRUE(cam["outliers"].empty());
  // No noise: the residual sigma is ~0 and so are the standard deviations, but they exist.
  EXPECT_TRUE(cam["std"]["fx"].is_number());
  EXPECT_EQ(r.err, "");  // JSON mode: nothing on stderr for a clean run
}

TEST_F(Stationctl, StereoJsonNoisyPaperModel) {
  const calib::StereoRig rig = calib::paper_rig();
  const calib::RigGeometry truth = calib::rig_geometry(rig.left, rig.right);
  const std::string csv =
      write_points("stereo_noisy.csv", {&rig.left, &rig.right}, target(), kNoisePx, 42);
  const CtlRun r = stationctl("calibrate --points '" + csv +
                              "' --model paper --image-size 1280x1024 --target-id paper --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const json j = parse_json(r);
  ASSERT_EQ(j["cameras"].size(), 2u);
  EXPECT_EQ(j["cameras"][0]["name"], "left");
  EXPECT_EQ(j["cameras"][1]["name"], "right");
  for (const auto& cam : j["cameras"]) {
    expect_camera_shape(cam, 2);
    EXPECT_LT(cam["rms_px"].get<double>(), kNoisyRmsPx);
    EXPECT_GT(cam["rms_px"].get<double>(), 0.5 * kNoisePx);
    // With noise the standard deviations are positive and small against the value.
    EXPECT_GT(cam["std"]["fx"].get<double>(), 0.0);
    EXPECT_LT(cam["std"]["fx"].get<double>(), 0.01 * cam["fx"].get<double>());
  }
  EXPECT_NEAR(j["cameras"][0]["fx"].get<double>(), rig.left.intrinsics.fx,
              0.01 * rig.left.intrinsics.fx);
  ASSERT_TRUE(j.contains("stereo"));
  const json& s = j["stereo"];
  expect_keys(s, {"baseline_mm", "R", "t", "epipolar_rms_px", "convergence_deg"});
  EXPECT_NEAR(s["baseline_mm"].get<double>(), truth.baseline_mm, kNoisyBaselineMm);
  EXPECT_NEAR(s["convergence_deg"].get<double>(), truth.convergence_deg, 0.2);
  EXPECT_LT(s["epipolar_rms_px"].get<double>(), kNoisyRmsPx);
  EXPECT_EQ(s["R"].size(), 3u);
  EXPECT_EQ(s["t"].size(), 3u);
  EXPECT_EQ(j["target_id"], "paper");
}

TEST_F(Stationctl, StereoDefaultBrownModel) {
  const calib::StereoRig rig = calib::paper_rig();
  const std::string csv = write_points("stereo.csv", {&rig.left, &rig.right}, target());
  const CtlRun r = stationctl("calibrate --points '" + csv + "' --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const json j = parse_json(r);
  ASSERT_EQ(j["cameras"].size(), 2u);
  for (const auto& cam : j["cameras"]) {
    expect_camera_shape(cam, 5);
    EXPECT_EQ(cam["model"], "brown");
    EXPECT_EQ(cam["image_size"], json::array({0, 0}));  // no --image-size: unknown
    EXPECT_EQ(cam["dist"][2], 0.0);                     // p1, p2, k3 not estimated by default
    EXPECT_EQ(cam["dist"][4], 0.0);
    // Brown's radial terms approximate the paper's per-axis model to a fraction of a pixel.
    EXPECT_LT(cam["rms_px"].get<double>(), 0.5);
  }
  EXPECT_NEAR(j["stereo"]["baseline_mm"].get<double>(),
              calib::rig_geometry(rig.left, rig.right).baseline_mm, 2.0);
}

TEST_F(Stationctl, TermsOptions) {
  const calib::StereoRig rig = calib::paper_rig();
  const std::string csv = write_points("terms.csv", {&rig.left}, target(), kNoisePx, 3);
  for (const std::string terms : {"''", "none", "NONE"}) {
    const CtlRun r = stationctl("calibrate --points '" + csv + "' --terms " + terms + " --json");
    ASSERT_EQ(r.status, 0) << terms << ": " << r.err;
    const json cam = parse_json(r)["cameras"][0];
    EXPECT_EQ(cam["n_parameters"], 11) << terms;
    for (const auto& d : cam["dist"]) EXPECT_EQ(d, 0.0);
  }
  const CtlRun all = stationctl("calibrate --points '" + csv +
                                "' --terms 'k1, k2,p1,p2,k3' --fix-skew --equal-focal --loss huber "
                                "--loss-scale 2 --json");
  ASSERT_EQ(all.status, 0) << all.err;
  const json cam = parse_json(all)["cameras"][0];
  EXPECT_EQ(cam["n_parameters"], 6 + 3 + 5);  // pose, fx cx cy, five terms
  EXPECT_EQ(cam["skew"], 0.0);
  EXPECT_EQ(cam["fx"], cam["fy"]);
  const CtlRun none = stationctl("calibrate --points '" + csv + "' --model none --json");
  ASSERT_EQ(none.status, 0) << none.err;
  EXPECT_EQ(parse_json(none)["cameras"][0]["dist"].size(), 0u);
}

TEST_F(Stationctl, TextReportAndOutlierNote) {
  const calib::StereoRig rig = calib::paper_rig();
  calib::Point3List world = target();
  std::string csv = write_points("outlier.csv", {&rig.left, &rig.right}, world);
  // Noise of kNoisePx standard deviation but bounded (uniform): a Gaussian sample past 3 sigma
  // would be a second, natural outlier, and whether one lands just above or just below the line
  // depends on the compiler's rounding (seen between the GCC and the Clang tree). Then point 17
  // (file line 19: header on line 1) moved by 5 px in the left image.
  std::vector<std::string> lines;
  {
    std::ifstream in(csv);
    for (std::string l; std::getline(in, l);) lines.push_back(l);
  }
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> noise(-std::sqrt(3.0) * kNoisePx,
                                               std::sqrt(3.0) * kNoisePx);
  for (std::size_t i = 1; i < lines.size(); ++i) {
    std::istringstream row(lines[i]);
    std::vector<double> v;
    for (std::string f; std::getline(row, f, ',');) v.push_back(std::stod(f));
    for (std::size_t k = 3; k < v.size(); ++k) v[k] += noise(rng);
    if (i == 18) v[3] += 5.0;
    std::string s;
    for (double x : v) s += (s.empty() ? "" : ",") + number(x);
    lines[i] = s;
  }
  std::string text;
  for (const auto& l : lines) text += l + "\n";
  csv = write("outlier.csv", text);

  const CtlRun r = stationctl("calibrate --points '" + csv + "' --model paper");
  ASSERT_EQ(r.status, 0) << r.err;
  for (const char* s :
       {"camera left", "camera right", "fx", "±", "RMS error", "120 points", "outliers",
        "point   17 (line 19)", "baseline", "epipolar RMS", "image size   unknown"}) {
    EXPECT_THAT(r.out, HasSubstr(s));
  }
  EXPECT_THAT(r.err, HasSubstr("stationctl: note: camera left: 1 outlier, point 17 (line 19)"));
  EXPECT_THAT(r.err, HasSubstr("--image-size"));

  const CtlRun j = stationctl("calibrate --points '" + csv + "' --model paper --json");
  ASSERT_EQ(j.status, 0) << j.err;
  const json out = parse_json(j);
  ASSERT_EQ(out["cameras"][0]["outliers"].size(), 1u);
  EXPECT_EQ(out["cameras"][0]["outliers"][0], 17);
  ASSERT_EQ(out["cameras"][0]["outlier_details"].size(), 1u);
  const json& o = out["cameras"][0]["outlier_details"][0];
  EXPECT_EQ(o["index"], 17);
  EXPECT_EQ(o["line"], 19);
  EXPECT_NEAR(o["residual_px"].get<double>(), 5.0, 0.5);
  EXPECT_TRUE(out["cameras"][1]["outliers"].empty());
}

TEST_F(Stationctl, OutWritesALoadableFile) {
  const calib::StereoRig rig = calib::paper_rig();
  const std::string csv = write_points("save.csv", {&rig.left, &rig.right}, target());
  const std::string yaml = path("calib.yaml");
  const CtlRun r = stationctl("calibrate --points '" + csv +
                              "' --model paper --image-size 1280x1024 "
                              "--target-id paper-two-plane-dots --out '" +
                              yaml + "' --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const json j = parse_json(r);
  EXPECT_EQ(j["saved_to"], yaml);
  const calib::CalibrationData data = calib::load_calibration(yaml);
  ASSERT_EQ(data.cameras.size(), 2u);
  const calib::CameraRecord* left = data.find("left");
  ASSERT_NE(left, nullptr);
  ASSERT_NE(data.find("right"), nullptr);
  EXPECT_DOUBLE_EQ(left->camera.intrinsics.fx, j["cameras"][0]["fx"].get<double>());
  EXPECT_EQ(left->camera.image_size.width, 1280);
  EXPECT_EQ(left->n_points, 120);
  EXPECT_EQ(data.target_id, "paper-two-plane-dots");
  ASSERT_TRUE(data.rig.has_value());
  EXPECT_NEAR(data.rig->baseline_mm, j["stereo"]["baseline_mm"].get<double>(), 1e-9);

  // End to end: triangulate the target through the saved file.
  std::ostringstream pairs;
  const calib::Point3List world = target();
  for (const auto& X : world) {
    const Eigen::Vector2d l = *rig.left.project(X);
    const Eigen::Vector2d rr = *rig.right.project(X);
    pairs << number(l.x()) << "," << number(l.y()) << "," << number(rr.x()) << "," << number(rr.y())
          << "\n";
  }
  const std::string pairs_csv = write("target_pairs.csv", pairs.str());
  const CtlRun t =
      stationctl("triangulate --calib '" + yaml + "' --points '" + pairs_csv + "' --json");
  ASSERT_EQ(t.status, 0) << t.err;
  const json tj = parse_json(t);
  ASSERT_EQ(tj["points"].size(), world.size());
  for (size_t i = 0; i < world.size(); ++i) {
    const json& p = tj["points"][i];
    ASSERT_EQ(p["valid"], true);
    EXPECT_NEAR(p["X"].get<double>(), world[i].x(), kEndToEndMm);
    EXPECT_NEAR(p["Y"].get<double>(), world[i].y(), kEndToEndMm);
    EXPECT_NEAR(p["Z"].get<double>(), world[i].z(), kEndToEndMm);
  }
}

TEST_F(Stationctl, TriangulateKnownPointsBothMethods) {
  // The true rig in a calibration file; the pixels come from the cameras as loaded back, so
  // that the check is of triangulation and not of the file's number format.
  const calib::StereoRig rig = calib::paper_rig();
  calib::CalibrationData data;
  for (const calib::Camera* cam : {&rig.left, &rig.right}) {
    calib::CameraRecord rec;
    rec.camera = *cam;
    rec.n_points = 120;
    data.cameras.push_back(rec);
  }
  data.rig = calib::rig_geometry(rig.left, rig.right);
  data.target_id = "paper-two-plane-dots";
  const std::string yaml = path("truth.yaml");
  calib::save_calibration(yaml, data);
  const calib::CalibrationData loaded = calib::load_calibration(yaml);
  const calib::Camera& left = loaded.find("left")->camera;
  const calib::Camera& right = loaded.find("right")->camera;

  // Points through the working volume in front of both cameras, not only on the target.
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> coord(0.0, 200.0);
  calib::Point3List world;
  std::ostringstream csv;
  csv << "uL,vL,uR,vR\n";
  while (world.size() < 50) {
    const Eigen::Vector3d X(coord(rng), coord(rng), coord(rng) * 0.75);
    const auto l = left.project(X);
    const auto r = right.project(X);
    if (!l || !r) continue;
    world.push_back(X);
    csv << number(l->x()) << ", " << number(l->y()) << ", " << number(r->x()) << ", "
        << number(r->y()) << "\r\n";
  }
  const std::string pairs = write("pairs.csv", csv.str());
  for (const std::string method : {"linear", "optimal"}) {
    const CtlRun r = stationctl("triangulate --calib '" + yaml + "' --points '" + pairs +
                                "' --method " + method + " --json");
    ASSERT_EQ(r.status, 0) << r.err;
    const json j = parse_json(r);
    expect_keys(j, {"method", "points", "rms_error_px"});
    EXPECT_EQ(j["method"], method);
    ASSERT_EQ(j["points"].size(), world.size());
    EXPECT_LT(j["rms_error_px"].get<double>(), 1e-6);
    for (size_t i = 0; i < world.size(); ++i) {
      const json& p = j["points"][i];
      expect_keys(p, {"index", "X", "Y", "Z", "error_left_px", "error_right_px", "valid"});
      EXPECT_EQ(p["index"], i);
      ASSERT_EQ(p["valid"], true) << method << " point " << i;
      EXPECT_NEAR(p["X"].get<double>(), world[i].x(), kTriangulationMm) << method << " " << i;
      EXPECT_NEAR(p["Y"].get<double>(), world[i].y(), kTriangulationMm) << method << " " << i;
      EXPECT_NEAR(p["Z"].get<double>(), world[i].z(), kTriangulationMm) << method << " " << i;
    }
  }
  // The default method is optimal, and the text form is a table.
  const CtlRun text = stationctl("triangulate --calib '" + yaml + "' --points '" + pairs + "'");
  ASSERT_EQ(text.status, 0) << text.err;
  EXPECT_THAT(text.out, HasSubstr("X (mm)"));
  EXPECT_THAT(text.out, HasSubstr("over 50 of 50 points (optimal)"));
}

TEST_F(Stationctl, TriangulateNeedsAStereoCalibration) {
  const calib::StereoRig rig = calib::paper_rig();
  const std::string csv = write_points("mono_for_file.csv", {&rig.left}, target());
  const std::string yaml = path("mono.yaml");
  const CtlRun c = stationctl("calibrate --points '" + csv + "' --image-size 1280x1024 --out '" +
                              yaml + "' --json");
  ASSERT_EQ(c.status, 0) << c.err;
  const std::string pairs = write("one_pair.csv", "600,500,580,520\n");
  const CtlRun r = stationctl("triangulate --calib '" + yaml + "' --points '" + pairs + "'");
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("stationctl: " + yaml));
  EXPECT_THAT(r.err, HasSubstr("'left' and 'right'"));
  EXPECT_EQ(r.out, "");

  const CtlRun missing =
      stationctl("triangulate --calib '" + path("nope.yaml") + "' --points '" + pairs + "'");
  EXPECT_EQ(missing.status, 2) << missing.err;
  EXPECT_THAT(missing.err, HasSubstr("nope.yaml"));
  const CtlRun method =
      stationctl("triangulate --calib '" + yaml + "' --points '" + pairs + "' --method best");
  EXPECT_EQ(method.status, 2);
  EXPECT_THAT(method.err, HasSubstr("--method"));
}

// Every user-causable error: exit status 2, "stationctl: " and the file (and line) named.
TEST_F(Stationctl, BadInputExitsTwoNamingFileAndLine) {
  struct Case {
    std::string args;
    std::vector<std::string> expected;
  };
  const calib::StereoRig rig = calib::paper_rig();
  const calib::Point3List world = target();
  const std::string good = write_points("good.csv", {&rig.left}, world);
  const std::string missing = path("missing.csv");
  const std::string bad_number = write("bad_number.csv", "X,Y,Z,u,v\n1,2,3,4,5\n1,abc,3,4,5\n");
  const std::string columns = write("columns.csv", "1,2,3,4,5\n1,2,3,4\n");
  const std::string first_columns = write("first_columns.csv", "# c\n1,2,3,4\n");
  // Five points from both planes: too few whatever their geometry.
  const std::string few =
      write_points("few.csv", {&rig.left}, {world[0], world[9], world[59], world[60], world[119]});
  const std::string coplanar = write_points("coplanar.csv", {&rig.left},
                                            calib::Point3List(world.begin(), world.begin() + 60));
  const std::string empty = write("empty.csv", "# nothing\n\n");
  calib::Point3List dup = world;
  dup[30] = dup[10];
  const std::string duplicate = write_points("dup.csv", {&rig.left}, dup);

  const std::vector<Case> cases = {
      {"calibrate --points '" + missing + "'", {missing, "does not exist"}},
      {"calibrate --points '" + bad_number + "'",
       {bad_number + ":3: 'abc' in column 2 is not a number"}},
      {"calibrate --points '" + columns + "'", {columns + ":2: expected 5 columns", "got 4"}},
      {"calibrate --points '" + first_columns + "'",
       {first_columns + ":2: expected 5 or 7 columns (X,Y,Z,u,v or X,Y,Z,uL,vL,uR,vR), got 4"}},
      {"calibrate --points '" + few + "'", {few + ": ", "at least 6"}},
      {"calibrate --points '" + coplanar + "'", {coplanar + ": ", "coplanar"}},
      {"calibrate --points '" + empty + "'", {empty + ": no data rows"}},
      {"calibrate --points '" + duplicate + "'", {duplicate + ": ", "(line 12)", "(line 32)"}},
      {"calibrate --points '" + good + "' --model fisheye", {"--model", "'fisheye'"}},
      {"calibrate --points '" + good + "' --terms k9", {"--terms", "'k9'"}},
      {"calibrate --points '" + good + "' --terms k1,,k2", {"--terms", "empty term"}},
      {"calibrate --points '" + good + "' --terms k1,k1", {"--terms", "twice"}},
      {"calibrate --points '" + good + "' --model paper --terms p1", {"--terms", "'p1'"}},
      {"calibrate --points '" + good + "' --model none --terms k1", {"--terms", "'k1'"}},
      {"calibrate --points '" + good + "' --loss l1", {"--loss", "'l1'"}},
      {"calibrate --points '" + good + "' --loss-scale -1", {"--loss-scale"}},
      {"calibrate --points '" + good + "' --loss-scale abc", {"--loss-scale"}},
      {"calibrate --points '" + good + "' --image-size 1280", {"--image-size '1280'", "WxH"}},
      {"calibrate --points '" + good + "' --image-size 1280x", {"--image-size"}},
      {"calibrate --points '" + good + "' --image-size x1024", {"--image-size"}},
      {"calibrate --points '" + good + "' --image-size axb", {"--image-size"}},
      {"calibrate --points '" + good + "' --image-size 0x1024", {"--image-size"}},
      {"calibrate --points '" + good + "' --image-size=-5x3", {"--image-size"}},
      {"calibrate --points '" + good + "' --image-size 1280x1024x3", {"--image-size"}},
      {"calibrate --points '" + good + "' --image-size '1280 x 1024'", {"--image-size"}},
      {"calibrate --points '" + good + "' --image-size 99999999999x2", {"--image-size"}},
      {"calibrate --points '" + good + "' --out '" + path("no_dir/calib.yaml") + "'",
       {"no_dir/calib.yaml"}},
      {"calibrate --model brown", {"--model", "--points", "stationd"}},
      {"measure --axis 0,1,0", {"--axis", "--calib"}},
      {"calibrate --points '" + good + "' --bogus", {"--bogus"}},
      {"", {"stationctl: "}},
      {"frobnicate", {"frobnicate"}},
      {"triangulate --points '" + good + "'", {"--calib"}},
  };
  for (const auto& c : cases) {
    const CtlRun r = stationctl(c.args);
    EXPECT_EQ(r.status, 2) << c.args << "\n" << r.err;
    EXPECT_THAT(r.err, ::testing::StartsWith("stationctl: ")) << c.args;
    for (const auto& e : c.expected) EXPECT_THAT(r.err, HasSubstr(e)) << c.args;
    EXPECT_EQ(r.out, "") << c.args;
  }
}

TEST_F(Stationctl, GarbageNeverCrashes) {
  std::mt19937_64 rng(5);
  std::uniform_int_distribution<int> byte(0, 255);
  const char* alphabet = "0123456789.,-+eE \n#xXnaif";
  std::uniform_int_distribution<int> pick(0, 24);
  for (int k = 0; k < 20; ++k) {
    std::string text;
    for (int i = 0; i < 400; ++i) {
      text += k % 2 == 0 ? static_cast<char>(byte(rng)) : alphabet[pick(rng)];
    }
    const std::string file = write("garbage.csv", text);
    for (const char* command : {"calibrate --points", "triangulate --calib"}) {
      const CtlRun r = stationctl(std::string(command) + " '" + file + "'" +
                                  (command[0] == 't' ? " --points '" + file + "'" : ""));
      EXPECT_EQ(r.status, 2) << command << " on garbage " << k << "\n" << r.err;
    }
  }
}

TEST_F(Stationctl, HelpAndVersion) {
  const CtlRun help = stationctl("--help");
  EXPECT_EQ(help.status, 0);
  EXPECT_THAT(help.out, HasSubstr("calibrate"));
  EXPECT_THAT(help.out, HasSubstr("triangulate"));
  const CtlRun sub = stationctl("calibrate --help");
  EXPECT_EQ(sub.status, 0);
  EXPECT_THAT(sub.out, HasSubstr("--points"));
  EXPECT_THAT(sub.out, HasSubstr("--image-size"));
  const CtlRun version = stationctl("--version");
  EXPECT_EQ(version.status, 0);
  EXPECT_THAT(version.out, HasSubstr(STATION_VERSION));
}

// Without --points or --images, calibrate (and without --calib/--images, measure) asks the
// running stationd; with no daemon at the socket, the message says so and names the offline forms.
TEST_F(Stationctl, OnlineFormsWithoutADaemonSayWhatToDo) {
  const std::string socket = ::testing::TempDir() + "/no_stationd_" + std::to_string(getpid());
  for (const std::string command : {"calibrate", "measure", "status", "reload", "snapshot"}) {
    const CtlRun r = stationctl(command + " --socket '" + socket + "'");
    EXPECT_EQ(r.status, 1) << command << "\n" << r.err;
    EXPECT_THAT(r.err, HasSubstr("cannot connect to stationd at " + socket)) << command;
    EXPECT_THAT(r.err, HasSubstr("is stationd running?")) << command;
  }
  EXPECT_THAT(stationctl("calibrate --socket '" + socket + "'").err, HasSubstr("--points"));
  EXPECT_THAT(stationctl("measure --socket '" + socket + "'").err, HasSubstr("--calib"));
}

}  // namespace
}  // namespace station::daemon

namespace station {
namespace {

// --loo: each point predicted by a calibration without it. With 0.1 px RMS noise on the paper rig
// the leave-one-out reprojection error is about the noise (0.1 px) and the triangulated error
// about 0.1 mm (1.3 mm of depth per px of disparity at 600 mm).
TEST(StationctlLoo, StereoLeaveOneOutFigures) {
  const std::string dir = ::testing::TempDir() + "/stationctl_loo_" + std::to_string(getpid());
  std::filesystem::create_directories(dir);
  const std::string csv = dir + "/points.csv";
  {
    std::ofstream f(csv);
    const calib::StereoRig rig = calib::paper_rig();
    std::mt19937_64 rng(4);
    std::normal_distribution<double> n(0.0, 0.1 / std::sqrt(2.0));
    f.precision(17);
    for (const auto& X : calib::paper_target().points()) {
      const auto l = rig.left.project(X).value(), r = rig.right.project(X).value();
      f << X.x() << ',' << X.y() << ',' << X.z() << ',' << l.x() + n(rng) << ',' << l.y() + n(rng)
        << ',' << r.x() + n(rng) << ',' << r.y() + n(rng) << '\n';
    }
  }
  const std::string cmd = std::string(STATION_BINARY_DIR) +
                          "/daemon/stationctl calibrate --points '" + csv +
                          "' --model paper --loo --json 2>/dev/null";
  const test_support::CommandResult run = test_support::run_command(cmd);
  ASSERT_EQ(run.status, 0) << test_support::describe(run);
  const auto j = nlohmann::json::parse(run.out);
  const auto& loo = j.at("leave_one_out");
  ASSERT_EQ(loo.at("rms_px").size(), 2u);
  for (const auto& v : loo.at("rms_px")) {
    EXPECT_GT(v.get<double>(), 0.08);
    EXPECT_LT(v.get<double>(), 0.13);
  }
  EXPECT_GT(loo.at("rms_mm").get<double>(), 0.03);
  EXPECT_LT(loo.at("rms_mm").get<double>(), 0.15);
  EXPECT_EQ(loo.at("error_mm").size(), 120u);
  EXPECT_EQ(loo.at("failed"), 0);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace station
