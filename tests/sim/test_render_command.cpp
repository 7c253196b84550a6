// `station-sim render`: the files it writes, their ground truth and calibration, and its errors.
#include <sys/wait.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <numbers>
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "calib/calib_file.h"
#include "calib/stereo.h"
#include "calib/target_file.h"
#include "sim/error.h"
#include "sim/render_command.h"
#include "sim/rig_file.h"
#include "tests/support/files.h"
#include "tests/support/run_command.h"

namespace station::sim {
namespace {

using test_support::TempDir;
using ::testing::HasSubstr;

nlohmann::json read_json(const std::string& path) {
  return nlohmann::json::parse(test_support::read_text(path));
}

Eigen::Vector2d uv(const nlohmann::json& j) { return {j[0].get<double>(), j[1].get<double>()}; }
Eigen::Vector3d xyz(const nlohmann::json& j) {
  return {j[0].get<double>(), j[1].get<double>(), j[2].get<double>()};
}

// The calibration file holds the rig's cameras exactly (17 significant digits).
void expect_calibration_is_the_rig(const std::string& path, const SimRig& rig) {
  const calib::CalibrationData data = calib::load_calibration(path);
  ASSERT_EQ(data.cameras.size(), 2u);
  for (int k = 0; k < 2; ++k) {
    const calib::Camera& got = data.cameras[k].camera;
    const calib::Camera& want = k == 0 ? rig.left.camera : rig.right.camera;
    EXPECT_EQ(got.name, k == 0 ? "left" : "right");
    EXPECT_EQ(got.image_size.width, want.image_size.width);
    EXPECT_EQ(got.image_size.height, want.image_size.height);
    EXPECT_EQ(got.model, want.model);
    EXPECT_LT((got.intrinsics.matrix() - want.intrinsics.matrix()).norm(), 1e-12);
    for (int i = 0; i < calib::distortion_size(want.model); ++i) {
      EXPECT_EQ(got.dist[i], want.dist[i]);
    }
    EXPECT_LT((got.pose.R - want.pose.R).norm(), 1e-15);
    EXPECT_LT((got.pose.t - want.pose.t).norm(), 1e-12);
    EXPECT_EQ(data.cameras[k].rms_px, 0.0);
  }
  ASSERT_TRUE(data.rig.has_value());
  const calib::RigGeometry g = calib::rig_geometry(rig.left.camera, rig.right.camera);
  EXPECT_NEAR(data.rig->baseline_mm, g.baseline_mm, 1e-9);
  EXPECT_LT((data.rig->R - g.R).norm(), 1e-12);
}

TEST(RenderCommand, TargetWritesImagesTruthCalibrationAndTarget) {
  const TempDir dir("cmd-target");
  RenderRequest r;
  r.scene = SceneKind::kTarget;
  r.out_dir = dir.file("out");
  const RenderReport report = run_render(r);
  EXPECT_EQ(report.files.size(), 5u);
  EXPECT_EQ(report.left_points, 120);
  EXPECT_EQ(report.right_points, 120);
  for (const char* name : {"left.png", "right.png"}) {
    const cv::Mat image = cv::imread(dir.file(std::string("out/") + name), cv::IMREAD_UNCHANGED);
    EXPECT_EQ(image.type(), CV_8UC1);
    EXPECT_EQ(image.cols, 1280);
    EXPECT_EQ(image.rows, 1024);
  }
  const SimRig rig = default_rig();
  expect_calibration_is_the_rig(dir.file("out/calib.yaml"), rig);
  const calib::Target target = calib::load_target(dir.file("out/target.yaml"));
  EXPECT_EQ(target.points(), calib::paper_target().points());

  const nlohmann::json truth = read_json(dir.file("out/truth.json"));
  EXPECT_EQ(truth["scene"], "target");
  EXPECT_EQ(truth["target"]["id"], target.id);
  EXPECT_EQ(truth["rig"]["left"]["sensor"]["bit_depth"], 8);
  EXPECT_EQ(truth["noise"]["noise_scale"], 1.0);
  ASSERT_EQ(truth["points"].size(), 120u);
  const auto points = target.points();
  for (const auto& p : truth["points"]) {
    const int id = p["id"];
    const Eigen::Vector3d X(p["X"].get<double>(), p["Y"].get<double>(), p["Z"].get<double>());
    EXPECT_EQ(X, points[id]);
    EXPECT_TRUE(p["plane"] == "floor" || p["plane"] == "wall");
    EXPECT_LT((uv(p["left"]) - *rig.left.camera.project(X)).norm(), 1e-9);
    EXPECT_LT((uv(p["right"]) - *rig.right.camera.project(X)).norm(), 1e-9);
    // The area centroid of the dot's image: a few hundredths of a pixel from the centre.
    EXPECT_LT((uv(p["left_centroid"]) - uv(p["left"])).norm(), 0.1);
  }
}

TEST(RenderCommand, CylinderWritesOnAndOffFramesAndTheStripe) {
  const TempDir dir("cmd-cylinder");
  RenderRequest r;
  r.scene = SceneKind::kCylinder;
  r.diameter_mm = 80.0;
  r.laser_tilt_deg = 10.0;
  r.out_dir = dir.file("out");
  const RenderReport report = run_render(r);
  EXPECT_EQ(report.files.size(), 6u);
  for (const char* name : {"left.png", "right.png", "left_off.png", "right_off.png"}) {
    EXPECT_TRUE(std::filesystem::exists(dir.file(std::string("out/") + name))) << name;
  }
  const SimRig rig = default_rig();
  expect_calibration_is_the_rig(dir.file("out/calib.yaml"), rig);
  const nlohmann::json truth = read_json(dir.file("out/truth.json"));
  EXPECT_EQ(truth["scene"], "cylinder");
  EXPECT_EQ(truth["diameter_mm"], 80.0);
  EXPECT_EQ(truth["laser_plane"]["tilt_deg"], 10.0);
  EXPECT_NEAR(truth["section"]["major_axis_mm"].get<double>(),
              80.0 / std::cos(10.0 * std::numbers::pi / 180.0), 1e-9);
  EXPECT_GT(truth["lit_arc_deg"].get<double>(), 120.0);
  const auto& left = truth["stripe"]["left"];
  const auto& right = truth["stripe"]["right"];
  const auto& pts = truth["points_3d"];
  ASSERT_GT(pts.size(), 1000u);
  ASSERT_EQ(left.size(), pts.size());
  ASSERT_EQ(right.size(), pts.size());
  const Eigen::Vector3d a = xyz(truth["axis"]["direction"]);
  const Eigen::Vector3d A = xyz(truth["axis"]["point"]);
  const Eigen::Vector3d n = xyz(truth["laser_plane"]["normal"]);
  const Eigen::Vector3d S = xyz(truth["laser_plane"]["point"]);
  for (size_t i = 0; i < pts.size(); i += 50) {
    const Eigen::Vector3d X = xyz(pts[i]);
    EXPECT_NEAR(((X - A) - (X - A).dot(a) * a).norm(), 40.0, 1e-9);
    EXPECT_NEAR((X - S).dot(n), 0.0, 1e-9);
    EXPECT_LT((uv(left[i]) - *rig.left.camera.project(X)).norm(), 1e-9);
    EXPECT_LT((uv(right[i]) - *rig.right.camera.project(X)).norm(), 1e-9);
  }
}

TEST(RenderCommand, SameSeedSameBytes) {
  const TempDir dir("cmd-seed");
  RenderRequest r;
  r.scene = SceneKind::kCylinder;
  for (const char* sub : {"a", "b", "c"}) {
    r.out_dir = dir.file(sub);
    r.seed = std::string(sub) == "c" ? 2 : 1;
    run_render(r);
  }
  for (const char* name : {"left.png", "right_off.png", "truth.json"}) {
    const std::string a = test_support::read_text(dir.file(std::string("a/") + name));
    EXPECT_EQ(a, test_support::read_text(dir.file(std::string("b/") + name))) << name;
    if (std::string(name) != "truth.json") {
      EXPECT_NE(a, test_support::read_text(dir.file(std::string("c/") + name))) << name;
    }
  }
}

TEST(RenderCommand, RigFileChoosesCamerasAndSensors) {
  const TempDir dir("cmd-rig");
  SimRig rig = default_rig();
  rig.id = "sixteen";
  rig.left.sensor.bit_depth = 16;
  rig.left.camera.model = calib::DistortionModel::kBrown;
  rig.left.camera.dist = {-0.1, 0.02, 0.0, 0.0, 0.0};
  save_rig(dir.file("rig.yaml"), rig);
  RenderRequest r;
  r.rig_path = dir.file("rig.yaml");
  r.variant = calib::TargetFeature::kCorners;
  r.out_dir = dir.file("out");
  run_render(r);
  EXPECT_EQ(cv::imread(dir.file("out/left.png"), cv::IMREAD_UNCHANGED).type(), CV_16UC1);
  EXPECT_EQ(cv::imread(dir.file("out/right.png"), cv::IMREAD_UNCHANGED).type(), CV_8UC1);
  expect_calibration_is_the_rig(dir.file("out/calib.yaml"), rig);
  const nlohmann::json truth = read_json(dir.file("out/truth.json"));
  EXPECT_EQ(truth["rig"]["id"], "sixteen");
  EXPECT_EQ(truth["target"]["feature"], "corners");
  EXPECT_FALSE(truth["points"][0].contains("left_centroid"));
}

TEST(RenderCommand, BadRequestsAreSimErrors) {
  const TempDir dir("cmd-errors");
  RenderRequest r;
  r.out_dir = dir.file("out");
  r.noise_scale = -1.0;
  EXPECT_THROW(run_render(r), SimError);
  r.noise_scale = 1.0;
  r.diameter_mm = 0.0;
  r.scene = SceneKind::kCylinder;
  EXPECT_THROW(run_render(r), SimError);
  test_support::write_text(dir.file("plain-file"), "x");
  r.diameter_mm = 100.0;
  r.out_dir = dir.file("plain-file/out");
  try {
    run_render(r);
    ADD_FAILURE() << "an output directory below a file was accepted";
  } catch (const SimError& e) {
    EXPECT_THAT(e.what(), HasSubstr("plain-file/out"));
  }
}

TEST(RenderCommand, BitDepthOverridesBothCameras) {
  // The cylinder at 8 and 12 bits with one seed: the 12-bit images are 16-bit PNGs holding
  // 0..4095, 4095 / 255 times the 8-bit ones (their sums within 0.5%), and truth.json says so.
  const TempDir dir("cmd-depth");
  RenderRequest r;
  r.scene = SceneKind::kCylinder;
  r.out_dir = dir.file("d8");
  run_render(r);
  r.bit_depth = 12;
  r.out_dir = dir.file("d12");
  run_render(r);
  for (const char* name : {"left.png", "right.png", "left_off.png", "right_off.png"}) {
    const cv::Mat a = cv::imread(dir.file(std::string("d8/") + name), cv::IMREAD_UNCHANGED);
    const cv::Mat b = cv::imread(dir.file(std::string("d12/") + name), cv::IMREAD_UNCHANGED);
    ASSERT_EQ(a.type(), CV_8UC1) << name;
    ASSERT_EQ(b.type(), CV_16UC1) << name;
    double hi = 0.0;
    cv::minMaxLoc(b, nullptr, &hi);
    EXPECT_LE(hi, 4095.0) << name;
    const double ratio = cv::sum(b)[0] / cv::sum(a)[0];
    EXPECT_NEAR(ratio, 4095.0 / 255.0, 0.005 * 4095.0 / 255.0) << name;
  }
  const nlohmann::json truth = read_json(dir.file("d12/truth.json"));
  for (const char* cam : {"left", "right"}) {
    EXPECT_EQ(truth["rig"][cam]["sensor"]["bit_depth"], 12) << cam;
    EXPECT_NEAR(truth["rig"][cam]["sensor"]["read_noise_dn"].get<double>(), 2.0 * 4095.0 / 255.0,
                1e-9)
        << cam;
  }
  r.bit_depth = 16;
  r.out_dir = dir.file("d16");
  run_render(r);
  double hi = 0.0;
  cv::minMaxLoc(cv::imread(dir.file("d16/left.png"), cv::IMREAD_UNCHANGED), nullptr, &hi);
  EXPECT_GT(hi, 4095.0);
  for (const int bits : {0, 10, 14, -1, 24}) {
    r.bit_depth = bits;
    try {
      run_render(r);
      ADD_FAILURE() << "--bit-depth " << bits << " was accepted";
    } catch (const SimError& e) {
      EXPECT_THAT(e.what(), HasSubstr("give 8, 12 or 16")) << bits;
    }
  }
}

TEST(RenderCommand, SeedsAreWholeNumbersOf64Bits) {
  EXPECT_EQ(parse_seed("0", "--seed"), 0u);
  EXPECT_EQ(parse_seed("18446744073709551615", "--seed"), 18446744073709551615u);
  for (const char* bad :
       {"-1", "-0", "18446744073709551616", "1e3", "0x10", " 5", "5 ", "", "1.5", "+3", "seven"}) {
    try {
      parse_seed(bad, "--seed");
      ADD_FAILURE() << "'" << bad << "' was taken as a seed";
    } catch (const SimError& e) {
      EXPECT_THAT(e.what(), HasSubstr(std::string("--seed '") + bad + "'"));
      EXPECT_THAT(e.what(), HasSubstr("give a seed from 0 to 18446744073709551615"));
    }
  }
  EXPECT_THAT(
      [] {
        try {
          parse_seed("99999999999999999999999", "--seed");
        } catch (const SimError& e) {
          return std::string(e.what());
        }
        return std::string();
      }(),
      HasSubstr("more than 64 bits"));
}

// The command line itself, when the station-sim binary has been built beside the tests.
class Cli : public ::testing::Test {
 protected:
  void SetUp() override {
    binary_ = std::string(STATION_BINARY_DIR) + "/sim/station-sim";
    if (!std::filesystem::exists(binary_)) GTEST_SKIP() << binary_ << " is not built";
  }
  // The exit status of station-sim with `args`; its standard error is kept for err().
  int run(const std::string& args) {
    last_ = test_support::run_command(binary_ + " " + args + " >/dev/null");
    return last_.status;
  }
  const std::string& err() const { return last_.err; }
  std::string binary_;
  test_support::CommandResult last_;
};

TEST_F(Cli, ExitCodesAndMessages) {
  const TempDir dir("cli");
  EXPECT_EQ(run("render --scene cylinder --noise-scale 0 --out " + dir.file("ok")), 0);
  EXPECT_TRUE(std::filesystem::exists(dir.file("ok/left_off.png")));
  EXPECT_EQ(run("render --scene sphere --out " + dir.file("x")), 2);
  EXPECT_EQ(run("render --scene target --variant rings --out " + dir.file("x")), 2);
  EXPECT_EQ(run("render --scene target"), 2);
  EXPECT_EQ(run("render --scene cylinder --laser-tilt-deg 80 --out " + dir.file("x")), 2);
  EXPECT_EQ(run("render --scene target --rig " + dir.file("absent.yaml") + " --out x"), 2);
  test_support::write_text(dir.file("file"), "x");
  EXPECT_EQ(run("render --scene target --out " + dir.file("file/out")), 2);
  EXPECT_THAT(err(), HasSubstr("cannot create the output directory"));
  test_support::write_text(dir.file("rig.yaml"), "%YAML:1.0\n---\nformat: stationd-sim-rig\n");
  EXPECT_EQ(run("render --scene target --rig " + dir.file("rig.yaml") + " --out " + dir.file("y")),
            2);
  EXPECT_THAT(err(), HasSubstr("format_version"));
  // Negative and overflowing numbers are refused, not wrapped (CLI11 turns -1 into 2^64 - 1).
  for (const std::string args :
       {"render --scene target --seed -1", "points --seed -1",
        "render --scene target --seed 18446744073709551616", "render --scene target --bit-depth -1",
        "render --scene target --bit-depth 99999999999", "render --scene target --bit-depth 10",
        "render --scene cylinder --speckle nan", "points --noise-px nan"}) {
    EXPECT_EQ(run(args + " --out " + dir.file("neg")), 2) << args;
    EXPECT_FALSE(std::filesystem::exists(dir.file("neg/truth.json"))) << args;
  }
  EXPECT_THAT(err(), HasSubstr("--noise-px"));
  EXPECT_EQ(run("render --scene target --seed -1 --out " + dir.file("neg")), 2);
  EXPECT_THAT(err(), HasSubstr("--seed '-1'"));
  EXPECT_EQ(run("render --scene cylinder --noise-scale 0 --bit-depth 12 --out " + dir.file("b12")),
            0);
  EXPECT_EQ(cv::imread(dir.file("b12/left.png"), cv::IMREAD_UNCHANGED).type(), CV_16UC1);
  // The older subcommands still work.
  EXPECT_EQ(run("points --out " + dir.file("points.csv")), 0);
  EXPECT_EQ(run("rig --out " + dir.file("default-rig.yaml")), 0);
  EXPECT_NO_THROW(load_rig(dir.file("default-rig.yaml")));
  // An output that is an input, or two outputs that are one file, are refused before any work.
  EXPECT_EQ(run("points --out " + dir.file("p.csv") + " --pixels-out " + dir.file("./p.csv")), 2);
  EXPECT_THAT(err(), HasSubstr("name the same file"));
  EXPECT_FALSE(std::filesystem::exists(dir.file("p.csv")));
  std::filesystem::create_directories(dir.file("r"));
  std::filesystem::copy_file(dir.file("default-rig.yaml"), dir.file("r/calib.yaml"));
  const std::string before = test_support::read_text(dir.file("r/calib.yaml"));
  EXPECT_EQ(
      run("render --scene target --rig " + dir.file("r/calib.yaml") + " --out " + dir.file("r")),
      2);
  EXPECT_THAT(err(), HasSubstr("would write as calib.yaml"));
  EXPECT_EQ(test_support::read_text(dir.file("r/calib.yaml")), before);
}

}  // namespace
}  // namespace station::sim
