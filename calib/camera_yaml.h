// One camera's YAML form (cv::FileStorage), shared by the calibration file and the sim rig file.
//
// The keys, in the order they are written into the camera's map:
//   image_size: [ 1280, 1024 ]      width, height (ints)
//   model: pinhole                  only where CameraYamlForm::model_key is set
//   distortion_model: paper         paper | brown | none
//   camera_matrix: !!opencv-matrix  3x3 d: fx skew cx / 0 fy cy / 0 0 1
//   distortion_coefficients: !!opencv-matrix   1xN d: brown N=5 (k1 k2 p1 p2 k3, OpenCV order,
//                                   usable as-is by cv::projectPoints); paper N=2 (k1 k2);
//                                   none N=5 zeros, so that OpenCV users can pass it
//   R: !!opencv-matrix              3x3 d, world to camera (Xc = R Xw + t)
//   t: !!opencv-matrix              3x1 d, mm
// A matrix is read with dt d or f; an integer is accepted where a real is expected.
#pragma once

#include <string>

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <opencv2/core/persistence.hpp>

#include "calib/camera.h"

namespace station::calib {

// Typed readers and value checks of a YAML file's fields, whose failures throw CalibError
// "<where>: <field>: <problem>; <fix>". `fix` ends messages about a bad field, `add_fix` those
// about a missing one. Also checks data before it is saved (with a "cannot save" prefix).
class YamlChecker {
 public:
  YamlChecker(std::string where, std::string fix, std::string add_fix);

  [[noreturn]] void fail(const std::string& field, const std::string& problem) const;
  [[noreturn]] void fail(const std::string& field, const std::string& problem,
                         const std::string& fix) const;

  void check_finite(const std::string& field, double v) const;
  void check_finite(const std::string& field, const Eigen::MatrixXd& m) const;
  // |R^T R - I| <= 1e-6 (a save writes 17 significant digits, far inside it) and det(R) > 0.
  void check_rotation(const std::string& field, const Eigen::Matrix3d& R) const;

  enum class Values {
    kFinite,  // every number finite
    kStd,     // a standard deviation: finite or NaN (not computed); the sign is checked later
  };

  // A map, with each key given once (FileStorage keeps both copies of a repeated key).
  void check_map(const cv::FileNode& node, const std::string& field,
                 const std::string& expected) const;
  // map[key]; `parent` is the map's field path ("" at the top level).
  cv::FileNode child(const cv::FileNode& map, const std::string& parent,
                     const std::string& key) const;
  std::string read_string(const cv::FileNode& map, const std::string& parent,
                          const std::string& key) const;
  int to_int(const cv::FileNode& node, const std::string& field) const;
  int read_int(const cv::FileNode& map, const std::string& parent, const std::string& key) const;
  double to_real(const cv::FileNode& node, const std::string& field, Values values,
                 const std::string& entry = {}) const;
  double read_real(const cv::FileNode& map, const std::string& parent, const std::string& key,
                   Values values = Values::kFinite) const;
  // An !!opencv-matrix map (rows, cols, dt, data in row-major order) of exactly rows x cols;
  // `size_note` follows the expected size in messages.
  Eigen::MatrixXd read_matrix(const cv::FileNode& map, const std::string& parent,
                              const std::string& key, int rows, int cols, Values values,
                              const std::string& size_note = {}) const;

 private:
  std::string prefix_;
  std::string fix_;
  std::string add_fix_;
};

// cv::FileStorage wraps an integer literal beyond the range of an int as it parses (99999999999
// reads as 1215752191), so the text is scanned before it is parsed: an integer literal (decimal or
// 0x hex) outside [INT_MIN, INT_MAX] fails through `checker`, its field named by the keys leading
// to it and its line ("left.image_size: line 8: the integer 99999999999 is out of range ...").
void check_int_literals(const YamlChecker& checker, const std::string& text);

// The project's YAML files hold one document, as cv::FileStorage writes it: directives, "---"
// alone on its line, the fields. OpenCV 4.6's parser loops forever on some text after a document
// ("--- a: 1" or "..." followed by "--" and "-" lines, or " a: 1" then "--" and "-"), so the text
// is checked before it is parsed: an indented first field, a "---" line with anything after the
// marker, a later "---" or "..." line, or a line that starts with "--" and is not the marker fails
// through `checker` with its line.
void check_single_document(const YamlChecker& checker, const std::string& text);

// "line 12: Missing ':'" from a cv::FileStorage parse error, whose line OpenCV 4 puts into the
// function-name slot of the exception.
std::string yaml_parse_error(const cv::Exception& e);

// Opens YAML `text` (a whole file) with cv::FileStorage after the checks every YAML file of the
// project gets, each failing through `checker` (whose fix ends the message): not a binary file
// (an image given by mistake), not empty, the %YAML header that cv::FileStorage needs, integer
// literals in range (check_int_literals), one document (check_single_document), parseable YAML (the
// parser's line kept), a map at the top level with each key once. `kind` names the file in messages
// ("target file").
void open_yaml_text(const YamlChecker& checker, const std::string& text, const std::string& kind,
                    cv::FileStorage& fs);

// How a node looks, for messages: "the string \"x\"", "a map", "nothing", ...
// A number as messages about these files show it: 10 significant digits, NaN as "nan" (OpenCV
// reads .nan as -nan; the sign means nothing).
std::string yaml_number(double v);
std::string describe_node(const cv::FileNode& node);
// "parent.key", or "key" at the top level.
std::string join_field(const std::string& parent, const std::string& key);

// Number of coefficients a file stores for a model: `none` stores five zeros, so that OpenCV users
// can pass the row to cv::projectPoints like a brown one.
int stored_distortion_count(DistortionModel model);
// The model's coefficients as the 1 x stored_distortion_count row, zero-padded.
Eigen::MatrixXd stored_distortion_row(DistortionModel model, const DistortionCoeffs& values);
// " for distortion_model brown (k1 k2 p1 p2 k3)": what a distortion row holds, for messages.
std::string distortion_row_note(DistortionModel model);

// What differs between the files that hold cameras.
struct CameraYamlForm {
  // Write and require `model: pinhole` (the calibration file has it, the sim rig file has not).
  bool model_key = true;
};

// cv::write of an Eigen matrix as an !!opencv-matrix of doubles.
void write_matrix(cv::FileStorage& fs, const std::string& key, const Eigen::MatrixXd& m);

// Writes the camera's keys into the map that the caller has opened (the caller adds its own keys
// after them and closes the map).
void write_camera(cv::FileStorage& fs, const Camera& camera, const CameraYamlForm& form = {});

// Reads the camera map `node`, whose field path is `name` (also the camera's name): types, sizes,
// finite numbers, known models, the coefficient count, zeros for `none`, an upper-triangular
// camera matrix. The values themselves are checked by validate_camera.
Camera read_camera(const YamlChecker& checker, const cv::FileNode& node, const std::string& name,
                   const CameraYamlForm& form = {});

// The checks of a camera's values, for a camera read or about to be written: finite intrinsics,
// fx and fy > 0, finite coefficients, R a rotation (check_rotation), finite t.
// Fields are named "<name>.camera_matrix" etc. The image size is the caller's to check.
void validate_camera(const YamlChecker& checker, const Camera& camera);

}  // namespace station::calib
