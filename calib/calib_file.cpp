// The calibration file: YAML through cv::FileStorage, validated on load, saved atomically.
//
// Layout, format_version 1 (DESIGN.md, "Data contracts"). Keys are written in this order; on load
// the order does not matter, unknown keys are ignored and a key given twice is an error.
//
//   %YAML:1.0
//   ---
//   format: stationd-calibration
//   format_version: 1
//   software_version: "0.1.0"          STATION_VERSION when the data's field is empty
//   created: "2026-12-12T12:00:00Z"    UTC ISO 8601, the time of the save when the field is empty
//   target_id: paper-two-plane-dots    a string, may be empty
//   camera_names: [ left, right ]      one name (any key-like name, e.g. camera) or left and right
//   left:                              one map per camera, keyed by its name
//      image_size: [ 1280, 1024 ]      width, height (ints); [ 0, 0 ] means unknown
//      model: pinhole
//      distortion_model: paper         paper | brown | none
//      camera_matrix: !!opencv-matrix  3x3 d: fx skew cx / 0 fy cy / 0 0 1
//      distortion_coefficients: !!opencv-matrix   1xN d: brown N=5 (k1 k2 p1 p2 k3, OpenCV order,
//                                      usable as-is by cv::projectPoints); paper N=2 (k1 k2);
//                                      none N=5 zeros, so that OpenCV users can pass it
//      R: !!opencv-matrix              3x3 d, world to camera (Xc = R Xw + t)
//      t: !!opencv-matrix              3x1 d, mm
//      rms_px: <real>                  RMS reprojection error, >= 0
//      n_points: <int>                 >= 0
//      std:                            standard deviations; each may be .Nan (not computed)
//         fx, fy, skew, cx, cy: <real>
//         distortion: !!opencv-matrix  1xN d, N as for distortion_coefficients
//         rotation: !!opencv-matrix    3x1 d, angle-axis, rad
//         t: !!opencv-matrix           3x1 d, mm
//   rig:                               with two cameras only: the right camera relative to the
//      R: !!opencv-matrix              left, X_right = R X_left + t; 3x3 d
//      t: !!opencv-matrix              3x1 d, mm
//      baseline_mm, convergence_deg, epipolar_rms_px: <real>
//
// Every number is finite except the standard deviations, which are finite and >= 0 or NaN.
// A matrix is accepted with dt d or f; an integer is accepted where a real is expected.
#include "calib/calib_file.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <ctime>
#include <filesystem>
#include <set>
#include <sstream>
#include <system_error>
#include <utility>

#include <Eigen/Dense>
#include <opencv2/core.hpp>
#include <opencv2/core/eigen.hpp>

#include "calib/error.h"

#ifndef STATION_VERSION
#define STATION_VERSION "0.0.0-unknown"
#endif

namespace station::calib {

namespace {

constexpr const char* kFormat = "stationd-calibration";
constexpr int kFormatVersion = 1;
constexpr const char* kCameraModel = "pinhole";
// Tolerance of the rotation check; a save writes 17 significant digits, so a rotation computed in
// double precision stays far inside it.
constexpr double kRotationTolerance = 1e-6;
// A calibration file is a few kilobytes; refuse to slurp something huge that was passed by mistake.
constexpr std::size_t kMaxFileBytes = 16u << 20;

constexpr const char* kRecalibrate = "recalibrate with `stationctl calibrate`";
constexpr const char* kFixField = "fix the field, or recalibrate with `stationctl calibrate`";
constexpr const char* kAddField = "add the field, or recalibrate with `stationctl calibrate`";

// Keys of the top level, which a camera name must not shadow.
const std::set<std::string>& reserved_keys() {
  static const std::set<std::string> keys = {"format",  "format_version", "software_version",
                                             "created", "target_id",      "camera_names",
                                             "rig"};
  return keys;
}

std::string errno_text(int err) { return std::error_code(err, std::generic_category()).message(); }

std::string num(double v) {
  std::ostringstream s;
  s.precision(10);
  s << v;
  return s.str();
}

std::string join(const std::string& parent, const std::string& key) {
  return parent.empty() ? key : parent + "." + key;
}

std::string size_text(int rows, int cols) {
  return std::to_string(rows) + "x" + std::to_string(cols);
}

// Coefficients the file stores for a model: `none` stores five zeros so that OpenCV users can pass
// the row to cv::projectPoints like a brown one.
int stored_distortion_count(DistortionModel model) {
  return model == DistortionModel::kNone ? 5 : distortion_size(model);
}

std::string model_terms(DistortionModel model) {
  std::string terms;
  for (const auto& t : distortion_term_names(model)) terms += (terms.empty() ? "" : " ") + t;
  return terms.empty() ? "no coefficients, written as five zeros" : terms;
}

// Builds CalibErrors that start with the file (or the failed save) and end with what to do.
class Checker {
 public:
  Checker(std::string prefix, std::string fix) : prefix_(std::move(prefix)), fix_(std::move(fix)) {}

  [[noreturn]] void fail(const std::string& field, const std::string& problem) const {
    fail(field, problem, fix_);
  }
  [[noreturn]] void fail(const std::string& field, const std::string& problem,
                         const std::string& fix) const {
    std::string message = prefix_;
    if (!field.empty()) message += field + ": ";
    message += problem;
    if (!fix.empty()) message += "; " + fix;
    throw CalibError(message);
  }

 private:
  std::string prefix_;
  std::string fix_;
};

// ---------------------------------------------------------------------------------------------
// Semantic checks, shared by save (on the data) and load (on what was parsed).

// Empty when the name can be a camera's key, otherwise what is wrong with it. FileStorage accepts
// only keys of letters, digits, '_' and '-' that start with a letter or '_'.
std::string camera_name_problem(const std::string& name) {
  if (name.empty()) return "a camera name cannot be empty";
  const auto alpha = [](char c) { return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z'); };
  const auto digit = [](char c) { return c >= '0' && c <= '9'; };
  if (!alpha(name[0]) && name[0] != '_') {
    return "camera name \"" + name + "\" must start with a letter or '_'";
  }
  for (char c : name) {
    if (!alpha(c) && !digit(c) && c != '_' && c != '-') {
      return "camera name \"" + name + "\" may only contain letters, digits, '_' and '-'";
    }
  }
  if (reserved_keys().count(name) != 0) {
    return "camera name \"" + name + "\" is a top-level key of the file";
  }
  return {};
}

void check_finite(const Checker& c, const std::string& field, double v) {
  if (!std::isfinite(v)) c.fail(field, "must be a finite number, got " + num(v));
}

void check_finite(const Checker& c, const std::string& field, const Eigen::MatrixXd& m) {
  for (int i = 0; i < m.rows(); ++i) {
    for (int j = 0; j < m.cols(); ++j) {
      if (!std::isfinite(m(i, j))) {
        c.fail(field, "entry (" + std::to_string(i) + ", " + std::to_string(j) +
                          ") must be a finite number, got " + num(m(i, j)));
      }
    }
  }
}

// A standard deviation is NaN (could not be computed) or a finite value >= 0.
void check_std(const Checker& c, const std::string& field, double v) {
  if (std::isnan(v)) return;
  if (!std::isfinite(v)) {
    c.fail(field,
           "a standard deviation must be finite, or .nan if it was not computed, got " + num(v));
  }
  if (v < 0.0) c.fail(field, "a standard deviation cannot be negative, got " + num(v));
}

void check_non_negative(const Checker& c, const std::string& field, double v) {
  check_finite(c, field, v);
  if (v < 0.0) c.fail(field, "cannot be negative, got " + num(v));
}

void check_rotation(const Checker& c, const std::string& field, const Eigen::Matrix3d& R) {
  check_finite(c, field, Eigen::MatrixXd(R));
  const double err = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (err > kRotationTolerance) {
    c.fail(field,
           "not a rotation: max |R^T R - I| = " + num(err) + " exceeds " + num(kRotationTolerance));
  }
  const double det = R.determinant();
  if (det < 0.0) c.fail(field, "not a rotation: det(R) = " + num(det) + " (a reflection)");
}

void validate_camera(const Checker& c, const CameraRecord& r) {
  const Camera& cam = r.camera;
  const std::string& n = cam.name;
  if (const std::string problem = camera_name_problem(n); !problem.empty()) {
    c.fail("camera_names", problem);
  }
  const ImageSize& size = cam.image_size;
  if (size.width < 0 || size.height < 0) {
    c.fail(n + ".image_size", "cannot be negative, got [ " + std::to_string(size.width) + ", " +
                                  std::to_string(size.height) + " ]");
  }
  if ((size.width == 0) != (size.height == 0)) {
    c.fail(n + ".image_size", "give both width and height, or [ 0, 0 ] when unknown, got [ " +
                                  std::to_string(size.width) + ", " + std::to_string(size.height) +
                                  " ]");
  }
  const Intrinsics& k = cam.intrinsics;
  const std::string km = n + ".camera_matrix";
  check_finite(c, km, Eigen::MatrixXd(k.matrix()));
  if (!(k.fx > 0.0)) c.fail(km, "fx must be positive, got " + num(k.fx));
  if (!(k.fy > 0.0)) c.fail(km, "fy must be positive, got " + num(k.fy));
  for (int i = 0; i < distortion_size(cam.model); ++i) {
    check_finite(c, n + ".distortion_coefficients", cam.dist[i]);
  }
  check_rotation(c, n + ".R", cam.pose.R);
  check_finite(c, n + ".t", Eigen::MatrixXd(cam.pose.t));
  check_non_negative(c, n + ".rms_px", r.rms_px);
  if (r.n_points < 0)
    c.fail(n + ".n_points", "cannot be negative, got " + std::to_string(r.n_points));
  const ParameterStd& s = r.std;
  const std::string sd = n + ".std.";
  check_std(c, sd + "fx", s.fx);
  check_std(c, sd + "fy", s.fy);
  check_std(c, sd + "skew", s.skew);
  check_std(c, sd + "cx", s.cx);
  check_std(c, sd + "cy", s.cy);
  for (int i = 0; i < distortion_size(cam.model); ++i) check_std(c, sd + "distortion", s.dist[i]);
  for (int i = 0; i < 3; ++i) check_std(c, sd + "rotation", s.rotation[i]);
  for (int i = 0; i < 3; ++i) check_std(c, sd + "t", s.t[i]);
}

void validate_data(const Checker& c, const CalibrationData& d) {
  const std::size_t n = d.cameras.size();
  if (n != 1 && n != 2) {
    c.fail("camera_names",
           "expected one camera, or two (left and right), got " + std::to_string(n));
  }
  if (n == 2 && (d.cameras[0].camera.name != "left" || d.cameras[1].camera.name != "right")) {
    c.fail("camera_names", "a two-camera file names its cameras [ left, right ], got [ " +
                               d.cameras[0].camera.name + ", " + d.cameras[1].camera.name + " ]");
  }
  for (const auto& r : d.cameras) validate_camera(c, r);
  if (n == 2 && !d.rig) {
    c.fail("rig",
           "missing: a file with two cameras needs the rig (the right camera relative to "
           "the left)");
  }
  if (n == 1 && d.rig) c.fail("rig", "present, but the file has only one camera");
  if (d.rig) {
    check_rotation(c, "rig.R", d.rig->R);
    check_finite(c, "rig.t", Eigen::MatrixXd(d.rig->t));
    check_non_negative(c, "rig.baseline_mm", d.rig->baseline_mm);
    check_finite(c, "rig.convergence_deg", d.rig->convergence_deg);
    check_non_negative(c, "rig.epipolar_rms_px", d.epipolar_rms_px);
  }
}

// ---------------------------------------------------------------------------------------------
// Reading FileNodes with a field path for the messages.

std::string describe(const cv::FileNode& n) {
  if (n.isNone()) return "nothing";
  if (n.isInt()) return "the integer " + std::to_string(static_cast<int>(n));
  if (n.isReal()) return "the real number " + num(n.real());
  if (n.isString()) return "the string \"" + n.string() + "\"";
  if (n.isSeq()) return "a sequence of " + std::to_string(n.size());
  if (n.isMap()) return "a map";
  return "an unknown node";
}

// A map, with each key given once (FileStorage keeps both copies of a repeated key).
void check_map(const Checker& c, const cv::FileNode& node, const std::string& field,
               const std::string& expected) {
  if (!node.isMap()) c.fail(field, "expected " + expected + ", got " + describe(node));
  std::set<std::string> keys;
  for (auto it = node.begin(); it != node.end(); ++it) {
    const std::string key = (*it).name();
    if (!keys.insert(key).second) c.fail(join(field, key), "the key is given twice");
  }
}

cv::FileNode child(const Checker& c, const cv::FileNode& map, const std::string& parent,
                   const std::string& key) {
  const cv::FileNode n = map[key];
  if (n.isNone()) c.fail(join(parent, key), "missing", kAddField);
  return n;
}

std::string read_string(const Checker& c, const cv::FileNode& map, const std::string& parent,
                        const std::string& key) {
  const cv::FileNode n = child(c, map, parent, key);
  if (!n.isString()) c.fail(join(parent, key), "expected a string, got " + describe(n));
  return n.string();
}

int to_int(const Checker& c, const cv::FileNode& n, const std::string& field) {
  if (!n.isInt()) c.fail(field, "expected an integer, got " + describe(n));
  return static_cast<int>(n);
}

int read_int(const Checker& c, const cv::FileNode& map, const std::string& parent,
             const std::string& key) {
  return to_int(c, child(c, map, parent, key), join(parent, key));
}

enum class Values { kFinite, kStd };

double to_real(const Checker& c, const cv::FileNode& n, const std::string& field, Values values,
               const std::string& entry = {}) {
  const std::string where = entry.empty() ? "" : entry + " ";
  if (!n.isInt() && !n.isReal()) c.fail(field, where + "expected a number, got " + describe(n));
  const double v = n.real();
  if (values == Values::kStd) {
    if (std::isinf(v)) {
      c.fail(field, where +
                        "a standard deviation must be finite, or .nan if it was not "
                        "computed, got " +
                        num(v));
    }
  } else if (!std::isfinite(v)) {
    c.fail(field, where + "must be a finite number, got " + num(v));
  }
  return v;
}

double read_real(const Checker& c, const cv::FileNode& map, const std::string& parent,
                 const std::string& key, Values values = Values::kFinite) {
  return to_real(c, child(c, map, parent, key), join(parent, key), values);
}

// An !!opencv-matrix map (rows, cols, dt, data in row-major order) of exactly rows x cols.
Eigen::MatrixXd read_matrix(const Checker& c, const cv::FileNode& map, const std::string& parent,
                            const std::string& key, int rows, int cols, Values values,
                            const std::string& size_note = {}) {
  const std::string field = join(parent, key);
  const cv::FileNode node = child(c, map, parent, key);
  const std::string expected = "a " + size_text(rows, cols) + " matrix" + size_note;
  check_map(c, node, field, expected + " (!!opencv-matrix with rows, cols, dt and data)");
  const int r = read_int(c, node, field, "rows");
  const int k = read_int(c, node, field, "cols");
  const std::string dt = read_string(c, node, field, "dt");
  if (dt != "d" && dt != "f") {
    c.fail(field + ".dt", "expected d (double) or f (float), got \"" + dt + "\"");
  }
  if (r != rows || k != cols) c.fail(field, "expected " + expected + ", got " + size_text(r, k));
  const cv::FileNode data = child(c, node, field, "data");
  const std::size_t count = static_cast<std::size_t>(rows) * cols;
  if (!data.isSeq() || data.size() != count) {
    c.fail(field + ".data", "expected a sequence of " + std::to_string(count) + " numbers (" +
                                size_text(rows, cols) + "), got " + describe(data));
  }
  Eigen::MatrixXd m(rows, cols);
  for (int i = 0; i < rows; ++i) {
    for (int j = 0; j < cols; ++j) {
      const std::string entry = "entry (" + std::to_string(i) + ", " + std::to_string(j) + "):";
      m(i, j) = to_real(c, data[i * cols + j], field, values, entry);
    }
  }
  return m;
}

// ---------------------------------------------------------------------------------------------
// Parsing.

CameraRecord parse_camera(const Checker& c, const cv::FileNode& root, const std::string& name) {
  const cv::FileNode node = root[name];
  if (node.isNone()) {
    c.fail(name, "missing: camera_names lists this camera but the file has no map for it",
           "add the camera's map or remove it from camera_names, or " + std::string(kRecalibrate));
  }
  check_map(c, node, name, "a map of the camera's fields");
  CameraRecord r;
  Camera& cam = r.camera;
  cam.name = name;

  const std::string size_field = name + ".image_size";
  const cv::FileNode size = child(c, node, name, "image_size");
  if (!size.isSeq() || size.size() != 2) {
    c.fail(size_field, "expected [ width, height ], got " + describe(size));
  }
  cam.image_size = {to_int(c, size[0], size_field), to_int(c, size[1], size_field)};

  const std::string model = read_string(c, node, name, "model");
  if (model != kCameraModel) {
    c.fail(name + ".model", "unknown camera model \"" + model + "\", this stationd knows only \"" +
                                kCameraModel + "\"");
  }
  const std::string dist_name = read_string(c, node, name, "distortion_model");
  const auto dist_model = parse_distortion_model(dist_name);
  if (!dist_model) {
    c.fail(name + ".distortion_model",
           "unknown distortion model \"" + dist_name + "\", expected paper, brown or none");
  }
  cam.model = *dist_model;

  const Eigen::Matrix3d K = read_matrix(c, node, name, "camera_matrix", 3, 3, Values::kFinite);
  if (K(1, 0) != 0.0 || K(2, 0) != 0.0 || K(2, 1) != 0.0 || K(2, 2) != 1.0) {
    c.fail(name + ".camera_matrix",
           "expected [ fx, skew, cx, 0, fy, cy, 0, 0, 1 ]: zeros below the diagonal and a 1 in "
           "the corner");
  }
  cam.intrinsics = Intrinsics::from_matrix(K);

  const int n_dist = stored_distortion_count(cam.model);
  const std::string dist_note =
      " for distortion_model " + dist_name + " (" + model_terms(cam.model) + ")";
  const Eigen::MatrixXd dist =
      read_matrix(c, node, name, "distortion_coefficients", 1, n_dist, Values::kFinite, dist_note);
  cam.dist.fill(0.0);
  for (int i = 0; i < distortion_size(cam.model); ++i) cam.dist[i] = dist(0, i);
  if (cam.model == DistortionModel::kNone && !dist.isZero(0.0)) {
    c.fail(name + ".distortion_coefficients",
           "distortion_model none has no distortion, expected five zeros");
  }

  cam.pose.R = read_matrix(c, node, name, "R", 3, 3, Values::kFinite);
  cam.pose.t = read_matrix(c, node, name, "t", 3, 1, Values::kFinite);
  r.rms_px = read_real(c, node, name, "rms_px");
  r.n_points = read_int(c, node, name, "n_points");

  const std::string std_field = name + ".std";
  const cv::FileNode sn = child(c, node, name, "std");
  check_map(c, sn, std_field, "a map of standard deviations");
  ParameterStd& s = r.std;
  s.fx = read_real(c, sn, std_field, "fx", Values::kStd);
  s.fy = read_real(c, sn, std_field, "fy", Values::kStd);
  s.skew = read_real(c, sn, std_field, "skew", Values::kStd);
  s.cx = read_real(c, sn, std_field, "cx", Values::kStd);
  s.cy = read_real(c, sn, std_field, "cy", Values::kStd);
  const Eigen::MatrixXd sd =
      read_matrix(c, sn, std_field, "distortion", 1, n_dist, Values::kStd, dist_note);
  s.dist.fill(0.0);
  for (int i = 0; i < distortion_size(cam.model); ++i) s.dist[i] = sd(0, i);
  s.rotation = read_matrix(c, sn, std_field, "rotation", 3, 1, Values::kStd);
  s.t = read_matrix(c, sn, std_field, "t", 3, 1, Values::kStd);
  return r;
}

RigGeometry parse_rig(const Checker& c, const cv::FileNode& node, double* epipolar_rms_px) {
  check_map(c, node, "rig", "a map (R, t, baseline_mm, convergence_deg, epipolar_rms_px)");
  RigGeometry g;
  g.R = read_matrix(c, node, "rig", "R", 3, 3, Values::kFinite);
  g.t = read_matrix(c, node, "rig", "t", 3, 1, Values::kFinite);
  g.baseline_mm = read_real(c, node, "rig", "baseline_mm");
  g.convergence_deg = read_real(c, node, "rig", "convergence_deg");
  *epipolar_rms_px = read_real(c, node, "rig", "epipolar_rms_px");
  return g;
}

// "(12): Missing ':'" from OpenCV's parser becomes "line 12: Missing ':'".
std::string yaml_error_text(const cv::Exception& e) {
  // OpenCV 4 puts the parser's "(line): message" into the function-name slot of the exception.
  const std::string& f = e.func;
  const auto close = f.find("): ");
  if (!f.empty() && f[0] == '(' && close != std::string::npos) {
    return "line " + f.substr(1, close - 1) + ": " + f.substr(close + 3);
  }
  return e.err.empty() ? std::string(e.what()) : e.err;
}

CalibrationData parse_calibration(const std::string& text, const std::string& path) {
  const Checker c(path + ": ", kFixField);
  const std::string not_yaml_fix =
      "pass the right file, restore " + path + ".bak, or " + std::string(kRecalibrate);
  // FileStorage would also parse XML or JSON; the contract is YAML, with its header.
  const std::string bom = "\xEF\xBB\xBF";
  const std::size_t start = text.compare(0, bom.size(), bom) == 0 ? bom.size() : 0;
  if (text.compare(start, 5, "%YAML") != 0) {
    c.fail("", "not a YAML calibration file (it does not start with %YAML:1.0)", not_yaml_fix);
  }
  cv::FileStorage fs;
  try {
    fs.open(text, cv::FileStorage::READ | cv::FileStorage::MEMORY | cv::FileStorage::FORMAT_YAML);
  } catch (const cv::Exception& e) {
    c.fail("", "not valid YAML: " + yaml_error_text(e), not_yaml_fix);
  }
  if (!fs.isOpened()) c.fail("", "not valid YAML: cannot be parsed", not_yaml_fix);
  const cv::FileNode root = fs.root();
  if (root.isNone()) c.fail("", "the file has no fields", not_yaml_fix);
  check_map(c, root, "", "a map of fields at the top level");

  // The format comes first so that another YAML file is reported as such, not by its fields.
  const cv::FileNode format = root["format"];
  if (format.isNone() || !format.isString() || format.string() != kFormat) {
    c.fail("format",
           "expected \"" + std::string(kFormat) + "\", got " + describe(format) +
               ": this is not a stationd calibration file",
           "pass the right file, or " + std::string(kRecalibrate));
  }
  const int version = read_int(c, root, "", "format_version");
  if (version != kFormatVersion) {
    c.fail("format_version",
           "version " + std::to_string(version) + " is not supported, this stationd reads " +
               std::to_string(kFormatVersion),
           "use the stationd that wrote the file, or " + std::string(kRecalibrate));
  }

  CalibrationData d;
  d.software_version = read_string(c, root, "", "software_version");
  d.created = read_string(c, root, "", "created");
  d.target_id = read_string(c, root, "", "target_id");

  const cv::FileNode names = child(c, root, "", "camera_names");
  if (!names.isSeq())
    c.fail("camera_names", "expected a sequence of names, got " + describe(names));
  std::set<std::string> seen;
  for (std::size_t i = 0; i < names.size(); ++i) {
    const cv::FileNode n = names[static_cast<int>(i)];
    if (!n.isString()) c.fail("camera_names", "expected names (strings), got " + describe(n));
    const std::string name = n.string();
    if (const std::string problem = camera_name_problem(name); !problem.empty()) {
      c.fail("camera_names", problem);
    }
    if (!seen.insert(name).second) c.fail("camera_names", "\"" + name + "\" is listed twice");
  }
  if (names.size() != 1 && names.size() != 2) {
    c.fail("camera_names",
           "expected one camera, or two (left and right), got " + std::to_string(names.size()));
  }
  for (std::size_t i = 0; i < names.size(); ++i) {
    d.cameras.push_back(parse_camera(c, root, names[static_cast<int>(i)].string()));
  }

  const cv::FileNode rig = root["rig"];
  if (!rig.isNone()) d.rig = parse_rig(c, rig, &d.epipolar_rms_px);
  validate_data(c, d);
  return d;
}

// ---------------------------------------------------------------------------------------------
// Writing.

void write_matrix(cv::FileStorage& fs, const std::string& key, const Eigen::MatrixXd& m) {
  cv::Mat mat;
  cv::eigen2cv(m, mat);
  cv::write(fs, key, mat);
}

// The model's coefficients, zero-padded to what the file stores for it.
Eigen::MatrixXd distortion_row(DistortionModel model, const DistortionCoeffs& values) {
  Eigen::MatrixXd row = Eigen::MatrixXd::Zero(1, stored_distortion_count(model));
  for (int i = 0; i < distortion_size(model); ++i) row(0, i) = values[i];
  return row;
}

void write_camera(cv::FileStorage& fs, const CameraRecord& r) {
  const Camera& cam = r.camera;
  fs.startWriteStruct(cam.name, cv::FileNode::MAP);
  fs.startWriteStruct("image_size", cv::FileNode::SEQ | cv::FileNode::FLOW);
  cv::write(fs, "", cam.image_size.width);
  cv::write(fs, "", cam.image_size.height);
  fs.endWriteStruct();
  cv::write(fs, "model", std::string(kCameraModel));
  cv::write(fs, "distortion_model", std::string(to_string(cam.model)));
  write_matrix(fs, "camera_matrix", cam.intrinsics.matrix());
  write_matrix(fs, "distortion_coefficients", distortion_row(cam.model, cam.dist));
  write_matrix(fs, "R", cam.pose.R);
  write_matrix(fs, "t", cam.pose.t);
  cv::write(fs, "rms_px", r.rms_px);
  cv::write(fs, "n_points", r.n_points);
  fs.startWriteStruct("std", cv::FileNode::MAP);
  cv::write(fs, "fx", r.std.fx);
  cv::write(fs, "fy", r.std.fy);
  cv::write(fs, "skew", r.std.skew);
  cv::write(fs, "cx", r.std.cx);
  cv::write(fs, "cy", r.std.cy);
  write_matrix(fs, "distortion", distortion_row(cam.model, r.std.dist));
  write_matrix(fs, "rotation", r.std.rotation);
  write_matrix(fs, "t", r.std.t);
  fs.endWriteStruct();
  fs.endWriteStruct();
}

std::string serialize(const CalibrationData& d) {
  cv::FileStorage fs(
      "", cv::FileStorage::WRITE | cv::FileStorage::MEMORY | cv::FileStorage::FORMAT_YAML);
  // cv::write rather than operator<<, which would read a string starting with '[' or '{' as the
  // start of a structure.
  cv::write(fs, "format", std::string(kFormat));
  cv::write(fs, "format_version", kFormatVersion);
  cv::write(fs, "software_version", d.software_version);
  cv::write(fs, "created", d.created);
  cv::write(fs, "target_id", d.target_id);
  fs.startWriteStruct("camera_names", cv::FileNode::SEQ | cv::FileNode::FLOW);
  for (const auto& r : d.cameras) cv::write(fs, "", r.camera.name);
  fs.endWriteStruct();
  for (const auto& r : d.cameras) write_camera(fs, r);
  if (d.rig) {
    fs.startWriteStruct("rig", cv::FileNode::MAP);
    write_matrix(fs, "R", d.rig->R);
    write_matrix(fs, "t", d.rig->t);
    cv::write(fs, "baseline_mm", d.rig->baseline_mm);
    cv::write(fs, "convergence_deg", d.rig->convergence_deg);
    cv::write(fs, "epipolar_rms_px", d.epipolar_rms_px);
    fs.endWriteStruct();
  }
  return fs.releaseAndGetString();
}

std::string utc_now_iso8601() {
  const std::time_t now = std::chrono::system_clock::to_time_t(std::chrono::system_clock::now());
  std::tm tm{};
  gmtime_r(&now, &tm);
  char buf[32];
  std::strftime(buf, sizeof(buf), "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

// ---------------------------------------------------------------------------------------------
// POSIX file handling.

// Closes the descriptor on every path out of a function.
class Fd {
 public:
  explicit Fd(int fd = -1) : fd_(fd) {}
  Fd(const Fd&) = delete;
  Fd& operator=(const Fd&) = delete;
  ~Fd() {
    if (fd_ >= 0) ::close(fd_);
  }
  int get() const { return fd_; }
  void reset(int fd) {
    close();
    fd_ = fd;
  }
  // Returns 0 or the errno of close(), which can report a failed delayed write.
  int close() {
    const int fd = std::exchange(fd_, -1);
    return fd >= 0 && ::close(fd) != 0 ? errno : 0;
  }

 private:
  int fd_;
};

// Returns 0 or an errno.
int write_all(int fd, const char* data, std::size_t size) {
  while (size > 0) {
    const ssize_t n = ::write(fd, data, size);
    if (n < 0) {
      if (errno == EINTR) continue;
      return errno;
    }
    data += n;
    size -= static_cast<std::size_t>(n);
  }
  return 0;
}

// Copies a file for the backup where a hard link is not possible. Returns 0 or an errno; a partial
// copy is removed.
int copy_file(const std::string& from, const std::string& to) {
  Fd in(::open(from.c_str(), O_RDONLY | O_CLOEXEC));
  if (in.get() < 0) return errno;
  Fd out(::open(to.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666));
  if (out.get() < 0) return errno;
  int err = 0;
  char buf[1 << 16];
  while (err == 0) {
    const ssize_t n = ::read(in.get(), buf, sizeof(buf));
    if (n < 0) {
      if (errno == EINTR) continue;
      err = errno;
    } else if (n == 0) {
      break;
    } else {
      err = write_all(out.get(), buf, static_cast<std::size_t>(n));
    }
  }
  if (err == 0 && ::fsync(out.get()) != 0) err = errno;
  if (const int close_err = out.close(); err == 0) err = close_err;
  if (err != 0) ::unlink(to.c_str());
  return err;
}

[[noreturn]] void save_failed(const std::string& path, const std::string& step, int err) {
  throw CalibError("cannot save calibration " + path + ": " + step + ": " + errno_text(err) +
                   "; the previous file, if any, is unchanged; check that the directory exists "
                   "and is writable and that the disk is not full");
}

// The temporary file beside the target; removed unless it was renamed into place.
class TempFile {
 public:
  explicit TempFile(std::string path) : path_(std::move(path)) {}
  TempFile(const TempFile&) = delete;
  TempFile& operator=(const TempFile&) = delete;
  ~TempFile() {
    fd_.close();
    if (created_ && !committed_) ::unlink(path_.c_str());
  }
  // Returns 0 or an errno.
  int create() {
    // The name carries our pid, so a file already there is a leftover of a crashed process.
    ::unlink(path_.c_str());
    const int fd = ::open(path_.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
    if (fd < 0) return errno;
    fd_.reset(fd);
    created_ = true;
    return 0;
  }
  int fd() const { return fd_.get(); }
  int close() { return fd_.close(); }
  const std::string& path() const { return path_; }
  void commit() { committed_ = true; }

 private:
  std::string path_;
  Fd fd_;
  bool created_ = false;
  bool committed_ = false;
};

void write_atomically(const std::string& path, const std::string& text) {
  // The existing file, if any: it must be a regular file (renaming over a symbolic link would
  // replace the link, not what it points to), and the new file keeps its permissions.
  struct stat old {};
  bool exists = false;
  if (::lstat(path.c_str(), &old) == 0) {
    if (!S_ISREG(old.st_mode)) {
      throw CalibError("cannot save calibration " + path +
                       ": it exists and is not a regular file (a directory or a symbolic link); "
                       "pass the path of a regular file");
    }
    exists = true;
  } else if (errno != ENOENT) {
    save_failed(path, "cannot inspect it", errno);
  }

  TempFile tmp(path + ".tmp." + std::to_string(::getpid()));
  if (const int err = tmp.create(); err != 0) {
    save_failed(path, "cannot create the temporary file " + tmp.path(), err);
  }
  if (exists && ::fchmod(tmp.fd(), old.st_mode & 07777) != 0) {
    save_failed(path, "cannot set the permissions of " + tmp.path(), errno);
  }
  if (const int err = write_all(tmp.fd(), text.data(), text.size()); err != 0) {
    save_failed(path, "cannot write " + tmp.path(), err);
  }
  if (::fsync(tmp.fd()) != 0) save_failed(path, "cannot sync " + tmp.path(), errno);
  if (const int err = tmp.close(); err != 0) save_failed(path, "cannot close " + tmp.path(), err);

  if (exists) {
    // A hard link keeps the previous calibration under .bak without copying, and without a
    // moment in which `path` is missing.
    const std::string bak = path + ".bak";
    if (::unlink(bak.c_str()) != 0 && errno != ENOENT) {
      save_failed(path, "cannot remove the old backup " + bak, errno);
    }
    if (::link(path.c_str(), bak.c_str()) != 0) {
      const int err = errno;
      if (err != EXDEV && err != EPERM && err != ENOTSUP) {
        save_failed(path, "cannot keep the previous file as " + bak, err);
      }
      if (const int copy_err = copy_file(path, bak); copy_err != 0) {
        save_failed(path, "cannot copy the previous file to " + bak, copy_err);
      }
    }
  }
  if (::rename(tmp.path().c_str(), path.c_str()) != 0) {
    save_failed(path, "cannot rename " + tmp.path() + " over it", errno);
  }
  tmp.commit();

  // The rename is durable only once the directory entry is on disk.
  std::string dir = std::filesystem::path(path).parent_path().string();
  if (dir.empty()) dir = ".";
  Fd dir_fd(::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC));
  int err = dir_fd.get() < 0 ? errno : 0;
  // Some file systems cannot sync a directory (EINVAL); the rename is then as durable as it gets.
  if (err == 0 && ::fsync(dir_fd.get()) != 0 && errno != EINVAL) err = errno;
  if (err != 0) {
    throw CalibError(
        "calibration " + path + " was written, but its directory " + dir +
        " could not be synced: " + errno_text(err) +
        "; the new file may be lost on a power failure, check the disk and save again");
  }
}

std::string read_whole_file(const std::string& path) {
  const Checker c(path + ": ", "");
  Fd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (fd.get() < 0) {
    const int err = errno;
    if (err == ENOENT) {
      c.fail("", "cannot open the calibration file: " + errno_text(err),
             "pass the right path, or create it with `stationctl calibrate`");
    }
    c.fail("", "cannot open the calibration file: " + errno_text(err),
           "check the file's permissions");
  }
  std::string text;
  char buf[1 << 16];
  for (;;) {
    const ssize_t n = ::read(fd.get(), buf, sizeof(buf));
    if (n < 0) {
      if (errno == EINTR) continue;
      c.fail("", "cannot read the calibration file: " + errno_text(errno),
             "pass the path of a readable regular file");
    }
    if (n == 0) break;
    text.append(buf, static_cast<std::size_t>(n));
    if (text.size() > kMaxFileBytes) {
      c.fail("",
             "larger than " + std::to_string(kMaxFileBytes >> 20) +
                 " MiB, too large to be a calibration file",
             "pass the right file");
    }
  }
  return text;
}

}  // namespace

// ---------------------------------------------------------------------------------------------

const CameraRecord* CalibrationData::find(const std::string& name) const {
  for (const auto& r : cameras) {
    if (r.camera.name == name) return &r;
  }
  return nullptr;
}

CameraRecord make_record(const CameraCalibration& c) {
  CameraRecord r;
  r.camera = c.camera;
  r.std = c.std;
  r.rms_px = c.rms_px;
  r.n_points = c.n_points;
  return r;
}

CalibrationData make_calibration_data(const CameraCalibration& c, const std::string& target_id) {
  CalibrationData d;
  d.cameras.push_back(make_record(c));
  d.target_id = target_id;
  return d;
}

CalibrationData make_calibration_data(const StereoCalibration& s, const std::string& target_id) {
  CalibrationData d;
  d.cameras.push_back(make_record(s.left));
  d.cameras.push_back(make_record(s.right));
  // The file's rig is defined between "left" and "right", whatever the calibration named them.
  d.cameras[0].camera.name = "left";
  d.cameras[1].camera.name = "right";
  d.rig = s.geometry;
  d.epipolar_rms_px = s.epipolar_rms_px;
  d.target_id = target_id;
  return d;
}

void save_calibration(const std::string& path, const CalibrationData& data) {
  CalibrationData d = data;
  if (d.software_version.empty()) d.software_version = STATION_VERSION;
  if (d.created.empty()) d.created = utc_now_iso8601();
  const std::string nothing_written =
      "nothing was written; the calibration produced invalid values, " + std::string(kRecalibrate);
  validate_data(Checker("cannot save calibration " + path + ": ", nothing_written), d);

  std::string text;
  try {
    text = serialize(d);
  } catch (const cv::Exception& e) {
    throw CalibError("cannot save calibration " + path + ": cv::FileStorage failed: " + e.err +
                     "; " + nothing_written);
  }
  // Read the text back before it reaches the disk, so that a save never leaves a file that load
  // rejects (e.g. a string FileStorage cannot store as given).
  CalibrationData back;
  try {
    back = parse_calibration(text, path);
  } catch (const CalibError& e) {
    throw CalibError("cannot save calibration " + path + ": it would not load back (" + e.what() +
                     "); nothing was written");
  }
  if (back.target_id != d.target_id || back.created != d.created ||
      back.software_version != d.software_version) {
    throw CalibError("cannot save calibration " + path +
                     ": target_id, created or software_version does not survive YAML as given; "
                     "use printable text that does not start and end with a quote; nothing was "
                     "written");
  }
  write_atomically(path, text);
}

CalibrationData load_calibration(const std::string& path) {
  return parse_calibration(read_whole_file(path), path);
}

}  // namespace station::calib
