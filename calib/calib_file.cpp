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
//   world_frame: right-handed          or left-handed; optional, a file without it is right-handed
//   world_mirror_axis: z               with left-handed only (and then required): x, y or z, the
//                                      axis negated; R, t and the rig map the user's frame with
//                                      that axis negated, so that every R stays a rotation
//   camera_names: [ left, right ]      one name (any key-like name, e.g. camera) or left and right
//   left:                              one map per camera, keyed by its name
//      image_size: [ 1280, 1024 ]      the camera's YAML form (calib/camera_yaml.h), with the
//      model: pinhole                  model key; image_size [ 0, 0 ] means unknown
//      distortion_model, camera_matrix, distortion_coefficients, R, t
//      rms_px: <real>                  RMS reprojection error, >= 0
//      n_points: <int>                 >= 0
//      std:                            standard deviations; each may be .Nan (not computed)
//         fx, fy, skew, cx, cy: <real>
//         distortion: !!opencv-matrix  1xN d, N as for distortion_coefficients
//         rotation: !!opencv-matrix    3x1 d, angle-axis, rad
//         t: !!opencv-matrix           3x1 d, mm
//      covariance: !!opencv-matrix     optional: 16x16 d, the joint covariance of the parameters
//                                      (calib/camera_covariance.h), in this order: fx fy skew cx
//                                      cy (px), distortion 0..4 (the coefficients' own units, as
//                                      in distortion_coefficients, zero past the model's), the
//                                      rotation's angle-axis (rad), t (mm); zero rows and columns
//                                      for fixed parameters. Finite, symmetric, diagonal >= 0.
//                                      Without it the measurement has no calibration share.
//   rig:                               with two cameras only: the right camera relative to the
//      R: !!opencv-matrix              left, X_right = R X_left + t; 3x3 d
//      t: !!opencv-matrix              3x1 d, mm
//      baseline_mm, convergence_deg, epipolar_rms_px: <real>
//   laser_plane:                       optional: the laser sheet (calib/laser_plane.h), in the
//      point: !!opencv-matrix          frame of the camera poses; 3x1 d, mm, on the plane
//      normal: !!opencv-matrix         3x1 d, unit within 1e-6 (normalised on load)
//      sigma_offset_mm: <real>         standard deviation along the normal at point
//      sigma_tilt_deg: !!opencv-matrix 1x2 d, of the normal's tilt towards the points' longest
//                                      in-plane direction, then across it (degrees)
//      rms_mm: <real>                  RMS distance of the points from the plane, >= 0
//      points: <int>                   points used, >= 3
//      source: "target images"         or "cylinder" or "online"
//
// format_version rule: the loader ignores unknown keys, so a node added as optional (as
// laser_plane and a camera's covariance were) keeps format_version 1: older readers load such a
// file as before and ignore the node, and this reader loads files without it exactly as before. A
// change that an older reader would misread (a key's meaning, unit or layout changed, or a new node
// made required) bumps format_version to 2, and the loader then keeps reading 1.
//
// Every number is finite except the standard deviations, which are finite and >= 0 or NaN.
// A matrix is accepted with dt d or f; an integer is accepted where a real is expected.
#include "calib/calib_file.h"

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <ctime>
#include <exception>
#include <filesystem>
#include <set>
#include <sstream>
#include <string_view>
#include <system_error>
#include <utility>

#include <Eigen/Dense>
#include <opencv2/core.hpp>
#include <opencv2/core/eigen.hpp>

#include "calib/atomic_file.h"
#include "calib/camera_yaml.h"
#include "calib/error.h"
#include "calib/image_file.h"
#include "calib/input_file.h"

#ifndef STATION_VERSION
#define STATION_VERSION "0.0.0-unknown"
#endif

namespace station::calib {

namespace {

constexpr const char* kFormat = "stationd-calibration";
constexpr int kFormatVersion = 1;
// A calibration file is a few kilobytes; refuse to slurp something huge that was passed by mistake.
constexpr std::size_t kMaxFileBytes = 1u << 20;
// Image sides of a camera: 65535 at most, and at most ImageLimits' pixel count, so that the
// calibrated camera's images can be read (calib/image_file.h).
constexpr int kMaxImageSide = 65535;
// Cameras whose centres are closer than this (mm), or closer than kCoincidentFraction of their
// distance from the world origin, cannot triangulate anything.
constexpr double kMinBaselineMm = 1e-3;
constexpr double kCoincidentFraction = 1e-6;
// How closely the rig block must agree with the rig computed from the two camera poses. A save
// writes 17 significant digits, far inside these.
constexpr double kRigRotationTolerance = 1e-6;
constexpr double kRigRelativeTolerance = 1e-6;  // of the cameras' distance from the origin, mm
constexpr double kRigConvergenceToleranceDeg = 1e-3;

constexpr const char* kRecalibrate = "recalibrate with `stationctl calibrate`";
constexpr const char* kFixField = "fix the field, or recalibrate with `stationctl calibrate`";
constexpr const char* kAddField = "add the field, or recalibrate with `stationctl calibrate`";

using Checker = YamlChecker;
using Values = YamlChecker::Values;

// Keys of the top level, which a camera name must not shadow.
const std::set<std::string>& reserved_keys() {
  static const std::set<std::string> keys = {
      "format",      "format_version",    "software_version", "created", "target_id",
      "world_frame", "world_mirror_axis", "camera_names",     "rig",     "laser_plane"};
  return keys;
}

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

// A standard deviation is NaN (could not be computed) or a finite value >= 0.
void check_std(const Checker& c, const std::string& field, double v) {
  if (std::isnan(v)) return;
  if (!std::isfinite(v)) {
    c.fail(field, "a standard deviation must be finite, or .nan if it was not computed, got " +
                      yaml_number(v));
  }
  if (v < 0.0) c.fail(field, "a standard deviation cannot be negative, got " + yaml_number(v));
}

void check_non_negative(const Checker& c, const std::string& field, double v) {
  c.check_finite(field, v);
  if (v < 0.0) c.fail(field, "cannot be negative, got " + yaml_number(v));
}

// Symmetric to this fraction of sqrt(C_ii C_jj); a save writes 17 significant digits.
constexpr double kCovarianceSymmetry = 1e-6;

// A covariance: finite, symmetric, no negative variance.
void check_covariance(const Checker& c, const std::string& field, const CameraCovariance& m) {
  c.check_finite(field, Eigen::MatrixXd(m));
  for (int i = 0; i < kCameraParameterCount; ++i) {
    if (m(i, i) < 0.0) {
      c.fail(field, "a variance cannot be negative, got " + yaml_number(m(i, i)) +
                        " on the diagonal for " + std::string(camera_parameter_names()[i]) +
                        " (row " + std::to_string(i) + ")");
    }
  }
  for (int i = 0; i < kCameraParameterCount; ++i) {
    for (int j = i + 1; j < kCameraParameterCount; ++j) {
      const double limit = kCovarianceSymmetry * std::sqrt(m(i, i) * m(j, j));
      if (std::abs(m(i, j) - m(j, i)) > limit) {
        c.fail(field, "not symmetric: row " + std::to_string(i) + " column " + std::to_string(j) +
                          " is " + yaml_number(m(i, j)) + " but row " + std::to_string(j) +
                          " column " + std::to_string(i) + " is " + yaml_number(m(j, i)));
      }
    }
  }
}

void validate_record(const Checker& c, const CameraRecord& r) {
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
  if (size.width > kMaxImageSide || size.height > kMaxImageSide ||
      std::int64_t{size.width} * size.height > ImageLimits{}.max_pixels) {
    c.fail(n + ".image_size", "[ " + std::to_string(size.width) + ", " +
                                  std::to_string(size.height) + " ] is beyond the limit of " +
                                  std::to_string(kMaxImageSide) + " pixels a side and " +
                                  std::to_string(ImageLimits{}.max_pixels) + " pixels in all");
  }
  if ((size.width == 0) != (size.height == 0)) {
    c.fail(n + ".image_size", "give both width and height, or [ 0, 0 ] when unknown, got [ " +
                                  std::to_string(size.width) + ", " + std::to_string(size.height) +
                                  " ]");
  }
  validate_camera(c, cam);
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
  if (r.covariance) check_covariance(c, n + ".covariance", *r.covariance);
}

std::string vector_text(const Eigen::Vector3d& v) {
  return "[ " + yaml_number(v.x()) + ", " + yaml_number(v.y()) + ", " + yaml_number(v.z()) + " ]";
}

// The two cameras must be apart, and the rig block must be the rig of the two camera poses
// (calib::rig_geometry): a hand edit of one without the other would triangulate with either.
void check_rig_consistency(const Checker& c, const Camera& left, const Camera& right,
                           const RigGeometry& rig) {
  const Eigen::Vector3d cl = -left.pose.R.transpose() * left.pose.t;
  const Eigen::Vector3d cr = -right.pose.R.transpose() * right.pose.t;
  const double scale = std::max({1.0, cl.norm(), cr.norm()});
  const double baseline = (cr - cl).norm();
  const double min_baseline = std::max(kMinBaselineMm, kCoincidentFraction * scale);
  if (!(baseline >= min_baseline)) {
    c.fail("right.t",
           "the cameras coincide: their centres " + vector_text(cl) + " and " + vector_text(cr) +
               " mm are " + yaml_number(baseline) + " mm apart, less than " +
               yaml_number(min_baseline) + " mm; a stereo pair needs a baseline",
           "recalibrate with `stationctl calibrate`, with images of both cameras");
  }
  const RigGeometry expected = rig_geometry(left, right);
  const std::string fix =
      "the rig block must be the right camera's pose relative to the left (X_right = R X_left + "
      "t): restore the file as saved, or recalibrate with `stationctl calibrate`";
  const double r_error = (rig.R - expected.R).cwiseAbs().maxCoeff();
  if (r_error > kRigRotationTolerance) {
    c.fail("rig.R",
           "contradicts the camera poses (right.R left.R^T): entries differ by up to " +
               yaml_number(r_error) + ", more than " + yaml_number(kRigRotationTolerance),
           fix);
  }
  const double t_tolerance = kRigRelativeTolerance * scale;
  const double t_error = (rig.t - expected.t).norm();
  if (t_error > t_tolerance) {
    c.fail("rig.t",
           "is " + vector_text(rig.t) + " mm, but the camera poses give " +
               vector_text(expected.t) + " mm (" + yaml_number(t_error) + " mm apart, more than " +
               yaml_number(t_tolerance) + ")",
           fix);
  }
  if (std::abs(rig.baseline_mm - expected.baseline_mm) > t_tolerance) {
    c.fail("rig.baseline_mm",
           "is " + yaml_number(rig.baseline_mm) + " mm, but the camera poses are " +
               yaml_number(expected.baseline_mm) + " mm apart",
           fix);
  }
  if (std::abs(rig.convergence_deg - expected.convergence_deg) > kRigConvergenceToleranceDeg) {
    c.fail("rig.convergence_deg",
           "is " + yaml_number(rig.convergence_deg) + " deg, but the camera poses give " +
               yaml_number(expected.convergence_deg) + " deg",
           fix);
  }
}

// The sources `stationctl calibrate` and stationd write (docs/calibration.md, "The laser plane").
const std::set<std::string>& laser_plane_sources() {
  static const std::set<std::string> sources = {"target images", "cylinder", "online"};
  return sources;
}

// A normal within this of unit length is normalised on load; a save writes 17 digits.
constexpr double kUnitNormalTolerance = 1e-6;

void validate_laser_plane(const Checker& c, const LaserPlane& p) {
  c.check_finite("laser_plane.point", Eigen::MatrixXd(p.point));
  c.check_finite("laser_plane.normal", Eigen::MatrixXd(p.normal));
  if (!(std::abs(p.normal.norm() - 1.0) <= kUnitNormalTolerance)) {
    c.fail("laser_plane.normal", "is " + vector_text(p.normal) + ", of length " +
                                     yaml_number(p.normal.norm()) +
                                     ": a normal must be a unit vector (within " +
                                     yaml_number(kUnitNormalTolerance) + ")");
  }
  check_std(c, "laser_plane.sigma_offset_mm", p.sigma_offset_mm);
  for (int i = 0; i < 2; ++i) check_std(c, "laser_plane.sigma_tilt_deg", p.sigma_tilt_deg[i]);
  check_non_negative(c, "laser_plane.rms_mm", p.rms_mm);
  if (p.points < 3) {
    c.fail("laser_plane.points",
           "a plane is fitted to 3 points at least, got " + std::to_string(p.points));
  }
  if (laser_plane_sources().count(p.source) == 0) {
    c.fail("laser_plane.source",
           "expected \"target images\", \"cylinder\" or \"online\", got \"" + p.source + "\"");
  }
}

void validate_data(const Checker& c, const CalibrationData& d) {
  if (d.world_frame.mirrored_axis < 0 || d.world_frame.mirrored_axis > 2) {
    c.fail("world_mirror_axis",
           "expected x, y or z, got axis " + std::to_string(d.world_frame.mirrored_axis));
  }
  const std::size_t n = d.cameras.size();
  if (n != 1 && n != 2) {
    c.fail("camera_names",
           "expected one camera, or two (left and right), got " + std::to_string(n));
  }
  if (n == 2 && (d.cameras[0].camera.name != "left" || d.cameras[1].camera.name != "right")) {
    c.fail("camera_names", "a two-camera file names its cameras [ left, right ], got [ " +
                               d.cameras[0].camera.name + ", " + d.cameras[1].camera.name + " ]");
  }
  for (const auto& r : d.cameras) validate_record(c, r);
  if (n == 2 && !d.rig) {
    c.fail("rig",
           "missing: a file with two cameras needs the rig (the right camera relative to "
           "the left)");
  }
  if (n == 1 && d.rig) c.fail("rig", "present, but the file has only one camera");
  if (d.rig) {
    c.check_rotation("rig.R", d.rig->R);
    c.check_finite("rig.t", Eigen::MatrixXd(d.rig->t));
    check_non_negative(c, "rig.baseline_mm", d.rig->baseline_mm);
    c.check_finite("rig.convergence_deg", d.rig->convergence_deg);
    check_non_negative(c, "rig.epipolar_rms_px", d.epipolar_rms_px);
    check_rig_consistency(c, d.cameras[0].camera, d.cameras[1].camera, *d.rig);
  }
  if (d.laser_plane) validate_laser_plane(c, *d.laser_plane);
}

// ---------------------------------------------------------------------------------------------
// Parsing.

CameraRecord parse_camera(const Checker& c, const cv::FileNode& root, const std::string& name) {
  const cv::FileNode node = root[name];
  if (node.isNone()) {
    c.fail(name, "missing: camera_names lists this camera but the file has no map for it",
           "add the camera's map or remove it from camera_names, or " + std::string(kRecalibrate));
  }
  CameraRecord r;
  r.camera = read_camera(c, node, name);
  r.rms_px = c.read_real(node, name, "rms_px");
  r.n_points = c.read_int(node, name, "n_points");

  const std::string std_field = name + ".std";
  const cv::FileNode sn = c.child(node, name, "std");
  c.check_map(sn, std_field, "a map of standard deviations");
  ParameterStd& s = r.std;
  s.fx = c.read_real(sn, std_field, "fx", Values::kStd);
  s.fy = c.read_real(sn, std_field, "fy", Values::kStd);
  s.skew = c.read_real(sn, std_field, "skew", Values::kStd);
  s.cx = c.read_real(sn, std_field, "cx", Values::kStd);
  s.cy = c.read_real(sn, std_field, "cy", Values::kStd);
  const DistortionModel model = r.camera.model;
  const Eigen::MatrixXd sd =
      c.read_matrix(sn, std_field, "distortion", 1, stored_distortion_count(model), Values::kStd,
                    distortion_row_note(model));
  s.dist.fill(0.0);
  for (int i = 0; i < distortion_size(model); ++i) s.dist[i] = sd(0, i);
  s.rotation = c.read_matrix(sn, std_field, "rotation", 3, 1, Values::kStd);
  s.t = c.read_matrix(sn, std_field, "t", 3, 1, Values::kStd);
  if (!node["covariance"].isNone()) {
    const std::string field = name + ".covariance";
    const CameraCovariance m = c.read_matrix(
        node, name, "covariance", kCameraParameterCount, kCameraParameterCount, Values::kFinite,
        "the joint covariance of fx fy skew cx cy, distortion 0..4, rotation, t");
    check_covariance(c, field, m);
    r.covariance = 0.5 * (m + m.transpose());
  }
  return r;
}

RigGeometry parse_rig(const Checker& c, const cv::FileNode& node, double* epipolar_rms_px) {
  c.check_map(node, "rig", "a map (R, t, baseline_mm, convergence_deg, epipolar_rms_px)");
  RigGeometry g;
  g.R = c.read_matrix(node, "rig", "R", 3, 3, Values::kFinite);
  g.t = c.read_matrix(node, "rig", "t", 3, 1, Values::kFinite);
  g.baseline_mm = c.read_real(node, "rig", "baseline_mm");
  g.convergence_deg = c.read_real(node, "rig", "convergence_deg");
  *epipolar_rms_px = c.read_real(node, "rig", "epipolar_rms_px");
  return g;
}

LaserPlane parse_laser_plane(const Checker& c, const cv::FileNode& node) {
  const std::string f = "laser_plane";
  c.check_map(node, f,
              "a map (point, normal, sigma_offset_mm, sigma_tilt_deg, rms_mm, points, source)");
  LaserPlane p;
  p.point = c.read_matrix(node, f, "point", 3, 1, Values::kFinite);
  p.normal = c.read_matrix(node, f, "normal", 3, 1, Values::kFinite);
  p.sigma_offset_mm = c.read_real(node, f, "sigma_offset_mm", Values::kStd);
  p.sigma_tilt_deg = c.read_matrix(node, f, "sigma_tilt_deg", 1, 2, Values::kStd).transpose();
  p.rms_mm = c.read_real(node, f, "rms_mm");
  p.points = c.read_int(node, f, "points");
  p.source = c.read_string(node, f, "source");
  validate_laser_plane(c, p);
  p.normal.normalize();
  return p;
}

// world_frame and world_mirror_axis, both optional in a right-handed file.
void parse_world_frame(const Checker& c, const cv::FileNode& root, WorldFrame* frame) {
  if (!root["world_frame"].isNone()) {
    const std::string name = c.read_string(root, "", "world_frame");
    const auto handedness = parse_handedness(name);
    if (!handedness) {
      c.fail("world_frame", "expected right-handed or left-handed, got \"" + name + "\"",
             "write right-handed (or leave the field out) for a frame as calibrated, "
             "left-handed for one calibrated in its mirror, or " +
                 std::string(kRecalibrate));
    }
    frame->handedness = *handedness;
  }
  const bool has_axis = !root["world_mirror_axis"].isNone();
  if (!frame->left_handed()) {
    if (has_axis) {
      c.fail("world_mirror_axis", "present, but the world frame is right-handed and has no mirror",
             "remove world_mirror_axis, or set world_frame: left-handed if the calibration was "
             "made in the mirror, or " +
                 std::string(kRecalibrate));
    }
    return;
  }
  if (!has_axis) {
    c.fail("world_mirror_axis",
           "missing: a left-handed world frame needs the axis its mirror negates",
           "add world_mirror_axis: x, y or z as it was saved, or " + std::string(kRecalibrate));
  }
  const std::string axis = c.read_string(root, "", "world_mirror_axis");
  const auto index = parse_axis_name(axis);
  if (!index) {
    c.fail("world_mirror_axis", "expected x, y or z, got \"" + axis + "\"");
  }
  frame->mirrored_axis = *index;
}

CalibrationData parse_calibration(const std::string& text, const std::string& path) {
  const Checker c(path, kFixField, kAddField);
  const std::string not_yaml_fix =
      "pass the right file, restore " + path + ".bak, or " + std::string(kRecalibrate);
  // FileStorage would also parse XML or JSON; the contract is YAML, with its header.
  const std::string bom = "\xEF\xBB\xBF";
  const std::size_t start = text.compare(0, bom.size(), bom) == 0 ? bom.size() : 0;
  if (const std::string kind = binary_content_kind(text); !kind.empty()) {
    // Not a damaged calibration: restoring a backup would not help.
    c.fail("", "is not a calibration file (it looks like " + kind + ")",
           "pass the calibration file, a YAML file written by `stationctl calibrate`");
  }
  if (text.find_first_not_of(" \t\r\n") == std::string::npos) {
    c.fail("", "not a YAML calibration file: the file is empty",
           "restore " + path + ".bak, or " + std::string(kRecalibrate));
  }
  if (text.compare(start, 5, "%YAML") != 0) {
    c.fail("", "not a YAML calibration file (it does not start with %YAML:1.0)", not_yaml_fix);
  }
  check_int_literals(c, text);
  check_single_document(c, text);
  cv::FileStorage fs;
  try {
    fs.open(text, cv::FileStorage::READ | cv::FileStorage::MEMORY | cv::FileStorage::FORMAT_YAML);
  } catch (const cv::Exception& e) {
    c.fail("", "not valid YAML: " + yaml_parse_error(e), not_yaml_fix);
  } catch (const std::exception& e) {
    // As in open_yaml_text (calib/camera_yaml.cpp): OpenCV 4.6's parser throws std::length_error
    // for a key without a name.
    c.fail("", std::string("not valid YAML: cannot be parsed (") + e.what() + ")", not_yaml_fix);
  }
  if (!fs.isOpened()) c.fail("", "not valid YAML: cannot be parsed", not_yaml_fix);
  const cv::FileNode root = fs.root();
  if (root.isNone()) c.fail("", "the file has no fields", not_yaml_fix);
  c.check_map(root, "", "a map of fields at the top level");

  // The format comes first so that another YAML file is reported as such, not by its fields.
  const cv::FileNode format = root["format"];
  if (format.isNone() || !format.isString() || format.string() != kFormat) {
    c.fail("format",
           "expected \"" + std::string(kFormat) + "\", got " + describe_node(format) +
               ": this is not a stationd calibration file",
           "pass the right file, or " + std::string(kRecalibrate));
  }
  const int version = c.read_int(root, "", "format_version");
  if (version != kFormatVersion) {
    c.fail("format_version",
           "version " + std::to_string(version) + " is not supported, this stationd reads " +
               std::to_string(kFormatVersion),
           "use the stationd that wrote the file, or " + std::string(kRecalibrate));
  }

  CalibrationData d;
  d.software_version = c.read_string(root, "", "software_version");
  d.created = c.read_string(root, "", "created");
  d.target_id = c.read_string(root, "", "target_id");
  parse_world_frame(c, root, &d.world_frame);

  const cv::FileNode names = c.child(root, "", "camera_names");
  if (!names.isSeq())
    c.fail("camera_names", "expected a sequence of names, got " + describe_node(names));
  std::set<std::string> seen;
  for (std::size_t i = 0; i < names.size(); ++i) {
    const cv::FileNode n = names[static_cast<int>(i)];
    if (!n.isString()) c.fail("camera_names", "expected names (strings), got " + describe_node(n));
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
  const cv::FileNode laser_plane = root["laser_plane"];
  if (!laser_plane.isNone()) d.laser_plane = parse_laser_plane(c, laser_plane);
  validate_data(c, d);
  return d;
}

// ---------------------------------------------------------------------------------------------
// Writing.
// The record's map: the camera's YAML form, then how well it was estimated.
void write_record(cv::FileStorage& fs, const CameraRecord& r) {
  const Camera& cam = r.camera;
  fs.startWriteStruct(cam.name, cv::FileNode::MAP);
  write_camera(fs, cam);
  cv::write(fs, "rms_px", r.rms_px);
  cv::write(fs, "n_points", r.n_points);
  fs.startWriteStruct("std", cv::FileNode::MAP);
  cv::write(fs, "fx", r.std.fx);
  cv::write(fs, "fy", r.std.fy);
  cv::write(fs, "skew", r.std.skew);
  cv::write(fs, "cx", r.std.cx);
  cv::write(fs, "cy", r.std.cy);
  write_matrix(fs, "distortion", stored_distortion_row(cam.model, r.std.dist));
  write_matrix(fs, "rotation", r.std.rotation);
  write_matrix(fs, "t", r.std.t);
  fs.endWriteStruct();
  if (r.covariance) write_matrix(fs, "covariance", *r.covariance);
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
  cv::write(fs, "world_frame", std::string(to_string(d.world_frame.handedness)));
  if (d.world_frame.left_handed()) {
    cv::write(fs, "world_mirror_axis", std::string(1, d.world_frame.axis_name()));
  }
  fs.startWriteStruct("camera_names", cv::FileNode::SEQ | cv::FileNode::FLOW);
  for (const auto& r : d.cameras) cv::write(fs, "", r.camera.name);
  fs.endWriteStruct();
  for (const auto& r : d.cameras) write_record(fs, r);
  if (d.rig) {
    fs.startWriteStruct("rig", cv::FileNode::MAP);
    write_matrix(fs, "R", d.rig->R);
    write_matrix(fs, "t", d.rig->t);
    cv::write(fs, "baseline_mm", d.rig->baseline_mm);
    cv::write(fs, "convergence_deg", d.rig->convergence_deg);
    cv::write(fs, "epipolar_rms_px", d.epipolar_rms_px);
    fs.endWriteStruct();
  }
  if (d.laser_plane) {
    const LaserPlane& p = *d.laser_plane;
    fs.startWriteStruct("laser_plane", cv::FileNode::MAP);
    write_matrix(fs, "point", p.point);
    write_matrix(fs, "normal", p.normal);
    cv::write(fs, "sigma_offset_mm", p.sigma_offset_mm);
    write_matrix(fs, "sigma_tilt_deg", p.sigma_tilt_deg.transpose());
    cv::write(fs, "rms_mm", p.rms_mm);
    cv::write(fs, "points", p.points);
    cv::write(fs, "source", p.source);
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
// Reading.

std::string read_whole_file(const std::string& path) {
  std::error_code ec;
  if (!path.empty() && !std::filesystem::exists(path, ec) && !ec) {
    throw CalibError("calibration file '" + path +
                     "' does not exist; check the path, or create it with `stationctl calibrate`");
  }
  return read_file_limited(path, "calibration file", kMaxFileBytes);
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
  if (c.covariance_ok && c.covariance.allFinite()) r.covariance = c.covariance;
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
  validate_data(Checker("cannot save calibration " + path, nothing_written, nothing_written), d);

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
  AtomicWriteOptions options;
  options.keep_backup = true;
  options.what = "calibration";
  write_file_atomically(path, text, options);
}

CalibrationData load_calibration(const std::string& path) {
  return parse_calibration(read_whole_file(path), path);
}

}  // namespace station::calib
