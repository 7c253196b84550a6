// `stationctl calibrate --images L R --target T --laser L_ON R_ON --laser-off L_OFF R_OFF`: the
// laser plane from the stripe across the paper target, against the truth, in the file and the
// report, and its error cases.
//
// station-sim renders the target without the laser and the cylinder with it, so the laser-on
// images of the target are made here: the target's renders (station-sim, exposure scaled by
// kExposure so that the stripe does not saturate on the white plate) plus the sheet of a rendered
// cylinder scene (its truth.json "laser_plane") where it crosses the plates, drawn as the cylinder
// scene draws it (docs/simulator.md): a Gaussian across the sheet of 1/e^2 full width 0.3 mm,
// blurred by the sensor's PSF (sigma 0.7 px), times the surface's reflectance (the noise-free
// render over the plate's white level); on the noisy images with speckle of contrast 0.10 (one
// grain a pixel, where the simulator's grain spans about a pixel) and shot noise.

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <Eigen/Geometry>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "calib/calib_file.h"
#include "calib/target_file.h"
#include "tests/daemon/stationd_harness.h"
#include "tests/support/files.h"
#include "tests/support/run_command.h"

namespace station {
namespace {

using ::testing::HasSubstr;
using json = nlohmann::json;
using test_support::CommandResult;
using test_support::run_command;

// The scenario: the paper rig, the dots target (station-sim defaults), the cylinder scene's sheet
// rolled by kTiltDeg about its central ray. Limits against the truth sheet: the normal's angle
// and the offset of the fitted point from the true plane.
constexpr double kTiltDeg = 3.0;
constexpr double kNoiseFreeNormalDeg = 0.001;
constexpr double kNoiseFreeOffsetMm = 0.001;
constexpr double kNoisyNormalDeg = 0.005;
constexpr double kNoisyOffsetMm = 0.005;
// The cylinder source (the lit arc of station-sim's 101.417 mm part, noisy): the same sheet, and
// the section's diameter against the part's. The ellipse fit of one 125-degree arc is known to
// only 0.13 mm (1 sigma; `stationctl measure --model ellipse` on the true calibration gives
// 101.76 mm): the diameter catches a wrong part or scale, not a fine error.
constexpr double kCylinderNormalDeg = 0.02;
constexpr double kCylinderOffsetMm = 0.01;
constexpr double kCylinderDiameterMm = 0.5;

constexpr double kExposure = 0.4;        // the laser images' exposure, of the target renders'
constexpr double kStripePeakDn = 150.0;  // on the white plate
constexpr double kWhiteDn = 200.0;       // the white plate of station-sim's target
constexpr double kSheetSigmaMm = 0.075;  // 0.3 mm 1/e^2 full width
constexpr double kPsfSigmaPx = 0.7;
constexpr double kDnPerElectron = 0.0255;  // station-sim's default sensor
constexpr double kSpeckleContrast = 0.10;  // the cylinder scene's default

const std::string kCtl = std::string(STATION_BINARY_DIR) + "/daemon/stationctl";
const std::string kSim = std::string(STATION_BINARY_DIR) + "/sim/station-sim";

struct Sheet {
  Eigen::Vector3d point, normal;
};

Eigen::Vector3d vec(const json& j) {
  return {j[0].get<double>(), j[1].get<double>(), j[2].get<double>()};
}

// The distance (mm) from the sheet of each pixel centre's hit on the target, NaN where the ray
// meets a plane not in `planes` first. Each plane is taken on its side of the fold (v >= 0, where
// the paper target's plates lie); beyond the plates the reflectance (the render) is the dim
// background's, which leaves the stripe under the extractor's contrast.
cv::Mat sheet_distance(const calib::Camera& camera, const calib::Target& target, const Sheet& sheet,
                       const std::vector<int>& planes) {
  const int width = camera.image_size.width, height = camera.image_size.height;
  cv::Mat d(height, width, CV_64F, cv::Scalar(std::numeric_limits<double>::quiet_NaN()));
  const Eigen::Vector3d c = camera.pose.center();
  const Eigen::Matrix3d to_world = camera.pose.R.transpose();
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      const auto ideal = camera.undistort(Eigen::Vector2d(x, y));
      if (!ideal) continue;
      const Eigen::Vector3d dir = to_world * Eigen::Vector3d(ideal->x(), ideal->y(), 1.0);
      double best = std::numeric_limits<double>::infinity();
      int hit_plane = -1;
      for (int k = 0; k < static_cast<int>(target.planes.size()); ++k) {
        const calib::TargetPlane& p = target.planes[k];
        const Eigen::Vector3d n = p.axis_u.cross(p.axis_v);
        const double t = n.dot(p.origin - c) / n.dot(dir);
        if (!(t > 0.0) || t >= best || p.axis_v.dot(c + t * dir - p.origin) < 0.0) continue;
        best = t;
        hit_plane = k;
      }
      if (hit_plane < 0 || std::find(planes.begin(), planes.end(), hit_plane) == planes.end()) {
        continue;
      }
      d.at<double>(y, x) = sheet.normal.dot(c + best * dir - sheet.point);
    }
  }
  return d;
}

// The laser-on image: `base` x kExposure plus the stripe, whose brightness follows the
// reflectance (`clean` / kWhiteDn); shot noise on the stripe when rng is given.
cv::Mat laser_image(const cv::Mat& base, const cv::Mat& clean, const cv::Mat& distance,
                    std::mt19937_64* rng) {
  cv::Mat out(base.size(), CV_8U);
  std::normal_distribution<double> unit(0.0, 1.0);
  for (int y = 0; y < base.rows; ++y) {
    for (int x = 0; x < base.cols; ++x) {
      double v = kExposure * base.at<std::uint8_t>(y, x);
      const double d = distance.at<double>(y, x);
      if (std::isfinite(d) && x > 0 && y > 0 && x + 1 < base.cols && y + 1 < base.rows) {
        // mm per pixel across the sheet, from the neighbours.
        const double gx = 0.5 * (distance.at<double>(y, x + 1) - distance.at<double>(y, x - 1));
        const double gy = 0.5 * (distance.at<double>(y + 1, x) - distance.at<double>(y - 1, x));
        const double g = std::hypot(gx, gy);
        if (std::isfinite(g) && g > 0.0) {
          const double s2 = std::pow(kSheetSigmaMm / g, 2) + kPsfSigmaPx * kPsfSigmaPx;
          const double offset_px = d / g;
          const double stripe = kStripePeakDn * clean.at<std::uint8_t>(y, x) / kWhiteDn *
                                std::exp(-0.5 * offset_px * offset_px / s2);
          if (rng) {
            // Speckle (multiplicative, one grain a pixel), then the shot noise of its light.
            const double speckled = stripe * std::max(0.0, 1.0 + kSpeckleContrast * unit(*rng));
            v += speckled + std::sqrt(kDnPerElectron * speckled) * unit(*rng);
          } else {
            v += stripe;
          }
        }
      }
      out.at<std::uint8_t>(y, x) = cv::saturate_cast<std::uint8_t>(std::lround(v));
    }
  }
  return out;
}

cv::Mat scaled(const cv::Mat& image) {
  cv::Mat out;
  image.convertTo(out, CV_8U, kExposure);
  return out;
}

cv::Mat read(const std::string& path) {
  cv::Mat m = cv::imread(path, cv::IMREAD_UNCHANGED);
  EXPECT_FALSE(m.empty()) << path;
  return m;
}

class CalibrateLaser : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    scratch_ = std::make_unique<test_support::TempDir>("calibrate_laser");
    dir_ = scratch_->path().string();
    // The inputs are the same in every test of the suite, and CTest runs each test in its own
    // process: they are made once per build of station-sim and of this test, in the build tree
    // (rendering them took 14 s of each test's 40 s in the sanitizer tree), under a lock that
    // the suite's other processes wait on, and copied into each test's scratch directory, where
    // the test writes its own files.
    const std::filesystem::path cache = inputs_cache();
    {
      // Closed, and so released, however the block is left (a failed assertion returns).
      struct Lock {
        int fd;
        ~Lock() {
          if (fd >= 0) ::close(fd);
        }
      } lock{::open((cache.string() + ".lock").c_str(), O_CREAT | O_RDWR | O_CLOEXEC, 0644)};
      ASSERT_GE(lock.fd, 0) << "cannot open the lock of " << cache;
      ASSERT_EQ(::flock(lock.fd, LOCK_EX), 0) << "cannot lock " << cache << ".lock";
      if (!std::filesystem::exists(cache / "complete")) {
        std::filesystem::remove_all(cache);
        std::filesystem::create_directories(cache);
        make_inputs(cache.string());
        if (!HasFatalFailure()) test_support::write_text((cache / "complete").string(), "");
      }
    }
    if (HasFatalFailure()) return;
    std::filesystem::copy(cache, dir_, std::filesystem::copy_options::recursive);
    const json truth = json::parse(test_support::read_text(dir_ + "/cylinder/truth.json"));
    sheet_ = {vec(truth["laser_plane"]["point"]), vec(truth["laser_plane"]["normal"])};
  }

  // The cache of the inputs in the build tree, named after station-sim's and this program's
  // modification times (a rebuild of either makes new inputs); older caches are removed.
  static std::filesystem::path inputs_cache() {
    namespace fs = std::filesystem;
    const auto stamp = [](const fs::path& file) {
      return static_cast<unsigned long long>(fs::last_write_time(file).time_since_epoch().count());
    };
    const std::string key = std::to_string(stamp(kSim) ^ (stamp("/proc/self/exe") * 31));
    const fs::path root = fs::path(STATION_BINARY_DIR) / "tests" / "cache";
    fs::create_directories(root);
    const std::string name = "calibrate_laser_" + key;
    std::error_code ignored;
    for (const auto& entry : fs::directory_iterator(root, ignored)) {
      const std::string other = entry.path().filename().string();
      if (other.rfind("calibrate_laser_", 0) == 0 && other.rfind(name, 0) != 0) {
        fs::remove_all(entry.path(), ignored);
      }
    }
    return root / name;
  }

  // The renders and the laser images made from them, into `dir`.
  static void make_inputs(const std::string& dir) {
    const std::vector<std::pair<std::string, std::string>> renders = {
        {"clean", "--scene target --noise-scale 0"},
        {"noisy", "--scene target --seed 3"},
        {"noisy_on", "--scene target --seed 4"},
        {"cylinder", "--scene cylinder --seed 5 --laser-tilt-deg " + std::to_string(kTiltDeg)}};
    for (const auto& [name, options] : renders) {
      const CommandResult r =
          run_command(kSim + " render " + options + " --out " + dir + "/" + name + " >/dev/null");
      ASSERT_EQ(r.status, 0) << r.err;
    }
    const json truth = json::parse(test_support::read_text(dir + "/cylinder/truth.json"));
    const Sheet sheet = {vec(truth["laser_plane"]["point"]), vec(truth["laser_plane"]["normal"])};
    const calib::CalibrationData rig = calib::load_calibration(dir + "/clean/calib.yaml");
    const calib::Target target = calib::load_target(dir + "/clean/target.yaml");
    for (const char* side : {"left", "right"}) {
      const calib::Camera& camera = rig.find(side)->camera;
      const cv::Mat both = sheet_distance(camera, target, sheet, {0, 1});
      const cv::Mat floor = sheet_distance(camera, target, sheet, {0});
      const cv::Mat clean = read(dir + "/clean/" + side + ".png");
      const std::string s = side;
      cv::imwrite(dir + "/clean_" + s + "_on.png", laser_image(clean, clean, both, nullptr));
      cv::imwrite(dir + "/clean_" + s + "_off.png", scaled(clean));
      cv::imwrite(dir + "/floor_" + s + "_on.png", laser_image(clean, clean, floor, nullptr));
      std::mt19937_64 rng(s == "left" ? 101 : 202);
      cv::imwrite(dir + "/noisy_" + s + "_on.png",
                  laser_image(read(dir + "/noisy_on/" + s + ".png"), clean, both, &rng));
      cv::imwrite(dir + "/noisy_" + s + "_off.png", scaled(read(dir + "/noisy/" + s + ".png")));
    }
  }
  static void TearDownTestSuite() { scratch_.reset(); }

  // `stationctl calibrate` on the `scene` target images with the laser images named prefix_*.
  static CommandResult calibrate(const std::string& scene, const std::string& prefix,
                                 const std::string& extra) {
    const std::string s = dir_ + "/" + scene;
    const std::string p = dir_ + "/" + prefix;
    return run_command(kCtl + " calibrate --images " + s + "/left.png " + s +
                       "/right.png --target " + s + "/target.yaml --model paper --laser " + p +
                       "_left_on.png " + p + "_right_on.png --laser-off " + p + "_left_off.png " +
                       p + "_right_off.png " + extra);
  }

  // The fitted sheet against the truth: the normals' angle (deg) and the offset of the fitted
  // point from the true plane (mm).
  static void compare(const json& plane, const char* what, double max_deg, double max_mm) {
    const Eigen::Vector3d n = vec(plane["normal"]);
    const Eigen::Vector3d p = vec(plane["point"]);
    const double angle_deg =
        180.0 / M_PI * std::acos(std::min(1.0, std::abs(n.normalized().dot(sheet_.normal))));
    const double offset_mm = sheet_.normal.dot(p - sheet_.point);
    std::printf(
        "laser plane, %s: normal %.5f deg from the truth, point %+.5f mm off the true plane; "
        "sigma tilt %.5f / %.5f deg, offset %.5f mm; RMS %.5f mm over %d points (%d dropped); "
        "baseline angle %.3f deg\n",
        what, angle_deg, offset_mm, plane["sigma_tilt_deg"][0].get<double>(),
        plane["sigma_tilt_deg"][1].get<double>(), plane["sigma_offset_mm"].get<double>(),
        plane["rms_mm"].get<double>(), plane["points"].get<int>(), plane["dropped"].get<int>(),
        plane["baseline_angle_deg"].get<double>());
    EXPECT_LE(angle_deg, max_deg) << what;
    EXPECT_LE(std::abs(offset_mm), max_mm) << what;
  }

  static std::unique_ptr<test_support::TempDir> scratch_;
  static std::string dir_;
  static Sheet sheet_;
};
std::unique_ptr<test_support::TempDir> CalibrateLaser::scratch_;
std::string CalibrateLaser::dir_;
Sheet CalibrateLaser::sheet_;

TEST_F(CalibrateLaser, NoiseFreeImagesGiveTheTrueSheetInTheFile) {
  const std::string out = dir_ + "/clean_out.yaml";
  const CommandResult r = calibrate("clean", "clean", "--json --out " + out);
  ASSERT_EQ(r.status, 0) << test_support::describe(r);
  const json j = json::parse(r.out);
  ASSERT_TRUE(j.contains("laser_plane")) << r.out;
  const json& plane = j["laser_plane"];
  compare(plane, "noise-free", kNoiseFreeNormalDeg, kNoiseFreeOffsetMm);
  EXPECT_EQ(plane["source"], "target images");
  EXPECT_GE(plane["points"].get<int>(), 200);
  // The sheet is nearly perpendicular to the baseline on the paper rig (it is y = 120 rolled by
  // 3 degrees, the baseline mostly along y).
  EXPECT_GT(plane["baseline_angle_deg"].get<double>(), 60.0);

  const calib::CalibrationData saved = calib::load_calibration(out);
  ASSERT_TRUE(saved.laser_plane.has_value());
  EXPECT_NEAR((saved.laser_plane->normal - vec(plane["normal"])).norm(), 0.0, 1e-12);
  EXPECT_NEAR((saved.laser_plane->point - vec(plane["point"])).norm(), 0.0, 1e-9);
  EXPECT_EQ(saved.laser_plane->points, plane["points"].get<int>());
  EXPECT_EQ(saved.laser_plane->source, "target images");
  EXPECT_THAT(test_support::read_text(out), HasSubstr("laser_plane:\n"));
}

TEST_F(CalibrateLaser, NoisyImagesGiveTheTrueSheetWithinItsSigmas) {
  const CommandResult r = calibrate("noisy", "noisy", "--json");
  ASSERT_EQ(r.status, 0) << test_support::describe(r);
  const json plane = json::parse(r.out)["laser_plane"];
  compare(plane, "noisy", kNoisyNormalDeg, kNoisyOffsetMm);
  EXPECT_GT(plane["sigma_tilt_deg"][0].get<double>(), 0.0);
  EXPECT_LE(plane["sigma_tilt_deg"][0].get<double>(), plane["sigma_tilt_deg"][1].get<double>());
}

TEST_F(CalibrateLaser, ACylinderOfKnownDiameterGivesTheSheetAndChecksIt) {
  const std::string s = dir_ + "/noisy";
  const std::string c = dir_ + "/cylinder";
  const json truth = json::parse(test_support::read_text(c + "/truth.json"));
  const double diameter_mm = truth["diameter_mm"].get<double>();
  const CommandResult r =
      run_command(kCtl + " calibrate --images " + s + "/left.png " + s + "/right.png --target " +
                  s + "/target.yaml --model paper --json --laser " + c + "/left.png " + c +
                  "/right.png --laser-off " + c + "/left_off.png " + c +
                  "/right_off.png --laser-cylinder " + std::to_string(diameter_mm));
  ASSERT_EQ(r.status, 0) << test_support::describe(r);
  const json plane = json::parse(r.out)["laser_plane"];
  compare(plane, "cylinder", kCylinderNormalDeg, kCylinderOffsetMm);
  EXPECT_EQ(plane["source"], "cylinder");
  const double error_mm = plane["cylinder"]["error_mm"].get<double>();
  std::printf("laser plane, cylinder: diameter %.4f mm fitted, %.4f true, error %+.4f mm\n",
              plane["cylinder"]["fitted_diameter_mm"].get<double>(), diameter_mm, error_mm);
  EXPECT_LE(std::abs(error_mm), kCylinderDiameterMm);
}

TEST_F(CalibrateLaser, WithoutLaserOffImagesTheSheetIsTheSame) {
  // The stripe is then searched over the plate itself (60 to 80 DN in these images).
  const std::string s = dir_ + "/noisy";
  const CommandResult r =
      run_command(kCtl + " calibrate --images " + s + "/left.png " + s + "/right.png --target " +
                  s + "/target.yaml --model paper " + "--json --laser " + dir_ +
                  "/noisy_left_on.png " + dir_ + "/noisy_right_on.png");
  ASSERT_EQ(r.status, 0) << test_support::describe(r);
  compare(json::parse(r.out)["laser_plane"], "noisy, no laser-off images", kNoisyNormalDeg,
          kNoisyOffsetMm);
}

TEST_F(CalibrateLaser, TheTextReportShowsThePlane) {
  const CommandResult r = calibrate("clean", "clean", "");
  ASSERT_EQ(r.status, 0) << test_support::describe(r);
  EXPECT_THAT(r.out, HasSubstr("laser plane (target images: " + dir_ + "/clean_left_on.png " +
                               dir_ + "/clean_right_on.png)\n"));
  EXPECT_THAT(r.out, HasSubstr("  point        ["));
  // The normal as printed (6 decimals) is the truth's within the noise-free limit.
  const size_t at = r.out.find("  normal       [");
  ASSERT_NE(at, std::string::npos) << r.out;
  Eigen::Vector3d n;
  ASSERT_EQ(
      std::sscanf(r.out.c_str() + at, "  normal       [%lf, %lf, %lf]", &n.x(), &n.y(), &n.z()), 3);
  EXPECT_LE(180.0 / M_PI * std::acos(std::min(1.0, std::abs(n.normalized().dot(sheet_.normal)))),
            kNoiseFreeNormalDeg);
  EXPECT_THAT(r.out, HasSubstr("  sigma        offset "));
  EXPECT_THAT(r.out, HasSubstr(" deg along the stripe, "));
  EXPECT_THAT(r.out, HasSubstr("  RMS          "));
  EXPECT_THAT(r.out, HasSubstr(" deg between the baseline and the sheet\n"));
}

TEST_F(CalibrateLaser, AStripeOnOnePlateIsRefused) {
  const std::string s = dir_ + "/clean";
  const CommandResult r =
      run_command(kCtl + " calibrate --images " + s + "/left.png " + s + "/right.png --target " +
                  s + "/target.yaml --model paper --laser " + dir_ + "/floor_left_on.png " + dir_ +
                  "/floor_right_on.png --laser-off " + dir_ + "/clean_left_off.png " + dir_ +
                  "/clean_right_off.png");
  EXPECT_EQ(r.status, 2) << test_support::describe(r);
  EXPECT_THAT(r.err, HasSubstr("floor_left_on.png"));
  EXPECT_THAT(r.err, HasSubstr("lie along one line"));
  EXPECT_TRUE(r.out.empty());
}

TEST_F(CalibrateLaser, BadLaserInputsAreExit2AndNamed) {
  const std::string s = dir_ + "/clean";
  const std::string images = kCtl + " calibrate --images " + s + "/left.png " + s +
                             "/right.png --target " + s + "/target.yaml --model paper ";
  const std::string on = dir_ + "/clean_left_on.png " + dir_ + "/clean_right_on.png";
  // A missing file.
  CommandResult r =
      run_command(images + "--laser " + dir_ + "/missing.png " + dir_ + "/clean_right_on.png");
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("missing.png"));
  // One laser image.
  r = run_command(images + "--laser " + dir_ + "/clean_left_on.png");
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("--laser"));
  // Laser images of another size.
  cv::Mat small;
  cv::resize(read(dir_ + "/clean_left_on.png"), small, cv::Size(640, 512));
  cv::imwrite(dir_ + "/small_on.png", small);
  r = run_command(images + "--laser " + dir_ + "/small_on.png " + dir_ + "/clean_right_on.png");
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("small_on.png"));
  EXPECT_THAT(r.err, HasSubstr("640"));
  // A laser-off image of another size.
  r = run_command(images + "--laser " + on + " --laser-off " + dir_ + "/small_on.png " + dir_ +
                  "/clean_right_off.png");
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("--laser-off"));
  EXPECT_THAT(r.err, HasSubstr("small_on.png"));
  // No stripe: the laser-off images given as laser-on.
  r = run_command(images + "--laser " + dir_ + "/clean_left_off.png " + dir_ +
                  "/clean_right_off.png --laser-off " + dir_ + "/clean_left_off.png " + dir_ +
                  "/clean_right_off.png");
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("--laser left image '" + dir_ + "/clean_left_off.png'"));
  EXPECT_THAT(r.err, HasSubstr("no laser stripe found"));
  EXPECT_TRUE(r.out.empty());
  // --laser without --images, --laser-off without --laser.
  r = run_command(kCtl + " calibrate --points " + s + "/x.csv --laser " + on);
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("--laser goes with --images"));
  r = run_command(images + "--laser-off " + on);
  EXPECT_EQ(r.status, 2);
  EXPECT_THAT(r.err, HasSubstr("--laser-off goes with --laser"));
}

// The online calibration captures the target with the laser off: it keeps the current file's
// laser plane when the rig has not moved, moved as the new calibration moves the target's
// triangulated points. The sim rig shows the same target again, so the sheet must stay where it
// was, within the two calibrations' noise (limits 0.01 deg and 0.01 mm).
TEST(CalibrateLaserOnline, ARecalibrationOfAStillRigKeepsThePlane) {
  test_support::TempDir dir;
  daemon::harness::Stationd s(dir);
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  const std::string file = s.calibration_file();
  calib::CalibrationData before = calib::load_calibration(file);
  ASSERT_FALSE(before.laser_plane.has_value());
  calib::LaserPlane plane;
  plane.point = Eigen::Vector3d(70.0, 120.0, 70.0);
  plane.normal = Eigen::Vector3d(0.05, 1.0, -0.02).normalized();
  plane.sigma_offset_mm = 0.0003;
  plane.sigma_tilt_deg = Eigen::Vector2d(0.0002, 0.0005);
  plane.rms_mm = 0.006;
  plane.points = 661;
  plane.source = "target images";
  before.laser_plane = plane;
  calib::save_calibration(file, before);

  const CommandResult r = s.stationctl("calibrate --json");
  ASSERT_EQ(r.status, 0) << test_support::describe(r) << s.log();
  const json reply = json::parse(r.out);
  EXPECT_THAT(reply["laser_plane"].get<std::string>(),
              HasSubstr("the laser plane of the previous calibration is kept"));
  const calib::CalibrationData after = calib::load_calibration(file);
  ASSERT_TRUE(after.laser_plane.has_value());
  const calib::LaserPlane& p = *after.laser_plane;
  EXPECT_EQ(p.points, plane.points);
  EXPECT_EQ(p.source, plane.source);
  EXPECT_EQ(p.rms_mm, plane.rms_mm);
  const double angle_deg =
      180.0 / M_PI * std::acos(std::min(1.0, std::abs(p.normal.dot(plane.normal))));
  std::printf(
      "laser plane carried over by the online calibration: normal moved %.5f deg, plane "
      "moved %.5f mm (target points by up to %.5f mm)\n",
      angle_deg, std::abs(plane.normal.dot(p.point - plane.point)),
      reply["change_mm"].get<double>());
  EXPECT_LT(angle_deg, 0.01);
  EXPECT_LT(std::abs(plane.normal.dot(p.point - plane.point)), 0.01);
}

}  // namespace
}  // namespace station
