// Target detection on images rendered by station-sim (sim/render.h) with their truth.json: the
// paper rig's two-plane target, dots and corners, at the sensor's default noise; rotations,
// calibration from the images, failures and overlays. Limits are stated in each test.
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <optional>
#include <string>
#include <tuple>
#include <vector>

#include <gtest/gtest.h>
#include <Eigen/Geometry>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "calib/calib_file.h"
#include "calib/error.h"
#include "calib/paper_rig.h"
#include "calib/perspective_bias.h"
#include "calib/target.h"
#include "calib/target_detect.h"
#include "calib/triangulate.h"

namespace station::calib {
namespace {

namespace fs = std::filesystem;

// Limits (px, mm, relative). Detection against truth.json: the dots after the perspective
// correction with the true camera, and before it against the true outline centroids.
constexpr double kDotRmsPx = 0.03;
constexpr double kCornerRmsPx = 0.05;
// Calibration from the two images.
constexpr double kCalibRmsPx = 0.1;
constexpr double kFocalRelative = 1e-3;
constexpr double kPrincipalPointPx = 1.0;
constexpr double kTriangulationRmsMm = 0.02;

const char* feature_name(TargetFeature f) { return f == TargetFeature::kDots ? "dots" : "corners"; }

fs::path scratch_dir(const std::string& name) {
  const fs::path dir =
      fs::temp_directory_path() / ("station_detect_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

// Turns a camera about its optical axis (R' = Rz(angle) R, t' = Rz(angle) t) and moves its
// principal point so that the target's image stays centred in the frame.
Camera rolled(Camera c, const Target& target, double deg) {
  const Eigen::Matrix3d Rz =
      Eigen::AngleAxisd(deg * M_PI / 180.0, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  c.pose.R = Rz * c.pose.R;
  c.pose.t = Rz * c.pose.t;
  if (deg == 0.0) return c;
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e9), hi = -lo;
  for (const auto& X : target.points()) {
    const Eigen::Vector2d p = *c.project(X);
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  const Eigen::Vector2d shift =
      Eigen::Vector2d(c.image_size.width - 1, c.image_size.height - 1) / 2.0 - (lo + hi) / 2.0;
  c.intrinsics.cx += shift.x();
  c.intrinsics.cy += shift.y();
  return c;
}

void write_matrix(cv::FileStorage& fs, const char* key, const Eigen::MatrixXd& m) {
  cv::Mat mat(static_cast<int>(m.rows()), static_cast<int>(m.cols()), CV_64F);
  for (int r = 0; r < mat.rows; ++r) {
    for (int c = 0; c < mat.cols; ++c) mat.at<double>(r, c) = m(r, c);
  }
  fs << key << mat;
}

// A rig file for station-sim (sim/rig_file.h layout) with the default sensor.
void write_rig(const fs::path& path, const Camera& left, const Camera& right) {
  cv::FileStorage fs(path.string(), cv::FileStorage::WRITE);
  fs << "format"
     << "stationd-sim-rig"
     << "format_version" << 1 << "id"
     << "test-rig";
  for (const Camera* c : {&left, &right}) {
    fs << (c == &left ? "left" : "right") << "{";
    fs << "image_size"
       << "[" << c->image_size.width << c->image_size.height << "]";
    fs << "distortion_model" << std::string(to_string(c->model));
    write_matrix(fs, "camera_matrix", c->intrinsics.matrix());
    Eigen::MatrixXd d(1, 2);
    d << c->dist[0], c->dist[1];
    write_matrix(fs, "distortion_coefficients", d);
    write_matrix(fs, "R", c->pose.R);
    write_matrix(fs, "t", c->pose.t);
    fs << "bit_depth" << 8 << "exposure_us" << 1000.0 << "full_well_e" << 10000.0 << "read_noise_dn"
       << 2.0 << "psf_sigma_px" << 0.7 << "gain" << 1.0;
    fs << "}";
  }
}

struct Render {
  bool ok = false;
  std::string error;
  fs::path dir;
  Target target;
  cv::Mat left, right;
  Camera left_camera, right_camera;  // the truth
  nlohmann::json truth;
};

// Renders the paper target (default noise) with `station-sim render`, for the paper rig turned
// by roll_deg about both optical axes.
Render render(const std::string& name, TargetFeature feature, double roll_deg = 0.0) {
  Render r;
  r.dir = scratch_dir(name);
  r.target = paper_target(feature);
  const std::string sim = std::string(STATION_BINARY_DIR) + "/sim/station-sim";
  if (!fs::exists(sim)) {
    r.error = sim + " is missing: build the station-sim target first";
    return r;
  }
  std::string command = sim + " render --scene target --variant " + feature_name(feature) +
                        " --seed 1 --out " + (r.dir / "render").string();
  if (roll_deg != 0.0) {
    const StereoRig rig = paper_rig();
    write_rig(r.dir / "rig.yaml", rolled(rig.left, r.target, roll_deg),
              rolled(rig.right, r.target, roll_deg));
    command += " --rig " + (r.dir / "rig.yaml").string();
  }
  command += " > " + (r.dir / "sim.log").string() + " 2>&1";
  const int status = std::system(command.c_str());
  if (status != 0) {
    std::ifstream log(r.dir / "sim.log");
    r.error = "station-sim failed: " + command + "\n" +
              std::string(std::istreambuf_iterator<char>(log), {});
    return r;
  }
  const fs::path out = r.dir / "render";
  r.left = load_target_image((out / "left.png").string());
  r.right = load_target_image((out / "right.png").string());
  const CalibrationData truth_calib = load_calibration((out / "calib.yaml").string());
  r.left_camera = truth_calib.find("left")->camera;
  r.right_camera = truth_calib.find("right")->camera;
  r.truth = nlohmann::json::parse(std::ifstream(out / "truth.json"));
  r.ok = true;
  return r;
}

std::optional<Eigen::Vector2d> truth_px(const nlohmann::json& point, const std::string& key) {
  if (!point.contains(key) || point[key].is_null()) return std::nullopt;
  return Eigen::Vector2d(point[key][0].get<double>(), point[key][1].get<double>());
}

struct Accuracy {
  int found = 0;
  int wrong = 0;                 // identified with another id than the truth's
  int visible = 0;               // target points the truth says the camera sees
  double rms_px = 0.0;           // image_px against the projected point
  double rms_centroid_px = 0.0;  // dots: measured_px against the outline centroid
};

Accuracy accuracy(const DetectionResult& d, const Render& r, const std::string& side) {
  Accuracy a;
  const auto& points = r.truth.at("points");
  for (const auto& p : points) a.visible += truth_px(p, side) ? 1 : 0;
  double ss = 0.0, ssc = 0.0;
  int nc = 0;
  for (const auto& p : d.points) {
    ++a.found;
    const auto& t = points.at(p.id);
    if (t.at("id").get<int>() != p.id || !truth_px(t, side)) {
      ++a.wrong;
      continue;
    }
    ss += (p.image_px - *truth_px(t, side)).squaredNorm();
    if (const auto g = truth_px(t, side + "_centroid")) {
      ssc += (p.measured_px - *g).squaredNorm();
      ++nc;
    }
  }
  a.rms_px = a.found > 0 ? std::sqrt(ss / a.found) : 0.0;
  a.rms_centroid_px = nc > 0 ? std::sqrt(ssc / nc) : 0.0;
  return a;
}

// Both images of a render detected; dots corrected with the true cameras.
void expect_detected(const Render& r, double limit_px, const std::string& label) {
  for (const std::string side : {"left", "right"}) {
    SCOPED_TRACE(label + ", " + side + " image");
    const cv::Mat& image = side == "left" ? r.left : r.right;
    const Camera& cam = side == "left" ? r.left_camera : r.right_camera;
    DetectionResult d = detect_target(image, r.target);
    const Accuracy raw = accuracy(d, r, side);
    if (r.target.feature == TargetFeature::kDots) correct_perspective_bias(d, r.target, cam);
    const Accuracy a = accuracy(d, r, side);
    EXPECT_EQ(a.visible, 120);
    EXPECT_EQ(a.found, 120);
    EXPECT_EQ(a.wrong, 0);
    EXPECT_LE(a.rms_px, limit_px);
    if (r.target.feature == TargetFeature::kDots) {
      EXPECT_LE(raw.rms_centroid_px, limit_px);
    }
    std::printf("[ figures  ] %s %s: %d/%d identified, RMS %.4f px against the truth%s",
                label.c_str(), side.c_str(), a.found, a.visible, a.rms_px,
                r.target.feature == TargetFeature::kDots ? "" : "\n");
    if (r.target.feature == TargetFeature::kDots) {
      std::printf(" (uncorrected %.4f px; against the outline centroids %.4f px)\n", raw.rms_px,
                  raw.rms_centroid_px);
    }
  }
}

TEST(DetectImages, DotsOnThePaperRig) {
  const Render r = render("dots", TargetFeature::kDots);
  ASSERT_TRUE(r.ok) << r.error;
  expect_detected(r, kDotRmsPx, "dots");
  fs::remove_all(r.dir);
}

TEST(DetectImages, CornersOnThePaperRig) {
  const Render r = render("corners", TargetFeature::kCorners);
  ASSERT_TRUE(r.ok) << r.error;
  expect_detected(r, kCornerRmsPx, "corners");
  fs::remove_all(r.dir);
}

// The rig turned about both optical axes: the target appears at that in-plane rotation.
class DetectRotated : public ::testing::TestWithParam<std::tuple<TargetFeature, int>> {};

TEST_P(DetectRotated, EveryPointFoundAndIdentified) {
  const auto [feature, deg] = GetParam();
  const std::string label =
      std::string(feature_name(feature)) + " rolled " + std::to_string(deg) + " degrees";
  const Render r = render(std::string(feature_name(feature)) + std::to_string(deg), feature, deg);
  ASSERT_TRUE(r.ok) << r.error;
  expect_detected(r, feature == TargetFeature::kDots ? kDotRmsPx : kCornerRmsPx, label);
  fs::remove_all(r.dir);
}

INSTANTIATE_TEST_SUITE_P(Rolls, DetectRotated,
                         ::testing::Combine(::testing::Values(TargetFeature::kDots,
                                                              TargetFeature::kCorners),
                                            ::testing::Values(90, 180, 270, 37)),
                         [](const auto& info) {
                           return std::string(feature_name(std::get<0>(info.param))) +
                                  std::to_string(std::get<1>(info.param));
                         });

// detect -> calibrate -> correct -> recalibrate, on the paper rig's lens model.
void expect_calibrated(TargetFeature feature) {
  const Render r = render(std::string("calib_") + feature_name(feature), feature);
  ASSERT_TRUE(r.ok) << r.error;
  RefineOptions options;
  options.model = DistortionModel::kPaper;
  options.terms = {"k1", "k2"};
  const StereoImageCalibration c = calibrate_from_images(r.left, r.right, r.target, options);
  EXPECT_EQ(c.ids.size(), 120u);
  if (feature == TargetFeature::kDots) {
    EXPECT_GE(c.bias_iterations, 1);
    EXPECT_GT(c.max_bias_px, 0.01);
  } else {
    EXPECT_EQ(c.bias_iterations, 0);
  }
  const Point3List all = r.target.points();
  for (const CameraCalibration* cal : {&c.stereo.left, &c.stereo.right}) {
    const Camera& truth = cal == &c.stereo.left ? r.left_camera : r.right_camera;
    const Intrinsics& k = cal->camera.intrinsics;
    SCOPED_TRACE(cal->camera.name);
    EXPECT_LE(cal->rms_px, kCalibRmsPx);
    EXPECT_LE(std::abs(k.fx / truth.intrinsics.fx - 1.0), kFocalRelative);
    EXPECT_LE(std::abs(k.fy / truth.intrinsics.fy - 1.0), kFocalRelative);
    EXPECT_LE(std::hypot(k.cx - truth.intrinsics.cx, k.cy - truth.intrinsics.cy),
              kPrincipalPointPx);
    std::printf(
        "[ figures  ] %s %s: rms %.4f px, fx %+.4f%%, fy %+.4f%%, principal point off by "
        "%.3f px\n",
        feature_name(feature), cal->camera.name.c_str(), cal->rms_px,
        100.0 * (k.fx / truth.intrinsics.fx - 1.0), 100.0 * (k.fy / truth.intrinsics.fy - 1.0),
        std::hypot(k.cx - truth.intrinsics.cx, k.cy - truth.intrinsics.cy));
  }
  // The target points back from both images through the calibrated rig.
  double ss = 0.0;
  for (int id : c.ids) {
    const Triangulated t = triangulate(c.stereo.left.camera, c.stereo.right.camera,
                                       c.left.find(id)->image_px, c.right.find(id)->image_px);
    ASSERT_TRUE(t.valid) << id;
    ss += (t.point - all[id]).squaredNorm();
  }
  const double rms_mm = std::sqrt(ss / c.ids.size());
  EXPECT_LE(rms_mm, kTriangulationRmsMm);
  std::printf(
      "[ figures  ] %s: %zu points triangulated, RMS %.4f mm from the target; "
      "%d bias recalibrations, largest correction %.4f px\n",
      feature_name(feature), c.ids.size(), rms_mm, c.bias_iterations, c.max_bias_px);
  // The corrected dots against the truth, with the calibrated (not the true) cameras.
  for (const std::string side : {"left", "right"}) {
    const Accuracy a = accuracy(side == "left" ? c.left : c.right, r, side);
    EXPECT_EQ(a.wrong, 0);
    EXPECT_LE(a.rms_px, feature == TargetFeature::kDots ? kDotRmsPx : kCornerRmsPx) << side;
  }
  fs::remove_all(r.dir);
}

TEST(DetectImages, CalibrationFromDotImages) { expect_calibrated(TargetFeature::kDots); }
TEST(DetectImages, CalibrationFromCornerImages) { expect_calibrated(TargetFeature::kCorners); }

// A single camera from one image.
TEST(DetectImages, CalibrationOfOneCamera) {
  const Render r = render("one", TargetFeature::kDots);
  ASSERT_TRUE(r.ok) << r.error;
  RefineOptions options;
  options.model = DistortionModel::kPaper;
  const ImageCalibration c = calibrate_from_image(r.left, r.target, options, {}, "left");
  EXPECT_EQ(c.calibration.n_points, 120);
  EXPECT_LE(c.calibration.rms_px, kCalibRmsPx);
  EXPECT_LE(std::abs(c.calibration.camera.intrinsics.fx / r.left_camera.intrinsics.fx - 1.0),
            kFocalRelative);
  EXPECT_TRUE(c.detection.bias_corrected);
  fs::remove_all(r.dir);
}

DetectionFailure failure_of(const cv::Mat& image, const Target& target, std::string* message,
                            cv::Mat* overlay = nullptr) {
  try {
    detect_target(image, target);
  } catch (const TargetDetectionError& e) {
    *message = e.what();
    if (overlay) *overlay = e.overlay();
    return e.failure();
  }
  return DetectionFailure::kNone;
}

TEST(DetectImages, EmptyImage) {
  std::string message;
  EXPECT_EQ(failure_of(cv::Mat(), paper_target(), &message), DetectionFailure::kEmptyImage);
  EXPECT_NE(message.find("empty"), std::string::npos) << message;
  EXPECT_EQ(failure_of(cv::Mat(10, 10, CV_64FC2), paper_target(), &message),
            DetectionFailure::kEmptyImage);
  EXPECT_NE(message.find("unsupported"), std::string::npos) << message;
}

TEST(DetectImages, NoTargetInTheImage) {
  cv::Mat noise(1024, 1280, CV_8U);
  cv::randn(noise, 100, 3);
  for (TargetFeature f : {TargetFeature::kDots, TargetFeature::kCorners}) {
    std::string message;
    cv::Mat overlay;
    EXPECT_EQ(failure_of(noise, paper_target(f), &message, &overlay), DetectionFailure::kNoTarget)
        << message;
    EXPECT_NE(message.find("no target"), std::string::npos) << message;
    EXPECT_EQ(overlay.size(), noise.size());
    EXPECT_EQ(overlay.type(), CV_8UC3);
  }
}

TEST(DetectImages, CroppedAndHiddenTargets) {
  const Render r = render("cropped", TargetFeature::kDots);
  ASSERT_TRUE(r.ok) << r.error;
  // The right third of the image cut off.
  const cv::Mat cropped = r.left(cv::Rect(0, 0, 780, r.left.rows)).clone();
  std::string message;
  cv::Mat overlay;
  EXPECT_EQ(failure_of(cropped, r.target, &message, &overlay), DetectionFailure::kIncomplete)
      << message;
  EXPECT_NE(message.find("80%"), std::string::npos) << message;
  EXPECT_EQ(overlay.size(), cropped.size());
  // A board held in front of a quarter of the target.
  cv::Mat hidden = r.right.clone();
  hidden(cv::Rect(200, 200, 300, 700)).setTo(cv::Scalar(90));
  EXPECT_EQ(failure_of(hidden, r.target, &message), DetectionFailure::kIncomplete) << message;
  // A few dots hidden: still found, as long as 80% are seen.
  cv::Mat few = r.right.clone();
  few(cv::Rect(270, 560, 120, 110)).setTo(cv::Scalar(200));
  const DetectionResult d = detect_target(few, r.target);
  EXPECT_GE(d.points.size(), 96u);
  EXPECT_LT(d.points.size(), 120u);
  EXPECT_EQ(accuracy(d, r, "right").wrong, 0);
  fs::remove_all(r.dir);
}

// 16-bit and colour images are accepted.
TEST(DetectImages, PixelFormats) {
  const Render r = render("formats", TargetFeature::kCorners);
  ASSERT_TRUE(r.ok) << r.error;
  cv::Mat deep, colour;
  r.left.convertTo(deep, CV_16U, 257.0);
  cv::cvtColor(r.left, colour, cv::COLOR_GRAY2BGR);
  for (const cv::Mat* image : {&deep, &colour}) {
    const DetectionResult d = detect_target(*image, r.target);
    EXPECT_EQ(d.points.size(), 120u);
    EXPECT_LE(accuracy(d, r, "left").rms_px, kCornerRmsPx);
  }
  fs::remove_all(r.dir);
}

TEST(DetectImages, OverlayIsWrittenAndRead) {
  const Render r = render("overlay", TargetFeature::kDots);
  ASSERT_TRUE(r.ok) << r.error;
  const DetectionResult d = detect_target(r.left, r.target);
  const cv::Mat overlay = draw_detection_overlay(r.left, d, r.target, r.left_camera, 100.0);
  EXPECT_EQ(overlay.size(), r.left.size());
  EXPECT_EQ(overlay.type(), CV_8UC3);
  // Drawing changed pixels around the points, and only a copy.
  EXPECT_GT(cv::norm(
                overlay,
                [&] {
                  cv::Mat bgr;
                  cv::cvtColor(r.left, bgr, cv::COLOR_GRAY2BGR);
                  return bgr;
                }(),
                cv::NORM_L1),
            0.0);
  const std::string path = (r.dir / "left_overlay.png").string();
  save_overlay(path, overlay);
  const cv::Mat back = load_target_image(path);
  EXPECT_EQ(back.size(), overlay.size());
  EXPECT_EQ(back.channels(), 3);
  EXPECT_THROW(save_overlay((r.dir / "missing" / "x.png").string(), overlay), CalibError);
  fs::remove_all(r.dir);
}

TEST(DetectImages, MissingImageFileIsNamed) {
  try {
    load_target_image("/nonexistent/left.png");
    FAIL() << "no error";
  } catch (const CalibError& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/left.png"), std::string::npos);
  }
}

// A detection failure in calibrate_from_images names the camera and keeps the overlay.
TEST(DetectImages, StereoFailureNamesTheCamera) {
  const Render r = render("stereo_fail", TargetFeature::kDots);
  ASSERT_TRUE(r.ok) << r.error;
  cv::Mat blank(r.right.size(), CV_8U, cv::Scalar(10));
  try {
    calibrate_from_images(r.left, blank, r.target, RefineOptions{});
    FAIL() << "no error";
  } catch (const TargetDetectionError& e) {
    EXPECT_EQ(e.failure(), DetectionFailure::kNoTarget);
    EXPECT_EQ(std::string(e.what()).rfind("right image: ", 0), 0u) << e.what();
    EXPECT_EQ(e.overlay().size(), blank.size());
  }
  fs::remove_all(r.dir);
}

}  // namespace
}  // namespace station::calib
