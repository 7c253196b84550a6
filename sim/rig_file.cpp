// Rig file reading, validation and writing with cv::FileStorage.
#include "sim/rig_file.h"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <system_error>

#include <Eigen/Dense>
#include <opencv2/core.hpp>
#include <opencv2/core/eigen.hpp>

#include "calib/yaml_fields.h"
#include "sim/error.h"

namespace station::sim {

namespace {

constexpr const char* kFormat = "stationd-sim-rig";
constexpr int kFormatVersion = 1;
// A rig is ground truth; a save writes 17 significant digits, far inside this.
constexpr double kRotationTolerance = 1e-6;
constexpr double kMaxPsfSigmaPx = 20.0;
constexpr int kMaxImageSide = 16384;

using Fields = calib::YamlFields<SimError>;

[[noreturn]] void fail(const std::string& where, const std::string& field,
                       const std::string& what) {
  Fields::fail(where, field, what);
}

std::string number(double v) { return calib::format_field_number(v); }

// Typed readers: each names the field it failed on (calib/yaml_fields.h).
constexpr auto check_finite = &Fields::check_finite;
constexpr auto require = &Fields::require;
constexpr auto read_real = &Fields::read_real;
constexpr auto read_int = &Fields::read_int;
constexpr auto read_string = &Fields::read_string;

void validate_camera(const SimCamera& c, const std::string& where, const std::string& name) {
  const calib::Camera& cam = c.camera;
  const auto f = [&](const char* key) { return name + "." + key; };
  if (cam.image_size.width < 1 || cam.image_size.height < 1 ||
      cam.image_size.width > kMaxImageSide || cam.image_size.height > kMaxImageSide) {
    fail(where, f("image_size"),
         "width and height must be in [1, " + std::to_string(kMaxImageSide) + "]");
  }
  const auto& in = cam.intrinsics;
  for (const double v : {in.fx, in.fy, in.skew, in.cx, in.cy}) {
    check_finite(where, f("camera_matrix"), v);
  }
  if (!(in.fx > 0.0) || !(in.fy > 0.0)) {
    fail(where, f("camera_matrix"), "fx and fy must be positive");
  }
  for (int i = 0; i < calib::distortion_size(cam.model); ++i) {
    check_finite(where, f("distortion_coefficients"), cam.dist[i]);
  }
  const Eigen::Matrix3d& R = cam.pose.R;
  if (!R.allFinite()) fail(where, f("R"), "not finite");
  const double orth = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (orth > kRotationTolerance || R.determinant() < 0.0) {
    fail(where, f("R"),
         "not a rotation (|R^T R - I| = " + number(orth) + ", det " + number(R.determinant()) +
             "); give an orthonormal R with det +1");
  }
  if (!cam.pose.t.allFinite()) fail(where, f("t"), "not finite");
  const SensorModel& s = c.sensor;
  if (s.bit_depth != 8 && s.bit_depth != 16) fail(where, f("bit_depth"), "must be 8 or 16");
  const auto positive = [&](const char* key, double v) {
    check_finite(where, f(key), v);
    if (!(v > 0.0)) fail(where, f(key), "must be positive");
  };
  positive("exposure_us", s.exposure_us);
  positive("full_well_e", s.full_well_e);
  positive("gain", s.gain);
  check_finite(where, f("read_noise_dn"), s.read_noise_dn);
  if (s.read_noise_dn < 0.0) fail(where, f("read_noise_dn"), "must not be negative");
  check_finite(where, f("psf_sigma_px"), s.psf_sigma_px);
  if (s.psf_sigma_px < 0.0 || s.psf_sigma_px > kMaxPsfSigmaPx) {
    fail(where, f("psf_sigma_px"), "must be in [0, " + number(kMaxPsfSigmaPx) + "] px");
  }
}

// An !!opencv-matrix of the given size (cols < 0: any), as doubles, all finite.
cv::Mat read_matrix(const cv::FileNode& node, int rows, int cols, const std::string& where,
                    const std::string& field) {
  const std::string expect = "must be an !!opencv-matrix of " + std::to_string(rows) + "x" +
                             (cols < 0 ? std::string("N") : std::to_string(cols));
  if (!node.isMap() || node["data"].empty()) fail(where, field, expect);
  cv::Mat m;
  try {
    node >> m;
  } catch (const cv::Exception& e) {
    fail(where, field, expect + " (" + e.msg + ")");
  }
  if (m.empty() && rows * cols != 0) fail(where, field, expect);
  if (m.rows != rows || (cols >= 0 && m.cols != cols) || m.channels() != 1) {
    fail(where, field, expect + ", not " + std::to_string(m.rows) + "x" + std::to_string(m.cols));
  }
  cv::Mat d;
  m.convertTo(d, CV_64F);
  if (!cv::checkRange(d)) fail(where, field, "not finite");
  return d;
}

void write_camera(cv::FileStorage& fs, const SimCamera& c) {
  const calib::Camera& cam = c.camera;
  fs << "{";
  fs << "image_size"
     << "[:" << cam.image_size.width << cam.image_size.height << "]";
  fs << "distortion_model" << std::string(calib::to_string(cam.model));
  cv::Mat K, R, t;
  cv::eigen2cv(cam.intrinsics.matrix(), K);
  cv::eigen2cv(cam.pose.R, R);
  cv::eigen2cv(cam.pose.t, t);
  fs << "camera_matrix" << K;
  const int n = calib::distortion_size(cam.model);
  cv::Mat dist = cv::Mat::zeros(1, n == 0 ? 5 : n, CV_64F);
  for (int i = 0; i < n; ++i) dist.at<double>(0, i) = cam.dist[i];
  fs << "distortion_coefficients" << dist;
  fs << "R" << R << "t" << t;
  const SensorModel& s = c.sensor;
  fs << "bit_depth" << s.bit_depth << "exposure_us" << s.exposure_us << "full_well_e"
     << s.full_well_e << "read_noise_dn" << s.read_noise_dn << "psf_sigma_px" << s.psf_sigma_px
     << "gain" << s.gain;
  fs << "}";
}

SimCamera read_camera(const cv::FileNode& root, const std::string& name, const std::string& where) {
  const cv::FileNode n = require(root, name, where, name);
  if (!n.isMap()) fail(where, name, "must be a map of the camera's fields");
  const auto f = [&](const char* key) { return name + "." + key; };
  const auto field = [&](const char* key) { return require(n, key, where, f(key)); };
  SimCamera c;
  calib::Camera& cam = c.camera;
  cam.name = name;
  const cv::FileNode size = field("image_size");
  if (!size.isSeq() || size.size() != 2) {
    fail(where, f("image_size"), "must be a sequence [width, height]");
  }
  cam.image_size = {read_int(size[0], where, f("image_size") + "[0]"),
                    read_int(size[1], where, f("image_size") + "[1]")};
  const std::string model_name =
      read_string(field("distortion_model"), where, f("distortion_model"));
  const auto model = calib::parse_distortion_model(model_name);
  if (!model)
    fail(where, f("distortion_model"), "'" + model_name + "' is not paper, brown or none");
  cam.model = *model;
  const cv::Mat K = read_matrix(field("camera_matrix"), 3, 3, where, f("camera_matrix"));
  if (K.at<double>(1, 0) != 0.0 || K.at<double>(2, 0) != 0.0 || K.at<double>(2, 1) != 0.0 ||
      K.at<double>(2, 2) != 1.0) {
    fail(where, f("camera_matrix"), "must be upper triangular with K(2,2) = 1");
  }
  Eigen::Matrix3d Ke;
  cv::cv2eigen(K, Ke);
  cam.intrinsics = calib::Intrinsics::from_matrix(Ke);
  const int n_dist = calib::distortion_size(cam.model);
  const cv::Mat dist =
      read_matrix(field("distortion_coefficients"), 1, -1, where, f("distortion_coefficients"));
  if (cam.model == calib::DistortionModel::kNone) {
    if (dist.cols != 5 || cv::countNonZero(dist) != 0) {
      fail(where, f("distortion_coefficients"), "must be 1x5 zeros for distortion_model none");
    }
  } else if (dist.cols != n_dist) {
    fail(where, f("distortion_coefficients"),
         "must have " + std::to_string(n_dist) + " entries for distortion_model " + model_name);
  }
  for (int i = 0; i < n_dist; ++i) cam.dist[i] = dist.at<double>(0, i);
  cv::cv2eigen(read_matrix(field("R"), 3, 3, where, f("R")), cam.pose.R);
  cv::cv2eigen(read_matrix(field("t"), 3, 1, where, f("t")), cam.pose.t);
  SensorModel& s = c.sensor;
  s.bit_depth = read_int(field("bit_depth"), where, f("bit_depth"));
  s.exposure_us = read_real(field("exposure_us"), where, f("exposure_us"));
  s.full_well_e = read_real(field("full_well_e"), where, f("full_well_e"));
  s.read_noise_dn = read_real(field("read_noise_dn"), where, f("read_noise_dn"));
  s.psf_sigma_px = read_real(field("psf_sigma_px"), where, f("psf_sigma_px"));
  s.gain = read_real(field("gain"), where, f("gain"));
  return c;
}

}  // namespace

SimRig default_rig() {
  const calib::StereoRig paper = calib::paper_rig();
  SimRig rig;
  rig.id = "paper-rig";
  rig.left = {paper.left, SensorModel{}};
  rig.right = {paper.right, SensorModel{}};
  return rig;
}

void validate_rig(const SimRig& rig, const std::string& where) {
  if (rig.id.empty()) fail(where, "id", "empty; give the rig an id");
  validate_camera(rig.left, where, "left");
  validate_camera(rig.right, where, "right");
}

void save_rig(const std::string& path, const SimRig& rig) {
  validate_rig(rig, path);
  std::error_code ec;
  const std::filesystem::path parent = std::filesystem::path(path).parent_path();
  if (!parent.empty() && !std::filesystem::is_directory(parent, ec)) {
    throw SimError(path + ": the directory does not exist; create it first");
  }
  cv::FileStorage fs;
  try {
    if (!fs.open(path, cv::FileStorage::WRITE | cv::FileStorage::FORMAT_YAML)) {
      throw SimError(path + ": cannot open for writing; check the directory and permissions");
    }
    fs << "format" << kFormat << "format_version" << kFormatVersion << "id" << rig.id;
    fs << "left";
    write_camera(fs, rig.left);
    fs << "right";
    write_camera(fs, rig.right);
    fs.release();
  } catch (const cv::Exception& e) {
    throw SimError(path + ": cannot write the rig file: " + e.msg);
  }
}

SimRig load_rig(const std::string& path) {
  // Checked first so that OpenCV does not log its own error beside ours.
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) {
    throw SimError(path + ": no such rig file; check the path");
  }
  cv::FileStorage fs;
  try {
    if (!fs.open(path, cv::FileStorage::READ)) {
      throw SimError(path + ": cannot open the rig file; check the path");
    }
  } catch (const cv::Exception& e) {
    throw SimError(path + ": not a valid YAML rig file: " + e.msg);
  }
  const cv::FileNode root = fs.root();
  const std::string format = read_string(require(root, "format", path, "format"), path, "format");
  if (format != kFormat) {
    fail(path, "format", "'" + format + "' is not " + kFormat + "; is this a rig file?");
  }
  const int version =
      read_int(require(root, "format_version", path, "format_version"), path, "format_version");
  if (version != kFormatVersion) {
    fail(path, "format_version",
         "version " + std::to_string(version) + " is not supported (" +
             std::to_string(kFormatVersion) + " is)");
  }
  SimRig rig;
  rig.id = read_string(require(root, "id", path, "id"), path, "id");
  rig.left = read_camera(root, "left", path);
  rig.right = read_camera(root, "right", path);
  validate_rig(rig, path);
  return rig;
}

}  // namespace station::sim
