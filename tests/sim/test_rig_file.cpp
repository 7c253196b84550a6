// The rig file: round trip of the default and edited rigs, and the errors of a bad file.
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "sim/error.h"
#include "sim/rig_file.h"
#include "tests/support/files.h"

namespace station::sim {
namespace {

using test_support::TempDir;
using ::testing::AllOf;
using ::testing::HasSubstr;

void expect_same(const SimCamera& a, const SimCamera& b) {
  EXPECT_EQ(a.camera.name, b.camera.name);
  EXPECT_EQ(a.camera.image_size.width, b.camera.image_size.width);
  EXPECT_EQ(a.camera.image_size.height, b.camera.image_size.height);
  EXPECT_EQ(a.camera.intrinsics.matrix(), b.camera.intrinsics.matrix());
  EXPECT_EQ(a.camera.model, b.camera.model);
  for (int i = 0; i < calib::distortion_size(a.camera.model); ++i) {
    EXPECT_EQ(a.camera.dist[i], b.camera.dist[i]);
  }
  EXPECT_EQ(a.camera.pose.R, b.camera.pose.R);
  EXPECT_EQ(a.camera.pose.t, b.camera.pose.t);
  EXPECT_EQ(a.sensor.bit_depth, b.sensor.bit_depth);
  EXPECT_EQ(a.sensor.exposure_us, b.sensor.exposure_us);
  EXPECT_EQ(a.sensor.full_well_e, b.sensor.full_well_e);
  EXPECT_EQ(a.sensor.read_noise_dn, b.sensor.read_noise_dn);
  EXPECT_EQ(a.sensor.psf_sigma_px, b.sensor.psf_sigma_px);
  EXPECT_EQ(a.sensor.gain, b.sensor.gain);
}

TEST(RigFile, DefaultIsThePaperRig) {
  const SimRig rig = default_rig();
  const calib::StereoRig paper = calib::paper_rig();
  EXPECT_EQ(rig.left.camera.intrinsics.matrix(), paper.left.intrinsics.matrix());
  EXPECT_EQ(rig.right.camera.pose.R, paper.right.pose.R);
  EXPECT_EQ(rig.left.camera.model, calib::DistortionModel::kPaper);
  EXPECT_EQ(rig.left.camera.image_size.width, 1280);
  EXPECT_EQ(rig.left.camera.image_size.height, 1024);
  EXPECT_EQ(rig.left.sensor.bit_depth, 8);
  EXPECT_NO_THROW(validate_rig(rig, "default"));
}

TEST(RigFile, RoundTripsExactly) {
  const TempDir dir("rig-roundtrip");
  SimRig rig = default_rig();
  save_rig(dir.file("paper.yaml"), rig);
  SimRig back = load_rig(dir.file("paper.yaml"));
  EXPECT_EQ(back.id, rig.id);
  expect_same(back.left, rig.left);
  expect_same(back.right, rig.right);
  // Every model, 16 bits, another sensor.
  rig.id = "bench";
  rig.left.camera.model = calib::DistortionModel::kBrown;
  rig.left.camera.dist = {-0.2, 0.05, 1e-3, -2e-4, 0.01};
  rig.right.camera.model = calib::DistortionModel::kNone;
  rig.right.camera.dist = {};
  rig.right.sensor = {16, 250.0, 20000.0, 12.5, 1.1, 2.0};
  save_rig(dir.file("bench.yaml"), rig);
  back = load_rig(dir.file("bench.yaml"));
  expect_same(back.left, rig.left);
  expect_same(back.right, rig.right);
}

void expect_error(const std::string& from, const std::string& to, const std::string& field,
                  const std::string& problem) {
  const TempDir dir("rig-error");
  save_rig(dir.file("good.yaml"), default_rig());
  const std::string path = dir.file("bad.yaml");
  test_support::write_text(
      path, test_support::replace_first(test_support::read_text(dir.file("good.yaml")), from, to));
  try {
    load_rig(path);
    ADD_FAILURE() << "no error for " << field << " (" << to << ")";
  } catch (const SimError& e) {
    EXPECT_THAT(e.what(), AllOf(HasSubstr(path), HasSubstr(field), HasSubstr(problem)));
  }
}

// OpenCV's FileStorage operator<< reads a string starting with '[', '{', ']' or '}' as the start or
// end of a structure: a rig whose id starts so loaded but could not be saved.
TEST(RigFile, AnIdThatStartsWithABracketSavesAndLoadsBack) {
  const TempDir dir("rig-bracket");
  for (const std::string& id :
       {std::string("]x"), std::string("[x"), std::string("}x"), std::string("{x")}) {
    SimRig rig = default_rig();
    rig.id = id;
    save_rig(dir.file("rig.yaml"), rig);
    EXPECT_EQ(load_rig(dir.file("rig.yaml")).id, id);
  }
}

TEST(RigFile, ErrorsNameTheFileAndTheField) {
  expect_error("format: stationd-sim-rig", "format: stationd-calibration", "format",
               "is not stationd-sim-rig");
  expect_error("format_version: 1", "format_version: 7", "format_version", "not supported");
  expect_error("id: paper-rig\n", "", "id", "missing");
  expect_error("   bit_depth: 8", "   bit_depth: 9", "left.bit_depth",
               "must be 8, 10, 12, 14 or 16, got 9");
  expect_error("   bit_depth: 8", "   bit_depth: 4294967304", "left.bit_depth",
               "the integer 4294967304 is out of range");
  expect_error("   image_size: [ 1280, 1024 ]", "   image_size: [ 99999999999, 1024 ]",
               "left.image_size", "the integer 99999999999 is out of range");
  expect_error("id: paper-rig\n", "id: paper-rig\nid: other\n", "id", "the key is given twice");
  expect_error("   bit_depth: 8", "   bit_depth: eight", "left.bit_depth", "not an integer");
  expect_error("   exposure_us: 1000.", "   exposure_us: .nan", "left.exposure_us", "finite");
  expect_error("   exposure_us: 1000.", "   exposure_us: 0", "left.exposure_us", "positive");
  expect_error("   full_well_e: 10000.", "   full_well_e: -1", "left.full_well_e", "positive");
  expect_error("   read_noise_dn: 2.", "   read_noise_dn: -2", "left.read_noise_dn", "negative");
  expect_error("   psf_sigma_px: 6.9999999999999996e-01", "   psf_sigma_px: 25",
               "left.psf_sigma_px", "[0, 20]");
  expect_error("   gain: 1.\n", "", "left.gain", "missing");
  expect_error("   distortion_model: paper", "   distortion_model: fisheye",
               "left.distortion_model", "not paper, brown or none");
  expect_error("   distortion_model: paper", "   distortion_model: brown",
               "left.distortion_coefficients",
               "expected a 1x5 matrix for distortion_model brown (k1 k2 p1 p2 k3), got 1x2");
  expect_error("   image_size: [ 1280, 1024 ]", "   image_size: [ 0, 1024 ]", "left.image_size",
               "[1, 16384]");
  expect_error("   image_size: [ 1280, 1024 ]", "   image_size: 1280", "left.image_size",
               "expected [ width, height ]");
  // Not a rotation: the first entry of the left R scaled.
  expect_error("data: [ 1.3570530582141377e-01", "data: [ 2.3570530582141377e-01", "left.R",
               "not a rotation");
  expect_error("      data: [ 1.6708614000000000e+03", "      data: [ -1.6708614000000000e+03",
               "left.camera_matrix", "positive");
  expect_error("      rows: 3\n      cols: 1", "      rows: 2\n      cols: 1", "left.t", "3x1");
  expect_error("right:", "left_again:", "right", "missing");
  // The camera's keys are read by the calibration file's reader, with its checks.
  expect_error("   bit_depth: 8\n", "   bit_depth: 8\n   bit_depth: 16\n", "left.bit_depth",
               "the key is given twice");
  expect_error("      dt: d", "      dt: u", "left.camera_matrix.dt", "expected d (double) or f");
  expect_error("   distortion_model: paper", "   distortion_model: none",
               "left.distortion_coefficients", "got 1x2");
}

TEST(RigFile, NoneStoresFiveZerosAndSavesAtomically) {
  const TempDir dir("rig-none");
  SimRig rig = default_rig();
  rig.left.camera.model = calib::DistortionModel::kNone;
  const std::string path = dir.file("none.yaml");
  test_support::write_text(path, "old contents\n");
  save_rig(path, rig);
  const std::string text = test_support::read_text(path);
  EXPECT_THAT(text, HasSubstr("   distortion_model: none\n"
                              "   camera_matrix: !!opencv-matrix"));
  EXPECT_THAT(text, HasSubstr("      cols: 5\n      dt: d\n      data: [ 0., 0., 0., 0., 0. ]"));
  EXPECT_EQ(text.find("model: pinhole"), std::string::npos);  // rig files have no model key
  EXPECT_EQ(load_rig(path).left.camera.model, calib::DistortionModel::kNone);
  // The rig file keeps no backup, and leaves no temporary.
  EXPECT_FALSE(std::filesystem::exists(path + ".bak"));
  for (const auto& e : std::filesystem::directory_iterator(dir.path())) {
    EXPECT_EQ(e.path().filename().string().find(".tmp."), std::string::npos) << e.path();
  }
}

TEST(RigFile, EveryBitDepthOfTheSensorIsAccepted) {
  const TempDir dir("rig-bit-depth");
  for (const int bits : {8, 10, 12, 14, 16}) {
    SimRig rig = default_rig();
    rig.left.sensor.bit_depth = bits;
    save_rig(dir.file("rig.yaml"), rig);
    EXPECT_EQ(load_rig(dir.file("rig.yaml")).left.sensor.bit_depth, bits);
  }
}

TEST(RigFile, OnlyRegularYamlFilesAreRead) {
  const TempDir dir("rig-file-kinds");
  const std::string missing = dir.file("absent.yaml");
  const auto error_loading = [](const std::string& path) {
    ::alarm(60);  // a load blocked on a FIFO fails the test (SIGALRM) instead of hanging it
    std::string message;
    try {
      load_rig(path);
      ADD_FAILURE() << "loaded " << path;
    } catch (const SimError& e) {
      message = e.what();
    }
    ::alarm(0);
    return message;
  };
  EXPECT_EQ(error_loading(missing), "rig file '" + missing + "' does not exist; check the path");
  EXPECT_THAT(error_loading(dir.path().string()), HasSubstr("is a directory, not a file"));
  const std::string pipe = dir.file("pipe.yaml");
  ASSERT_EQ(::mkfifo(pipe.c_str(), 0600), 0);
  EXPECT_EQ(error_loading(pipe),
            "rig file '" + pipe + "' is a FIFO, not a regular file; give a regular file");
  test_support::write_text(dir.file("empty.yaml"), "");
  EXPECT_THAT(error_loading(dir.file("empty.yaml")), HasSubstr("the rig file is empty"));
  test_support::write_text(dir.file("left.png"), std::string("\x89PNG\r\n\x1a\n\0", 9));
  EXPECT_THAT(error_loading(dir.file("left.png")),
              HasSubstr("is not a rig file (it looks like a PNG image)"));
}

TEST(RigFile, FileErrors) {
  const TempDir dir("rig-file-errors");
  EXPECT_THROW(load_rig(dir.file("absent.yaml")), SimError);
  test_support::write_text(dir.file("bad.yaml"), "%YAML:1.0\n---\nleft: {unclosed\n");
  EXPECT_THROW(load_rig(dir.file("bad.yaml")), SimError);
  EXPECT_THROW(save_rig(dir.file("no-such-dir/rig.yaml"), default_rig()), SimError);
  SimRig rig = default_rig();
  rig.right.sensor.gain = 0.0;
  EXPECT_THROW(save_rig(dir.file("zero-gain.yaml"), rig), SimError);
}

}  // namespace
}  // namespace station::sim
