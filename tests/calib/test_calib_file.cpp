// Calibration file: round trips, OpenCV compatibility, atomic saves and every load error.
#include "calib/calib_file.h"

#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <Eigen/Geometry>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/core/eigen.hpp>

#include "calib/error.h"
#include "calib/paper_rig.h"
#include "calib/stereo.h"
#include "calib/target.h"
#include "tests/support/files.h"

namespace station::calib {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;
using ::testing::Not;

constexpr double kRelTol = 1e-12;  // FileStorage writes %.16e, 17 significant digits
const double kNaN = std::numeric_limits<double>::quiet_NaN();

// ---------------------------------------------------------------------------------------------
// Fixtures and helpers.

class CalibFileTest : public ::testing::Test {
 protected:
  std::string file(const std::string& name) const { return dir_.file(name); }

  test_support::TempDir dir_;
};

std::string ReadText(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

void WriteText(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary);
  out << text;
}

// Replaces the first `from` found after `anchor`; fails the test if either is absent.
std::string Edit(std::string text, const std::string& anchor, const std::string& from,
                 const std::string& to) {
  const auto a = text.find(anchor);
  EXPECT_NE(a, std::string::npos) << "anchor not found: " << anchor;
  if (a == std::string::npos) return text;
  const auto f = text.find(from, a);
  EXPECT_NE(f, std::string::npos) << "text not found after " << anchor << ": " << from;
  if (f == std::string::npos) return text;
  return text.replace(f, from.size(), to);
}

bool Close(double a, double b) {
  if (std::isnan(a) || std::isnan(b)) return std::isnan(a) && std::isnan(b);
  return std::abs(a - b) <= kRelTol * std::max(1.0, std::max(std::abs(a), std::abs(b)));
}

#define EXPECT_CLOSE(a, b) EXPECT_PRED2(Close, a, b)

void ExpectMatrixClose(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b,
                       const std::string& what) {
  ASSERT_EQ(a.rows(), b.rows()) << what;
  ASSERT_EQ(a.cols(), b.cols()) << what;
  for (int i = 0; i < a.rows(); ++i) {
    for (int j = 0; j < a.cols(); ++j) {
      EXPECT_PRED2(Close, a(i, j), b(i, j)) << what << " (" << i << ", " << j << ")";
    }
  }
}

void ExpectRecordEqual(const CameraRecord& a, const CameraRecord& b) {
  SCOPED_TRACE("camera " + a.camera.name);
  EXPECT_EQ(a.camera.name, b.camera.name);
  EXPECT_EQ(a.camera.image_size.width, b.camera.image_size.width);
  EXPECT_EQ(a.camera.image_size.height, b.camera.image_size.height);
  EXPECT_EQ(a.camera.model, b.camera.model);
  const auto ia = a.camera.intrinsics.as_array();
  const auto ib = b.camera.intrinsics.as_array();
  for (int i = 0; i < kIntrinsicCount; ++i) EXPECT_CLOSE(ia[i], ib[i]) << "intrinsic " << i;
  for (int i = 0; i < distortion_size(a.camera.model); ++i) {
    EXPECT_CLOSE(a.camera.dist[i], b.camera.dist[i]) << "dist " << i;
    EXPECT_CLOSE(a.std.dist[i], b.std.dist[i]) << "std dist " << i;
  }
  ExpectMatrixClose(a.camera.pose.R, b.camera.pose.R, "R");
  ExpectMatrixClose(a.camera.pose.t, b.camera.pose.t, "t");
  EXPECT_CLOSE(a.rms_px, b.rms_px);
  EXPECT_EQ(a.n_points, b.n_points);
  EXPECT_CLOSE(a.std.fx, b.std.fx);
  EXPECT_CLOSE(a.std.fy, b.std.fy);
  EXPECT_CLOSE(a.std.skew, b.std.skew);
  EXPECT_CLOSE(a.std.cx, b.std.cx);
  EXPECT_CLOSE(a.std.cy, b.std.cy);
  ExpectMatrixClose(a.std.rotation, b.std.rotation, "std rotation");
  ExpectMatrixClose(a.std.t, b.std.t, "std t");
}

void ExpectDataEqual(const CalibrationData& a, const CalibrationData& b) {
  ASSERT_EQ(a.cameras.size(), b.cameras.size());
  for (std::size_t i = 0; i < a.cameras.size(); ++i) ExpectRecordEqual(a.cameras[i], b.cameras[i]);
  ASSERT_EQ(a.rig.has_value(), b.rig.has_value());
  if (a.rig) {
    ExpectMatrixClose(a.rig->R, b.rig->R, "rig R");
    ExpectMatrixClose(a.rig->t, b.rig->t, "rig t");
    EXPECT_CLOSE(a.rig->baseline_mm, b.rig->baseline_mm);
    EXPECT_CLOSE(a.rig->convergence_deg, b.rig->convergence_deg);
    EXPECT_CLOSE(a.epipolar_rms_px, b.epipolar_rms_px);
  }
  EXPECT_EQ(a.target_id, b.target_id);
  EXPECT_EQ(a.created, b.created);
  EXPECT_EQ(a.software_version, b.software_version);
}

// Distinct, awkward numbers in every std field so that a swapped field shows.
ParameterStd MakeStd(double scale) {
  ParameterStd s;
  s.fx = 0.731 * scale;
  s.fy = 0.742 * scale;
  s.skew = 0.0123 * scale;
  s.cx = 1.0 / 3.0 * scale;
  s.cy = 0.519 * scale;
  s.dist = {1.1e-11 * scale, 2.3e-11 * scale, 0, 0, 0};
  s.rotation = Eigen::Vector3d(1.2e-4, 2.3e-4, 3.4e-4) * scale;
  s.t = Eigen::Vector3d(0.011, 0.023, 0.17) * scale;
  return s;
}

CalibrationData PaperRigData() {
  const StereoRig rig = paper_rig();
  CalibrationData d;
  CameraRecord left{rig.left, MakeStd(1.0), 0.1234567890123, 120, std::nullopt};
  CameraRecord right{rig.right, MakeStd(1.7), 0.2345678901234, 118, std::nullopt};
  right.std.cy = kNaN;  // a standard deviation that could not be computed
  d.cameras = {left, right};
  d.rig = rig_geometry(rig.left, rig.right);
  d.epipolar_rms_px = 0.0876543210987;
  d.target_id = "paper-two-plane-dots";
  d.created = "2026-12-12T12:00:00Z";
  d.software_version = "0.1.0";
  return d;
}

// A brown camera looking at the paper target from about 600 mm.
Camera BrownCamera(double skew) {
  Camera c;
  c.name = "camera";
  c.image_size = {1280, 1024};
  c.intrinsics = {1650.25, 1652.75, skew, 640.125, 511.875};
  c.model = DistortionModel::kBrown;
  c.dist = {-0.0812, 0.1234, 4.5e-4, -3.25e-4, -0.0567};
  c.pose = paper_rig().left.pose;
  return c;
}

CalibrationData BrownSingleData(double skew = 1.25) {
  CalibrationData d;
  ParameterStd s = MakeStd(0.5);
  s.dist = {1e-3, 2e-3, 3e-5, 4e-5, 5e-3};
  d.cameras = {CameraRecord{BrownCamera(skew), s, 0.3141592653589793, 96, std::nullopt}};
  d.target_id = "bench-corners";
  return d;
}

// The message of the CalibError that load_calibration throws for the file.
std::string LoadError(const std::string& path) {
  std::string message;
  EXPECT_THROW(
      {
        try {
          load_calibration(path);
        } catch (const CalibError& e) {
          message = e.what();
          throw;
        }
      },
      CalibError);
  return message;
}

std::vector<std::string> TempFilesIn(const fs::path& dir) {
  std::vector<std::string> out;
  for (const auto& e : fs::directory_iterator(dir)) {
    if (e.path().filename().string().find(".tmp") != std::string::npos) {
      out.push_back(e.path().string());
    }
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Building the data.

TEST(CalibrationData, FromStereoCalibrationNamesLeftAndRight) {
  const StereoRig rig = paper_rig();
  StereoCalibration s;
  s.left.camera = rig.left;
  s.left.camera.name = "camera";  // whatever the calibration called it
  s.left.rms_px = 0.11;
  s.left.n_points = 120;
  s.left.std = MakeStd(1.0);
  s.right.camera = rig.right;
  s.right.rms_px = 0.22;
  s.right.n_points = 119;
  s.geometry = rig_geometry(rig.left, rig.right);
  s.epipolar_rms_px = 0.05;

  const CalibrationData d = make_calibration_data(s, "paper-two-plane-dots");
  ASSERT_EQ(d.cameras.size(), 2u);
  EXPECT_EQ(d.cameras[0].camera.name, "left");
  EXPECT_EQ(d.cameras[1].camera.name, "right");
  ASSERT_TRUE(d.rig.has_value());
  EXPECT_EQ(d.rig->baseline_mm, s.geometry.baseline_mm);
  EXPECT_EQ(d.rig->R, s.geometry.R);
  EXPECT_EQ(d.epipolar_rms_px, 0.05);
  EXPECT_EQ(d.target_id, "paper-two-plane-dots");
  EXPECT_TRUE(d.created.empty());

  const CameraRecord* right = d.find("right");
  ASSERT_NE(right, nullptr);
  EXPECT_EQ(right->rms_px, 0.22);
  EXPECT_EQ(right->n_points, 119);
  EXPECT_EQ(right->camera.intrinsics.fx, rig.right.intrinsics.fx);
  EXPECT_EQ(d.find("left")->std.cx, s.left.std.cx);
  EXPECT_EQ(d.find("camera"), nullptr);
}

TEST(CalibrationData, FromOneCameraHasNoRig) {
  CameraCalibration c;
  c.camera = BrownCamera(0.0);
  c.rms_px = 0.4;
  c.n_points = 60;
  c.std = MakeStd(2.0);
  const CalibrationData d = make_calibration_data(c, "t");
  ASSERT_EQ(d.cameras.size(), 1u);
  EXPECT_FALSE(d.rig.has_value());
  const CameraRecord r = make_record(c);
  EXPECT_EQ(r.rms_px, 0.4);
  EXPECT_EQ(r.n_points, 60);
  EXPECT_EQ(r.std.fy, c.std.fy);
  ASSERT_NE(d.find("camera"), nullptr);
  EXPECT_EQ(d.find("camera")->camera.dist, c.camera.dist);
}

// ---------------------------------------------------------------------------------------------
// Round trips and OpenCV compatibility.

TEST_F(CalibFileTest, PaperRigRoundTripsEveryField) {
  const CalibrationData d = PaperRigData();
  const std::string path = file("calib.yaml");
  save_calibration(path, d);
  const CalibrationData back = load_calibration(path);
  ExpectDataEqual(d, back);
  EXPECT_TRUE(std::isnan(back.find("right")->std.cy));
  // 17 significant digits: doubles come back bit for bit, well inside the 1e-12 contract.
  EXPECT_EQ(back.cameras[0].camera.pose.R, d.cameras[0].camera.pose.R);
  EXPECT_EQ(back.cameras[1].camera.dist[0], d.cameras[1].camera.dist[0]);
  EXPECT_EQ(back.cameras[0].std.cx, d.cameras[0].std.cx);

  const std::string text = ReadText(path);
  EXPECT_EQ(text.rfind("%YAML:1.0\n---\n", 0), 0u);
  EXPECT_THAT(text, HasSubstr("format: stationd-calibration\n"));
  EXPECT_THAT(text, HasSubstr("format_version: 1\n"));
  EXPECT_THAT(text, HasSubstr("camera_names: [ left, right ]\n"));
  EXPECT_THAT(text, HasSubstr("distortion_model: paper\n"));
  EXPECT_THAT(text, HasSubstr("cy: .Nan\n"));
}

TEST_F(CalibFileTest, BrownSingleCameraRoundTripsAndFillsVersionAndTime) {
  CalibrationData d = BrownSingleData();
  d.cameras[0].std.fx = kNaN;
  d.cameras[0].std.dist[4] = kNaN;
  d.cameras[0].camera.image_size = {0, 0};  // unknown is allowed
  const std::string path = file("single.yaml");
  save_calibration(path, d);
  const CalibrationData back = load_calibration(path);

  EXPECT_EQ(back.software_version, STATION_VERSION);
  // 2026-12-12T12:00:00Z
  ASSERT_EQ(back.created.size(), 20u) << back.created;
  EXPECT_EQ(back.created[4], '-');
  EXPECT_EQ(back.created[10], 'T');
  EXPECT_EQ(back.created.back(), 'Z');
  d.software_version = back.software_version;
  d.created = back.created;
  ExpectDataEqual(d, back);
  EXPECT_TRUE(std::isnan(back.cameras[0].std.dist[4]));
  EXPECT_THAT(ReadText(path), HasSubstr("camera_names: [ camera ]\n"));
  EXPECT_THAT(ReadText(path), Not(HasSubstr("rig:")));
}

TEST_F(CalibFileTest, NoneModelStoresFiveZeros) {
  CalibrationData d = BrownSingleData();
  d.cameras[0].camera.model = DistortionModel::kNone;  // the brown numbers are now unused
  const std::string path = file("none.yaml");
  save_calibration(path, d);
  cv::FileStorage fs(path, cv::FileStorage::READ);
  cv::Mat dist;
  fs["camera"]["distortion_coefficients"] >> dist;
  ASSERT_EQ(dist.rows, 1);
  ASSERT_EQ(dist.cols, 5);
  EXPECT_EQ(cv::countNonZero(dist), 0);
  const CalibrationData back = load_calibration(path);
  EXPECT_EQ(back.cameras[0].camera.model, DistortionModel::kNone);
  EXPECT_EQ(back.cameras[0].camera.dist, DistortionCoeffs{});
}

TEST_F(CalibFileTest, PlainFileStorageReadsTheMatrices) {
  const CalibrationData d = PaperRigData();
  const std::string path = file("calib.yaml");
  save_calibration(path, d);

  cv::FileStorage fs(path, cv::FileStorage::READ);
  ASSERT_TRUE(fs.isOpened());
  EXPECT_EQ(static_cast<std::string>(fs["format"]), "stationd-calibration");
  EXPECT_EQ(static_cast<int>(fs["format_version"]), 1);
  cv::Mat K, R, t, dist, rig_R;
  fs["left"]["camera_matrix"] >> K;
  fs["left"]["R"] >> R;
  fs["left"]["t"] >> t;
  fs["right"]["distortion_coefficients"] >> dist;
  fs["rig"]["R"] >> rig_R;
  ASSERT_EQ(K.type(), CV_64F);
  Eigen::Matrix3d Ke, Re, rig_Re;
  Eigen::Vector3d te;
  cv::cv2eigen(K, Ke);
  cv::cv2eigen(R, Re);
  cv::cv2eigen(t, te);
  cv::cv2eigen(rig_R, rig_Re);
  const Camera& left = d.cameras[0].camera;
  EXPECT_EQ(Ke, left.intrinsics.matrix());  // skew included at (0, 1)
  EXPECT_EQ(Ke(0, 1), left.intrinsics.skew);
  EXPECT_EQ(Re, left.pose.R);
  EXPECT_EQ(te, left.pose.t);
  EXPECT_EQ(rig_Re, d.rig->R);
  ASSERT_EQ(dist.cols, 2);
  EXPECT_EQ(dist.at<double>(0, 0), d.cameras[1].camera.dist[0]);
  EXPECT_EQ(dist.at<double>(0, 1), d.cameras[1].camera.dist[1]);
  std::vector<int> size;
  fs["left"]["image_size"] >> size;
  EXPECT_EQ(size, (std::vector<int>{1280, 1024}));
  EXPECT_DOUBLE_EQ(static_cast<double>(fs["rig"]["baseline_mm"]), d.rig->baseline_mm);
}

TEST_F(CalibFileTest, BrownCoefficientsWorkWithProjectPoints) {
  // cv::projectPoints has no skew term.
  const CalibrationData d = BrownSingleData(/*skew=*/0.0);
  const Camera& cam = d.cameras[0].camera;
  const std::string path = file("brown.yaml");
  save_calibration(path, d);

  cv::FileStorage fs(path, cv::FileStorage::READ);
  cv::Mat K, dist, R, t, rvec;
  fs["camera"]["camera_matrix"] >> K;
  fs["camera"]["distortion_coefficients"] >> dist;
  fs["camera"]["R"] >> R;
  fs["camera"]["t"] >> t;
  ASSERT_EQ(dist.cols, 5);
  cv::Rodrigues(R, rvec);

  std::vector<cv::Point3d> world;
  for (const auto& p : paper_target().points()) world.emplace_back(p.x(), p.y(), p.z());
  std::vector<cv::Point2d> image;
  cv::projectPoints(world, rvec, t, K, dist, image);
  ASSERT_EQ(image.size(), world.size());
  double max_err = 0.0;
  for (std::size_t i = 0; i < world.size(); ++i) {
    const auto uv = cam.project(Eigen::Vector3d(world[i].x, world[i].y, world[i].z));
    ASSERT_TRUE(uv.has_value()) << i;
    max_err = std::max(max_err, std::hypot(uv->x() - image[i].x, uv->y() - image[i].y));
  }
  // Rodrigues and back costs a few ulp of R; nothing near a pixel fraction.
  EXPECT_LT(max_err, 1e-9);
}

// ---------------------------------------------------------------------------------------------
// Atomic saves.

TEST_F(CalibFileTest, SavingOverAFileKeepsTheOldOneAsBackup) {
  const std::string path = file("calib.yaml");
  CalibrationData first = PaperRigData();
  first.target_id = "first";
  CalibrationData second = PaperRigData();
  second.target_id = "second";
  second.cameras[0].rms_px = 0.5;

  save_calibration(path, first);
  EXPECT_FALSE(fs::exists(path + ".bak"));
  const std::string first_text = ReadText(path);
  save_calibration(path, second);
  EXPECT_EQ(ReadText(path + ".bak"), first_text);
  EXPECT_EQ(load_calibration(path).target_id, "second");
  EXPECT_EQ(load_calibration(path).cameras[0].rms_px, 0.5);
  EXPECT_EQ(load_calibration(path + ".bak").target_id, "first");

  // A third save replaces the backup with the second file.
  const std::string second_text = ReadText(path);
  save_calibration(path, first);
  EXPECT_EQ(ReadText(path + ".bak"), second_text);
  EXPECT_TRUE(TempFilesIn(dir_.path()).empty());
}

TEST_F(CalibFileTest, SavingIntoAMissingDirectoryThrowsAndNamesThePath) {
  const std::string path = file("no/such/dir/calib.yaml");
  try {
    save_calibration(path, PaperRigData());
    FAIL() << "no exception";
  } catch (const CalibError& e) {
    EXPECT_THAT(e.what(), HasSubstr(path));
    EXPECT_THAT(e.what(), HasSubstr("No such file or directory"));
  }
  EXPECT_FALSE(fs::exists(path));
  EXPECT_TRUE(TempFilesIn(dir_.path()).empty());
}

TEST_F(CalibFileTest, FailedSaveLeavesTheOldFileAndNoTemporary) {
  const std::string path = file("calib.yaml");
  save_calibration(path, PaperRigData());
  const std::string before = ReadText(path);
  // A non-empty directory where the backup goes: the backup fails after the temporary was written.
  fs::create_directories(path + ".bak/keep");
  CalibrationData other = PaperRigData();
  other.target_id = "other";
  try {
    save_calibration(path, other);
    FAIL() << "no exception";
  } catch (const CalibError& e) {
    EXPECT_THAT(e.what(), HasSubstr(path + ".bak"));
  }
  EXPECT_EQ(ReadText(path), before);
  EXPECT_TRUE(TempFilesIn(dir_.path()).empty());
}

TEST_F(CalibFileTest, SaveRemovesTheTemporaryOfAKilledWriter) {
  const std::string path = file("calib.yaml");
  // What a writer killed between create and rename leaves: a torn file under its pid, which no
  // process has any more (a child that has exited and been reaped).
  const pid_t dead = ::fork();
  if (dead == 0) ::_exit(0);
  ::waitpid(dead, nullptr, 0);
  const std::string torn = path + ".tmp." + std::to_string(dead);
  WriteText(torn, "%YAML:1.0\n---\nformat: stationd-cal");
  save_calibration(path, PaperRigData());
  EXPECT_FALSE(fs::exists(torn));
  EXPECT_TRUE(TempFilesIn(dir_.path()).empty());
  EXPECT_EQ(load_calibration(path).cameras.size(), 2u);
}

TEST_F(CalibFileTest, CameraMapKeepsItsKeyOrder) {
  // The file's layout is a contract (OpenCV users read it): the camera's own keys, then how well
  // it was estimated, in this order.
  const std::string path = file("order.yaml");
  save_calibration(path, PaperRigData());
  const std::string text = ReadText(path);
  std::size_t at = text.find("\nleft:\n");
  ASSERT_NE(at, std::string::npos);
  for (const char* key :
       {"   image_size: [ 1280, 1024 ]\n", "   model: pinhole\n", "   distortion_model: paper\n",
        "   camera_matrix: !!opencv-matrix\n", "   distortion_coefficients: !!opencv-matrix\n",
        "   R: !!opencv-matrix\n", "   t: !!opencv-matrix\n",
        "   rms_px: ", "   n_points: ", "   std:\n"}) {
    const std::size_t next = text.find(key, at);
    ASSERT_NE(next, std::string::npos) << key;
    at = next;
  }
}

TEST_F(CalibFileTest, InvalidDataIsNotSaved) {
  const std::string path = file("calib.yaml");
  {
    CalibrationData d = PaperRigData();
    d.cameras[1].camera.pose.R(0, 0) += 1e-3;
    try {
      save_calibration(path, d);
      FAIL() << "no exception";
    } catch (const CalibError& e) {
      EXPECT_THAT(e.what(), HasSubstr(path));
      EXPECT_THAT(e.what(), HasSubstr("right.R: not a rotation"));
    }
  }
  {
    CalibrationData d = PaperRigData();
    d.epipolar_rms_px = kNaN;
    EXPECT_THROW(save_calibration(path, d), CalibError);
  }
  {
    CalibrationData d = PaperRigData();
    d.rig.reset();
    EXPECT_THROW(save_calibration(path, d), CalibError);
  }
  {
    CalibrationData d = BrownSingleData();
    d.cameras[0].camera.name = "rig";  // would shadow the top-level key
    EXPECT_THROW(save_calibration(path, d), CalibError);
  }
  {
    CalibrationData d = BrownSingleData();
    d.cameras[0].std.cx = std::numeric_limits<double>::infinity();
    EXPECT_THROW(save_calibration(path, d), CalibError);
  }
  {
    CalibrationData d = BrownSingleData();
    d.target_id = "'quoted'";  // FileStorage would store it without its quotes
    EXPECT_THROW(save_calibration(path, d), CalibError);
  }
  EXPECT_FALSE(fs::exists(path));
  EXPECT_TRUE(TempFilesIn(dir_.path()).empty());
}

// ---------------------------------------------------------------------------------------------
// Load errors, on a hand-written file.

std::string CameraBlock(const std::string& name, const std::string& fx, const std::string& tx,
                        const std::string& rms) {
  return name +
         ":\n"
         "   image_size: [ 1280, 1024 ]\n"
         "   model: \"pinhole\"\n"
         "   distortion_model: \"paper\"\n"
         "   camera_matrix: !!opencv-matrix\n"
         "      rows: 3\n"
         "      cols: 3\n"
         "      dt: d\n"
         "      data: [ " +
         fx +
         ", -2.5, 645.5, 0., 1675.5, 504.5, 0., 0., 1. ]\n"
         "   distortion_coefficients: !!opencv-matrix\n"
         "      rows: 1\n"
         "      cols: 2\n"
         "      dt: d\n"
         "      data: [ -1.25e-09, 2.25e-09 ]\n"
         "   R: !!opencv-matrix\n"
         "      rows: 3\n"
         "      cols: 3\n"
         "      dt: d\n"
         "      data: [ 0., 1., 0., 0., 0., -1., -1., 0., 0. ]\n"
         "   t: !!opencv-matrix\n"
         "      rows: 3\n"
         "      cols: 1\n"
         "      dt: d\n"
         "      data: [ " +
         tx +
         ", 14.75, 589.75 ]\n"
         "   rms_px: " +
         rms +
         "\n"
         "   n_points: 120\n"
         "   std:\n"
         "      fx: 1.5\n"
         "      fy: 1.625\n"
         "      skew: 0.25\n"
         "      cx: .nan\n"
         "      cy: 0.875\n"
         "      distortion: !!opencv-matrix\n"
         "         rows: 1\n"
         "         cols: 2\n"
         "         dt: d\n"
         "         data: [ 1.5e-11, .nan ]\n"
         "      rotation: !!opencv-matrix\n"
         "         rows: 3\n"
         "         cols: 1\n"
         "         dt: d\n"
         "         data: [ 1.0e-4, 2.0e-4, 3.0e-4 ]\n"
         "      t: !!opencv-matrix\n"
         "         rows: 3\n"
         "         cols: 1\n"
         "         dt: d\n"
         "         data: [ 0.01, 0.02, 0.03 ]\n";
}

const char kHeader[] =
    "%YAML:1.0\n"
    "---\n"
    "format: \"stationd-calibration\"\n"
    "format_version: 1\n"
    "software_version: \"0.1.0\"\n"
    "created: \"2026-12-12T12:00:00Z\"\n"
    "target_id: \"paper-two-plane-dots\"\n";

const char kRig[] =
    "rig:\n"
    "   R: !!opencv-matrix\n"
    "      rows: 3\n"
    "      cols: 3\n"
    "      dt: d\n"
    "      data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]\n"
    "   t: !!opencv-matrix\n"
    "      rows: 3\n"
    "      cols: 1\n"
    "      dt: d\n"
    "      data: [ 10., 0., 0. ]\n"
    "   baseline_mm: 10.\n"
    "   convergence_deg: 0.\n"
    "   epipolar_rms_px: 0.0625\n";

std::string GoodStereoText() {
  return std::string(kHeader) + "camera_names: [ \"left\", \"right\" ]\n" +
         CameraBlock("left", "1670.5", "-137.5", "0.125") +
         CameraBlock("right", "1673.5", "-127.5", "0.25") + kRig;
}

std::string GoodSingleText() {
  return std::string(kHeader) + "camera_names: [ \"camera\" ]\n" +
         CameraBlock("camera", "1670.5", "-137.5", "0.125");
}

class LoadErrorTest : public CalibFileTest {
 protected:
  // Writes the text to calib.yaml and returns the load error, after checking it names the file.
  std::string ErrorFor(const std::string& text) {
    const std::string path = file("calib.yaml");
    WriteText(path, text);
    const std::string message = LoadError(path);
    EXPECT_THAT(message, HasSubstr(path + ": "));
    return message;
  }
};

TEST_F(LoadErrorTest, HandWrittenFilesLoad) {
  WriteText(file("stereo.yaml"), GoodStereoText());
  const CalibrationData d = load_calibration(file("stereo.yaml"));
  ASSERT_EQ(d.cameras.size(), 2u);
  EXPECT_EQ(d.cameras[0].camera.intrinsics.fx, 1670.5);
  EXPECT_EQ(d.cameras[0].camera.intrinsics.skew, -2.5);
  EXPECT_EQ(d.cameras[1].camera.pose.t.x(), -127.5);
  EXPECT_EQ(d.cameras[1].rms_px, 0.25);
  EXPECT_EQ(d.cameras[0].camera.dist[1], 2.25e-09);
  EXPECT_TRUE(std::isnan(d.cameras[0].std.cx));  // std may be NaN
  EXPECT_TRUE(std::isnan(d.cameras[0].std.dist[1]));
  ASSERT_TRUE(d.rig.has_value());
  EXPECT_EQ(d.rig->baseline_mm, 10.0);
  EXPECT_EQ(d.epipolar_rms_px, 0.0625);
  EXPECT_EQ(d.target_id, "paper-two-plane-dots");

  WriteText(file("single.yaml"), GoodSingleText());
  const CalibrationData s = load_calibration(file("single.yaml"));
  ASSERT_EQ(s.cameras.size(), 1u);
  EXPECT_EQ(s.cameras[0].camera.name, "camera");
  EXPECT_FALSE(s.rig.has_value());
}

TEST_F(LoadErrorTest, MissingFile) {
  const std::string path = file("absent.yaml");
  EXPECT_EQ(LoadError(path), "calibration file '" + path +
                                 "' does not exist; check the path, or create it with "
                                 "`stationctl calibrate`");
}

TEST_F(LoadErrorTest, DirectoryIsCalledADirectory) {
  const std::string path = file("dir.yaml");
  fs::create_directories(path);
  EXPECT_EQ(LoadError(path),
            "calibration file '" + path + "' is a directory, not a file; give the file in it");
}

TEST_F(LoadErrorTest, FifoIsRefusedWithoutBlocking) {
  const std::string path = file("fifo.yaml");
  ASSERT_EQ(::mkfifo(path.c_str(), 0600), 0);
  ::alarm(60);  // a load blocked on the FIFO fails the test (SIGALRM) instead of hanging it
  EXPECT_EQ(LoadError(path),
            "calibration file '" + path + "' is a FIFO, not a regular file; give a regular file");
  ::alarm(0);
  EXPECT_THAT(LoadError("/dev/zero"), HasSubstr("is a character device, not a regular file"));
}

TEST_F(LoadErrorTest, OversizedFileIsRefusedBeforeItIsRead) {
  const std::string path = file("big.yaml");
  WriteText(path, GoodStereoText());
  fs::resize_file(path, (1u << 20) + 1);
  EXPECT_THAT(LoadError(path), HasSubstr("is 1048577 bytes, more than the limit of 1048576"));
}

TEST_F(LoadErrorTest, ImageGivenAsCalibrationIsNamedWithoutBackupAdvice) {
  const std::string path = file("left.png");
  WriteText(path, std::string("\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR", 16));
  const std::string m = LoadError(path);
  EXPECT_EQ(m, path +
                   ": is not a calibration file (it looks like a PNG image); pass the "
                   "calibration file, a YAML file written by `stationctl calibrate`");
  EXPECT_THAT(m, Not(HasSubstr(".bak")));
  EXPECT_THAT(ErrorFor(std::string("abc\0def", 7)), HasSubstr("it looks like a binary file"));
  EXPECT_THAT(ErrorFor("P5 4 4 255\n0123456789abcdef"), HasSubstr("it looks like a PNM image"));
}

TEST_F(LoadErrorTest, NotYaml) {
  EXPECT_THAT(ErrorFor("hello, this is not a calibration\n"), HasSubstr("not a YAML"));
  EXPECT_THAT(ErrorFor("{\"format\": \"stationd-calibration\"}\n"), HasSubstr("not a YAML"));
  EXPECT_THAT(ErrorFor(""), HasSubstr("not a YAML"));
  // YAML header but broken syntax: cv::FileStorage throws, the message keeps its line number.
  const std::string m =
      ErrorFor(Edit(GoodStereoText(), "camera_names", "[ \"left\", \"right\" ]", "[ left, right"));
  EXPECT_THAT(m, HasSubstr("not valid YAML: line"));
  EXPECT_THAT(ErrorFor("%YAML:1.0\n---\n- 1\n- 2\n"), HasSubstr("expected a map of fields"));
}

TEST_F(LoadErrorTest, WrongFormat) {
  const std::string m =
      ErrorFor(Edit(GoodStereoText(), "format:", "stationd-calibration", "mrcal"));
  EXPECT_THAT(m, HasSubstr("format: expected \"stationd-calibration\", got the string \"mrcal\""));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "format:", "format:", "formats:")),
              HasSubstr("format: expected \"stationd-calibration\", got nothing"));
}

TEST_F(LoadErrorTest, UnsupportedFormatVersion) {
  const std::string m = ErrorFor(Edit(GoodStereoText(), "format_version", "1", "2"));
  EXPECT_THAT(m, HasSubstr("format_version: version 2 is not supported"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "format_version", "1", "\"1\"")),
              HasSubstr("format_version: expected an integer, got the string \"1\""));
}

TEST_F(LoadErrorTest, MissingField) {
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "   rms_px: 0.125\n", "")),
              HasSubstr("left.rms_px: missing"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "      fy: 1.625\n", "")),
              HasSubstr("right.std.fy: missing"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "target_id", "target_id", "target")),
              HasSubstr("target_id: missing"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "rig:", "   baseline_mm: 10.\n", "")),
              HasSubstr("rig.baseline_mm: missing"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "      dt: d\n", "")),
              HasSubstr("left.camera_matrix.dt: missing"));
}

TEST_F(LoadErrorTest, WrongType) {
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "rms_px: 0.125", "rms_px: small")),
              HasSubstr("left.rms_px: expected a number, got the string \"small\""));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "n_points: 120", "n_points: 120.5")),
              HasSubstr("right.n_points: expected an integer, got the real number 120.5"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "model: \"pinhole\"", "model: 3")),
              HasSubstr("left.model: expected a string, got the integer 3"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "[ 1280, 1024 ]", "1280")),
              HasSubstr("left.image_size: expected [ width, height ]"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "645.5", "\"x\"")),
              HasSubstr("left.camera_matrix: entry (0, 2): expected a number"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "   std:\n", "   std: 3\n   unused:\n")),
              HasSubstr("right.std: expected a map"));
}

TEST_F(LoadErrorTest, WrongMatrixSize) {
  const std::string text =
      Edit(Edit(GoodStereoText(), "left:", "      cols: 3\n", "      cols: 2\n"),
           "left:", "1670.5, -2.5, 645.5, 0., 1675.5, 504.5, 0., 0., 1.",
           "1670.5, -2.5, 0., 1675.5, 0., 0.");
  EXPECT_THAT(ErrorFor(text), HasSubstr("left.camera_matrix: expected a 3x3 matrix, got 3x2"));
  // The declared size is right but the data is short.
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "14.75, 589.75 ]", "14.75 ]")),
              HasSubstr("right.t.data: expected a sequence of 3 numbers"));
}

TEST_F(LoadErrorTest, NonFiniteNumber) {
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "-137.5", ".inf")),
              HasSubstr("left.t: entry (0, 0): must be a finite number, got inf"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "rms_px: 0.25", "rms_px: .nan")),
              HasSubstr("right.rms_px: must be a finite number"));
  EXPECT_THAT(
      ErrorFor(Edit(GoodStereoText(), "rig:", "epipolar_rms_px: 0.0625", "epipolar_rms_px: .nan")),
      HasSubstr("rig.epipolar_rms_px: must be a finite number"));
  // A standard deviation may be NaN but not infinite.
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "cx: .nan", "cx: .inf")),
              HasSubstr("left.std.cx: a standard deviation must be finite"));
}

TEST_F(LoadErrorTest, RIsNotARotation) {
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "0., 1., 0., 0., 0., -1.",
                            "0., 1.01, 0., 0., 0., -1.")),
              HasSubstr("right.R: not a rotation: max |R^T R - I|"));
  // Orthonormal, but a reflection.
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "-1., 0., 0. ]", "1., 0., 0. ]")),
              HasSubstr("left.R: not a rotation: det(R) = -1"));
  EXPECT_THAT(
      ErrorFor(Edit(GoodStereoText(), "rig:", "1., 0., 0., 0., 1., 0.", "2., 0., 0., 0., 1., 0.")),
      HasSubstr("rig.R: not a rotation"));
}

TEST_F(LoadErrorTest, UnknownDistortionModel) {
  const std::string m = ErrorFor(Edit(GoodStereoText(), "left:", "distortion_model: \"paper\"",
                                      "distortion_model: \"fisheye\""));
  EXPECT_THAT(m, HasSubstr("left.distortion_model: unknown distortion model \"fisheye\""));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "model: \"pinhole\"", "model: \"fish\"")),
              HasSubstr("left.model: unknown camera model \"fish\""));
}

TEST_F(LoadErrorTest, NonPositiveFocalLength) {
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "[ 1673.5,", "[ -1673.5,")),
              HasSubstr("right.camera_matrix: fx must be positive, got -1673.5"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "1675.5", "0.")),
              HasSubstr("left.camera_matrix: fy must be positive, got 0"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "0., 0., 1. ]", "0., 0., 2. ]")),
              HasSubstr("left.camera_matrix: expected [ fx, skew, cx, 0, fy, cy, 0, 0, 1 ]"));
}

TEST_F(LoadErrorTest, NegativeImageSize) {
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "[ 1280, 1024 ]", "[ 1280, -1024 ]")),
              HasSubstr("right.image_size: cannot be negative"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "[ 1280, 1024 ]", "[ 1280, 0 ]")),
              HasSubstr("right.image_size: give both width and height"));
}

TEST_F(LoadErrorTest, CameraMapMissing) {
  const std::string m = ErrorFor(Edit(GoodStereoText(), "\nright:", "right:", "spare:"));
  EXPECT_THAT(m, HasSubstr("right: missing: camera_names lists this camera"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "camera_names", "\"right\"", "\"left\"")),
              HasSubstr("camera_names: \"left\" is listed twice"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "camera_names", "[ \"left\", \"right\" ]",
                            "[ \"right\", \"left\" ]")),
              HasSubstr("camera_names: a two-camera file names its cameras [ left, right ]"));
}

TEST_F(LoadErrorTest, WrongDistortionCoefficientCount) {
  // A brown model needs five coefficients; the file still has the paper model's two.
  const std::string m = ErrorFor(Edit(GoodStereoText(), "left:", "distortion_model: \"paper\"",
                                      "distortion_model: \"brown\""));
  EXPECT_THAT(m, HasSubstr("left.distortion_coefficients: expected a 1x5 matrix for "
                           "distortion_model brown (k1 k2 p1 p2 k3), got 1x2"));
  std::string none = Edit(GoodSingleText(), "camera:", "\"paper\"", "\"none\"");
  none = Edit(none, "distortion_coefficients", "cols: 2", "cols: 5");
  none = Edit(none, "distortion_coefficients", "[ -1.25e-09, 2.25e-09 ]", "[ 0, 0, 0, 0, 1e-3 ]");
  none = Edit(none, "distortion:", "cols: 2", "cols: 5");
  none = Edit(none, "distortion:", "[ 1.5e-11, .nan ]", "[ 0, 0, 0, 0, 0 ]");
  EXPECT_THAT(ErrorFor(none), HasSubstr("camera.distortion_coefficients: distortion_model none "
                                        "has no distortion, expected five zeros"));
}

TEST_F(LoadErrorTest, NegativePointCount) {
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "n_points: 120", "n_points: -1")),
              HasSubstr("right.n_points: cannot be negative, got -1"));
}

TEST_F(LoadErrorTest, RigWithOneCamera) {
  EXPECT_THAT(ErrorFor(GoodSingleText() + kRig),
              HasSubstr("rig: present, but the file has only one camera"));
}

TEST_F(LoadErrorTest, RigMissingWithTwoCameras) {
  const std::string text = GoodStereoText();
  EXPECT_THAT(ErrorFor(text.substr(0, text.find("rig:"))),
              HasSubstr("rig: missing: a file with two cameras needs the rig"));
}

TEST_F(LoadErrorTest, RepeatedKey) {
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "   n_points: 120\n",
                            "   n_points: 120\n   n_points: 7\n")),
              HasSubstr("left.n_points: the key is given twice"));
}

TEST_F(LoadErrorTest, MessagesSayWhatToDo) {
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "rms_px: 0.125", "rms_px: small")),
              HasSubstr("fix the field, or recalibrate with `stationctl calibrate`"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "   rms_px: 0.125\n", "")),
              HasSubstr("add the field"));
}

TEST_F(LoadErrorTest, IntegersOutOfRangeAreRefusedNotWrapped) {
  // cv::FileStorage alone would read 99999999999 as 1215752191.
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "[ 1280, 1024 ]", "[ 99999999999, 1024 ]")),
              HasSubstr("left.image_size: line 10: the integer 99999999999 is out of range (an "
                        "integer here is at most 2147483647)"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "n_points: 120", "n_points: -3000000000")),
              HasSubstr("right.n_points: line"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "rows: 3", "rows: 0x100000003")),
              HasSubstr("left.camera_matrix.rows: line 14: the integer 0x100000003"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "format_version", "1", "4294967297")),
              HasSubstr("format_version: line 4: the integer 4294967297 is out of range"));
  // Found by fuzz/fuzz_calib_file: more digits than a long long holds (the clamp overflowed).
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "[ 1280, 1024 ]",
                            "[ 2147483648044999999999, 1024 ]")),
              HasSubstr("the integer 2147483648044999999999 is out of range"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "rows: 3", "rows: 0xffffffffffffffffffff")),
              HasSubstr("the integer 0xffffffffffffffffffff is out of range"));
  // In range but beyond a camera's size.
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "[ 1280, 1024 ]", "[ 70000, 1 ]")),
              HasSubstr("left.image_size: [ 70000, 1 ] is beyond the limit of 65535 pixels a side "
                        "and 67108864 pixels in all"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "[ 1280, 1024 ]", "[ 10000, 10000 ]")),
              HasSubstr("beyond the limit"));
  // A number that merely contains many digits inside a string is not an integer.
  const std::string text =
      Edit(GoodStereoText(), "target_id", "\"paper-two-plane-dots\"", "\"lot 99999999999\"");
  WriteText(file("s.yaml"), text);
  EXPECT_EQ(load_calibration(file("s.yaml")).target_id, "lot 99999999999");
}

TEST_F(LoadErrorTest, NanAnywhereNamesTheField) {
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "rms_px: 0.125", "rms_px: .nan")),
              HasSubstr("left.rms_px: must be a finite number, got nan"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "left:", "[ 1280, 1024 ]", "[ .nan, 1024 ]")),
              HasSubstr("left.image_size: expected an integer, got the real number nan"));
  EXPECT_THAT(
      ErrorFor(Edit(GoodStereoText(), "rig:", "convergence_deg: 0.", "convergence_deg: .nan")),
      HasSubstr("rig.convergence_deg: must be a finite number, got nan"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "right:", "-127.5", ".nan")),
              HasSubstr("right.t: entry (0, 0): must be a finite number, got nan"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "rig:", "[ 10., 0., 0. ]", "[ 10., .nan, 0. ]")),
              HasSubstr("rig.t: entry (1, 0): must be a finite number, got nan"));
}

TEST_F(LoadErrorTest, CoincidentCamerasAreRefusedWithTheNumbers) {
  std::string text = Edit(GoodStereoText(), "right:", "-127.5", "-137.5");
  text = Edit(text, "rig:", "[ 10., 0., 0. ]", "[ 0., 0., 0. ]");
  text = Edit(text, "rig:", "baseline_mm: 10.", "baseline_mm: 0.");
  const std::string m = ErrorFor(text);
  EXPECT_THAT(m, HasSubstr("right.t: the cameras coincide: their centres [ 589.75, 137.5, "
                           "14.75 ] and [ 589.75, 137.5, 14.75 ] mm are 0 mm apart, less "
                           "than 0.001 mm"));
  // 0.5 um apart is still one camera.
  EXPECT_THAT(ErrorFor(Edit(Edit(text, "right:", "-137.5", "-137.4995"), "rig:", "[ 0., 0., 0. ]",
                            "[ 5e-4, 0., 0. ]")),
              HasSubstr("0.0005 mm apart, less than 0.001 mm"));
}

TEST_F(LoadErrorTest, RigThatContradictsTheCameraPosesIsRefused) {
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "rig:", "[ 10., 0., 0. ]", "[ -100., 0., 0. ]")),
              HasSubstr("rig.t: is [ -100, 0, 0 ] mm, but the camera poses give [ 10, 0, 0 ] mm "
                        "(110 mm apart"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "rig:", "baseline_mm: 10.", "baseline_mm: 12.")),
              HasSubstr("rig.baseline_mm: is 12 mm, but the camera poses are 10 mm apart"));
  EXPECT_THAT(
      ErrorFor(Edit(GoodStereoText(), "rig:", "[ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]",
                    "[ 0., 1., 0., -1., 0., 0., 0., 0., 1. ]")),
      HasSubstr(
          "rig.R: contradicts the camera poses (right.R left.R^T): entries differ by up to 1"));
  EXPECT_THAT(
      ErrorFor(Edit(GoodStereoText(), "rig:", "convergence_deg: 0.", "convergence_deg: 5.")),
      HasSubstr("rig.convergence_deg: is 5 deg, but the camera poses give 0 deg"));
  EXPECT_THAT(ErrorFor(Edit(GoodStereoText(), "rig:", "[ 10., 0., 0. ]", "[ -100., 0., 0. ]")),
              HasSubstr("restore the file as saved, or recalibrate"));
}

// ---------------------------------------------------------------------------------------------
// The optional laser_plane node.

LaserPlane SheetPlane() {
  LaserPlane p;
  p.point = Eigen::Vector3d(70.125, 120.0625, 35.3333333333333333);
  p.normal = Eigen::Vector3d(0.0523, 0.9985, -0.0175).normalized();
  p.sigma_offset_mm = 0.00123456789;
  p.sigma_tilt_deg = Eigen::Vector2d(0.0034567, 0.0123456);
  p.rms_mm = 0.0187654321;
  p.points = 517;
  p.source = "target images";
  return p;
}

const char kLaserPlane[] =
    "laser_plane:\n"
    "   point: !!opencv-matrix\n"
    "      rows: 3\n"
    "      cols: 1\n"
    "      dt: d\n"
    "      data: [ 70., 120., 35. ]\n"
    "   normal: !!opencv-matrix\n"
    "      rows: 3\n"
    "      cols: 1\n"
    "      dt: d\n"
    "      data: [ 0., 1., 0. ]\n"
    "   sigma_offset_mm: 0.001\n"
    "   sigma_tilt_deg: !!opencv-matrix\n"
    "      rows: 1\n"
    "      cols: 2\n"
    "      dt: d\n"
    "      data: [ 0.003, 0.0125 ]\n"
    "   rms_mm: 0.02\n"
    "   points: 500\n"
    "   source: \"target images\"\n";

TEST_F(CalibFileTest, LaserPlaneRoundTripsEveryField) {
  CalibrationData d = PaperRigData();
  d.laser_plane = SheetPlane();
  const std::string path = file("calib.yaml");
  save_calibration(path, d);
  const CalibrationData back = load_calibration(path);
  ExpectDataEqual(d, back);
  ASSERT_TRUE(back.laser_plane.has_value());
  const LaserPlane& a = *d.laser_plane;
  const LaserPlane& b = *back.laser_plane;
  // 17 significant digits: bit for bit, as the cameras' numbers.
  EXPECT_EQ(b.point, a.point);
  EXPECT_NEAR((b.normal - a.normal).norm(), 0.0, 1e-15);  // normalised again on load
  EXPECT_EQ(b.sigma_offset_mm, a.sigma_offset_mm);
  EXPECT_EQ(b.sigma_tilt_deg, a.sigma_tilt_deg);
  EXPECT_EQ(b.rms_mm, a.rms_mm);
  EXPECT_EQ(b.points, a.points);
  EXPECT_EQ(b.source, a.source);
  const std::string text = ReadText(path);
  EXPECT_THAT(text, HasSubstr("format_version: 1\n"));  // an optional node keeps version 1
  EXPECT_THAT(text, HasSubstr("laser_plane:\n"));
  EXPECT_THAT(text, HasSubstr("source: target images\n"));

  // Not computed: NaN standard deviations survive, as the cameras' do.
  d.laser_plane->sigma_tilt_deg[1] = kNaN;
  d.laser_plane->source = "cylinder";
  save_calibration(path, d);
  const CalibrationData nan_back = load_calibration(path);
  EXPECT_TRUE(std::isnan(nan_back.laser_plane->sigma_tilt_deg[1]));
  EXPECT_EQ(nan_back.laser_plane->source, "cylinder");
}

TEST_F(CalibFileTest, FilesWithoutTheLaserPlaneLoadAsBefore) {
  const CalibrationData d = PaperRigData();
  const std::string path = file("calib.yaml");
  save_calibration(path, d);
  EXPECT_THAT(ReadText(path), Not(HasSubstr("laser_plane")));
  const CalibrationData back = load_calibration(path);
  ExpectDataEqual(d, back);
  EXPECT_FALSE(back.laser_plane.has_value());
}

TEST_F(CalibFileTest, InvalidLaserPlaneIsNotSaved) {
  const std::string path = file("calib.yaml");
  CalibrationData d = PaperRigData();
  d.laser_plane = SheetPlane();
  d.laser_plane->normal *= 1.001;
  try {
    save_calibration(path, d);
    FAIL() << "no exception";
  } catch (const CalibError& e) {
    EXPECT_THAT(e.what(), HasSubstr("laser_plane.normal"));
  }
  EXPECT_FALSE(fs::exists(path));
}

TEST_F(LoadErrorTest, HandWrittenLaserPlaneLoads) {
  WriteText(file("laser.yaml"), GoodStereoText() + kLaserPlane);
  const CalibrationData d = load_calibration(file("laser.yaml"));
  ASSERT_TRUE(d.laser_plane.has_value());
  EXPECT_EQ(d.laser_plane->point, Eigen::Vector3d(70.0, 120.0, 35.0));
  EXPECT_EQ(d.laser_plane->normal, Eigen::Vector3d(0.0, 1.0, 0.0));
  EXPECT_EQ(d.laser_plane->sigma_tilt_deg, Eigen::Vector2d(0.003, 0.0125));
  EXPECT_EQ(d.laser_plane->points, 500);
  // A normal within 1e-6 of unit length is normalised on load.
  WriteText(file("near.yaml"), Edit(GoodStereoText() + kLaserPlane,
                                    "laser_plane:", "[ 0., 1., 0. ]", "[ 0., 1.0000005, 0. ]"));
  EXPECT_EQ(load_calibration(file("near.yaml")).laser_plane->normal, Eigen::Vector3d::UnitY());
}

TEST_F(LoadErrorTest, BadLaserPlaneFieldsAreNamed) {
  const std::string good = GoodStereoText() + kLaserPlane;
  const std::string a = "laser_plane:";
  EXPECT_THAT(ErrorFor(Edit(good, a, "[ 0., 1., 0. ]", "[ 0., 2., 0. ]")),
              HasSubstr("laser_plane.normal: is [ 0, 2, 0 ], of length 2: a normal must be a unit "
                        "vector"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "[ 0., 1., 0. ]", "[ 0., 0., 0. ]")),
              HasSubstr("laser_plane.normal"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "[ 70., 120., 35. ]", "[ 70., .nan, 35. ]")),
              HasSubstr("laser_plane.point"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "sigma_offset_mm: 0.001", "sigma_offset_mm: -0.001")),
              HasSubstr("laser_plane.sigma_offset_mm: a standard deviation cannot be negative"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "[ 0.003, 0.0125 ]", "[ 0.003, -1. ]")),
              HasSubstr("laser_plane.sigma_tilt_deg: a standard deviation cannot be negative"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "[ 0.003, 0.0125 ]", "[ 0.003 ]")),
              HasSubstr("laser_plane.sigma_tilt_deg"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "rms_mm: 0.02", "rms_mm: -0.02")),
              HasSubstr("laser_plane.rms_mm: cannot be negative"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "rms_mm: 0.02\n", "")),
              HasSubstr("laser_plane.rms_mm: missing"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "points: 500", "points: 2")),
              HasSubstr("laser_plane.points: a plane is fitted to 3 points at least, got 2"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "\"target images\"", "\"guess\"")),
              HasSubstr("laser_plane.source: expected \"target images\", \"cylinder\" or "
                        "\"online\", got \"guess\""));
  EXPECT_THAT(ErrorFor(GoodStereoText() + "laser_plane: 3\n"),
              HasSubstr("laser_plane: expected a map"));
  // A camera cannot take the node's name.
  EXPECT_THAT(ErrorFor(Edit(Edit(GoodSingleText(), "camera_names", "\"camera\"", "\"laser_plane\""),
                            "camera:", "camera:", "laser_plane:")),
              HasSubstr("is a top-level key of the file"));
}

// The optional per-camera covariance node.
// A covariance with recognisable entries: variance 2 + i on the diagonal, 0.5 between fx and cx,
// and a fixed parameter (dist4) with a zero row and column.
CameraCovariance MarkedCovariance() {
  CameraCovariance m = CameraCovariance::Zero();
  for (int i = 0; i < kCameraParameterCount; ++i) m(i, i) = 2.0 + i;
  m(kCovFx, kCovCx) = m(kCovCx, kCovFx) = 0.5;
  m(kCovDistortion + 4, kCovDistortion + 4) = 0.0;
  m(kCovRotation, kCovT + 2) = m(kCovT + 2, kCovRotation) = 1.0 / 3.0;
  return m;
}

TEST_F(CalibFileTest, CameraCovarianceRoundTripsAndIsOptional) {
  CalibrationData d = PaperRigData();
  d.cameras[0].covariance = MarkedCovariance();
  const std::string path = file("calib.yaml");
  save_calibration(path, d);
  EXPECT_THAT(ReadText(path), HasSubstr("covariance: !!opencv-matrix"));
  const CalibrationData back = load_calibration(path);
  ExpectDataEqual(d, back);
  ASSERT_TRUE(back.cameras[0].covariance.has_value());
  EXPECT_EQ(*back.cameras[0].covariance, *d.cameras[0].covariance);  // 17 digits: exact
  EXPECT_FALSE(back.cameras[1].covariance.has_value());
  // Without the node in either camera, the file has none and loads as before.
  const CalibrationData plain = PaperRigData();
  save_calibration(path, plain);
  EXPECT_THAT(ReadText(path), Not(HasSubstr("covariance")));
  EXPECT_FALSE(load_calibration(path).cameras[0].covariance.has_value());
}

TEST(CalibrationData, RecordTakesTheCovarianceWhenItWasComputed) {
  CameraCalibration c;
  c.camera = paper_rig().left;
  c.covariance = MarkedCovariance();
  c.covariance_ok = true;
  ASSERT_TRUE(make_record(c).covariance.has_value());
  EXPECT_EQ(*make_record(c).covariance, MarkedCovariance());
  c.covariance_ok = false;
  EXPECT_FALSE(make_record(c).covariance.has_value());
}

TEST_F(CalibFileTest, InvalidCovarianceIsNotSaved) {
  const std::string path = file("calib.yaml");
  CalibrationData d = PaperRigData();
  d.cameras[1].covariance = MarkedCovariance();
  (*d.cameras[1].covariance)(kCovCy, kCovCy) = -1.0;
  try {
    save_calibration(path, d);
    FAIL() << "no exception";
  } catch (const CalibError& e) {
    EXPECT_THAT(e.what(), HasSubstr("right.covariance: a variance cannot be negative"));
    EXPECT_THAT(e.what(), HasSubstr("for cy (row 4)"));
  }
  EXPECT_FALSE(fs::exists(path));
}

TEST_F(LoadErrorTest, BadCovarianceIsNamed) {
  CalibrationData d = PaperRigData();
  d.cameras[0].covariance = MarkedCovariance();
  save_calibration(file("good.yaml"), d);
  const std::string good = ReadText(file("good.yaml"));
  const std::string a = "covariance:";
  // fx-cx is 0.5 on both sides; one side changed breaks the symmetry.
  const std::string half = "5.0000000000000000e-01";
  ASSERT_THAT(good, HasSubstr(half));
  EXPECT_THAT(ErrorFor(Edit(good, a, half, "6.0000000000000000e-01")),
              HasSubstr("left.covariance: not symmetric: row 0 column 3"));
  EXPECT_THAT(ErrorFor(Edit(good, a, half, ".nan")), HasSubstr("left.covariance"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "[ 2., ", "[ -2., ")),
              HasSubstr("left.covariance: a variance cannot be negative"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "rows: 16", "rows: 8")), HasSubstr("left.covariance"));
  EXPECT_THAT(ErrorFor(Edit(good, a, "!!opencv-matrix", "3\n   unused: !!opencv-matrix")),
              HasSubstr("left.covariance"));
}

}  // namespace
}  // namespace station::calib
