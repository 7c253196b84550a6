// Rig file reading, validation and writing with cv::FileStorage.
#include "sim/rig_file.h"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <system_error>

#include <opencv2/core.hpp>

#include "calib/atomic_file.h"
#include "calib/camera_yaml.h"
#include "calib/error.h"
#include "calib/input_file.h"
#include "calib/yaml_fields.h"
#include "sim/error.h"

namespace station::sim {

namespace {

constexpr const char* kFormat = "stationd-sim-rig";
constexpr int kFormatVersion = 1;
constexpr double kMaxPsfSigmaPx = 20.0;
constexpr int kMaxImageSide = 16384;
// A rig file is a few kilobytes.
constexpr std::size_t kMaxRigFileBytes = 1u << 20;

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

constexpr const char* kFixField =
    "fix the field, or start again from `station-sim rig --out RIG.yaml`";
constexpr const char* kAddField =
    "add the field, or start again from `station-sim rig --out RIG.yaml`";

// The calibration file's camera form without its `model` key, which rig files never had.
constexpr calib::CameraYamlForm kRigCamera{false};

// Runs the shared camera reader or checks, whose CalibError becomes this module's SimError.
template <class F>
auto as_sim_error(F&& f) {
  try {
    return f();
  } catch (const calib::CalibError& e) {
    throw SimError(e.what());
  }
}

void validate_camera(const SimCamera& c, const std::string& where, const std::string& name) {
  const calib::Camera& cam = c.camera;
  const auto f = [&](const char* key) { return name + "." + key; };
  if (cam.image_size.width < 1 || cam.image_size.height < 1 ||
      cam.image_size.width > kMaxImageSide || cam.image_size.height > kMaxImageSide) {
    fail(where, f("image_size"),
         "width and height must be in [1, " + std::to_string(kMaxImageSide) + "]");
  }
  // The messages name the camera by its place in the rig, whatever the Camera calls itself.
  calib::Camera named = cam;
  named.name = name;
  as_sim_error(
      [&] { calib::validate_camera(calib::YamlChecker(where, kFixField, kAddField), named); });
  const SensorModel& s = c.sensor;
  if (s.bit_depth != 8 && s.bit_depth != 10 && s.bit_depth != 12 && s.bit_depth != 14 &&
      s.bit_depth != 16) {
    fail(where, f("bit_depth"), "must be 8, 10, 12, 14 or 16, got " + std::to_string(s.bit_depth));
  }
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

void write_camera(cv::FileStorage& fs, const std::string& key, const SimCamera& c) {
  fs.startWriteStruct(key, cv::FileNode::MAP);
  calib::write_camera(fs, c.camera, kRigCamera);
  const SensorModel& s = c.sensor;
  fs << "bit_depth" << s.bit_depth << "exposure_us" << s.exposure_us << "full_well_e"
     << s.full_well_e << "read_noise_dn" << s.read_noise_dn << "psf_sigma_px" << s.psf_sigma_px
     << "gain" << s.gain;
  fs.endWriteStruct();
}

SimCamera read_camera(const cv::FileNode& root, const std::string& name, const std::string& where) {
  const cv::FileNode n = require(root, name, where, name);
  SimCamera c;
  c.camera = as_sim_error([&] {
    return calib::read_camera(calib::YamlChecker(where, kFixField, kAddField), n, name, kRigCamera);
  });
  const auto f = [&](const char* key) { return name + "." + key; };
  const auto field = [&](const char* key) { return require(n, key, where, f(key)); };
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
  std::string text;
  try {
    cv::FileStorage fs(
        "", cv::FileStorage::WRITE | cv::FileStorage::MEMORY | cv::FileStorage::FORMAT_YAML);
    // cv::write rather than operator<< for the strings, which would read one starting with '[',
    // '{', ']' or '}' as the start or end of a structure (calib/calib_file.cpp does the same).
    cv::write(fs, "format", std::string(kFormat));
    cv::write(fs, "format_version", kFormatVersion);
    cv::write(fs, "id", rig.id);
    write_camera(fs, "left", rig.left);
    write_camera(fs, "right", rig.right);
    text = fs.releaseAndGetString();
  } catch (const cv::Exception& e) {
    throw SimError(path + ": cannot write the rig file: " + e.msg);
  }
  // A station-sim killed mid-save leaves the old rig or the new one, never half a file.
  calib::AtomicWriteOptions options;
  options.what = "rig file";
  as_sim_error([&] { calib::write_file_atomically(path, text, options); });
}

SimRig load_rig(const std::string& path) {
  cv::FileStorage fs;
  as_sim_error([&] {
    const std::string text = calib::read_file_limited(path, "rig file", kMaxRigFileBytes);
    calib::open_yaml_text(calib::YamlChecker(path, kFixField, kAddField), text, "rig file", fs);
    return 0;
  });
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
