// One camera's YAML form: the typed field readers, the camera's keys, their checks.
#include "calib/camera_yaml.h"

#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <optional>
#include <set>
#include <sstream>
#include <string_view>
#include <utility>
#include <vector>

#include <Eigen/Dense>
#include <opencv2/core.hpp>
#include <opencv2/core/eigen.hpp>

#include "calib/error.h"
#include "calib/input_file.h"

namespace station::calib {

namespace {

constexpr const char* kCameraModel = "pinhole";
// Tolerance of the rotation check; a save writes 17 significant digits, so a rotation computed in
// double precision stays far inside it.
constexpr double kRotationTolerance = 1e-6;

std::string size_text(int rows, int cols) {
  return std::to_string(rows) + "x" + std::to_string(cols);
}

std::string model_terms(DistortionModel model) {
  std::string terms;
  for (const auto& t : distortion_term_names(model)) terms += (terms.empty() ? "" : " ") + t;
  return terms.empty() ? "no coefficients, written as five zeros" : terms;
}

}  // namespace

std::string yaml_number(double v) {
  if (std::isnan(v)) return "nan";  // OpenCV reads .nan as -nan; the sign means nothing
  std::ostringstream s;
  s.precision(10);
  s << v;
  return s.str();
}

// ---------------------------------------------------------------------------------------------
// YamlChecker

YamlChecker::YamlChecker(std::string where, std::string fix, std::string add_fix)
    : prefix_(std::move(where) + ": "), fix_(std::move(fix)), add_fix_(std::move(add_fix)) {}

void YamlChecker::fail(const std::string& field, const std::string& problem) const {
  fail(field, problem, fix_);
}

void YamlChecker::fail(const std::string& field, const std::string& problem,
                       const std::string& fix) const {
  std::string message = prefix_;
  if (!field.empty()) message += field + ": ";
  message += problem;
  if (!fix.empty()) message += "; " + fix;
  throw CalibError(message);
}

void YamlChecker::check_finite(const std::string& field, double v) const {
  if (!std::isfinite(v)) fail(field, "must be a finite number, got " + yaml_number(v));
}

void YamlChecker::check_finite(const std::string& field, const Eigen::MatrixXd& m) const {
  for (int i = 0; i < m.rows(); ++i) {
    for (int j = 0; j < m.cols(); ++j) {
      if (!std::isfinite(m(i, j))) {
        fail(field, "entry (" + std::to_string(i) + ", " + std::to_string(j) +
                        ") must be a finite number, got " + yaml_number(m(i, j)));
      }
    }
  }
}

void YamlChecker::check_rotation(const std::string& field, const Eigen::Matrix3d& R) const {
  check_finite(field, Eigen::MatrixXd(R));
  const double err = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (err > kRotationTolerance) {
    fail(field, "not a rotation: max |R^T R - I| = " + yaml_number(err) + " exceeds " +
                    yaml_number(kRotationTolerance));
  }
  const double det = R.determinant();
  if (det < 0.0) fail(field, "not a rotation: det(R) = " + yaml_number(det) + " (a reflection)");
}

void YamlChecker::check_map(const cv::FileNode& node, const std::string& field,
                            const std::string& expected) const {
  if (!node.isMap()) fail(field, "expected " + expected + ", got " + describe_node(node));
  std::set<std::string> keys;
  for (auto it = node.begin(); it != node.end(); ++it) {
    const std::string key = (*it).name();
    if (!keys.insert(key).second) fail(join_field(field, key), "the key is given twice");
  }
}

cv::FileNode YamlChecker::child(const cv::FileNode& map, const std::string& parent,
                                const std::string& key) const {
  const cv::FileNode n = map[key];
  if (n.isNone()) fail(join_field(parent, key), "missing", add_fix_);
  return n;
}

std::string YamlChecker::read_string(const cv::FileNode& map, const std::string& parent,
                                     const std::string& key) const {
  const cv::FileNode n = child(map, parent, key);
  if (!n.isString()) fail(join_field(parent, key), "expected a string, got " + describe_node(n));
  return n.string();
}

int YamlChecker::to_int(const cv::FileNode& n, const std::string& field) const {
  if (!n.isInt()) fail(field, "expected an integer, got " + describe_node(n));
  return static_cast<int>(n);
}

int YamlChecker::read_int(const cv::FileNode& map, const std::string& parent,
                          const std::string& key) const {
  return to_int(child(map, parent, key), join_field(parent, key));
}

double YamlChecker::to_real(const cv::FileNode& n, const std::string& field, Values values,
                            const std::string& entry) const {
  const std::string where = entry.empty() ? "" : entry + " ";
  if (!n.isInt() && !n.isReal()) {
    fail(field, where + "expected a number, got " + describe_node(n));
  }
  const double v = n.real();
  if (values == Values::kStd) {
    if (std::isinf(v)) {
      fail(field, where +
                      "a standard deviation must be finite, or .nan if it was not "
                      "computed, got " +
                      yaml_number(v));
    }
  } else if (!std::isfinite(v)) {
    fail(field, where + "must be a finite number, got " + yaml_number(v));
  }
  return v;
}

double YamlChecker::read_real(const cv::FileNode& map, const std::string& parent,
                              const std::string& key, Values values) const {
  return to_real(child(map, parent, key), join_field(parent, key), values);
}

Eigen::MatrixXd YamlChecker::read_matrix(const cv::FileNode& map, const std::string& parent,
                                         const std::string& key, int rows, int cols, Values values,
                                         const std::string& size_note) const {
  const std::string field = join_field(parent, key);
  const cv::FileNode node = child(map, parent, key);
  const std::string expected = "a " + size_text(rows, cols) + " matrix" + size_note;
  check_map(node, field, expected + " (!!opencv-matrix with rows, cols, dt and data)");
  const int r = read_int(node, field, "rows");
  const int k = read_int(node, field, "cols");
  const std::string dt = read_string(node, field, "dt");
  if (dt != "d" && dt != "f") {
    fail(field + ".dt", "expected d (double) or f (float), got \"" + dt + "\"");
  }
  if (r != rows || k != cols) fail(field, "expected " + expected + ", got " + size_text(r, k));
  const cv::FileNode data = child(node, field, "data");
  const std::size_t count = static_cast<std::size_t>(rows) * cols;
  if (!data.isSeq() || data.size() != count) {
    fail(field + ".data", "expected a sequence of " + std::to_string(count) + " numbers (" +
                              size_text(rows, cols) + "), got " + describe_node(data));
  }
  Eigen::MatrixXd m(rows, cols);
  for (int i = 0; i < rows; ++i) {
    for (int j = 0; j < cols; ++j) {
      const std::string entry = "entry (" + std::to_string(i) + ", " + std::to_string(j) + "):";
      m(i, j) = to_real(data[i * cols + j], field, values, entry);
    }
  }
  return m;
}

// ---------------------------------------------------------------------------------------------
// Integer literals out of range.

namespace {

// An integer literal's value, if the token is one: [+-] digits, or [+-] 0x hex digits; values
// beyond +-2^62 are clamped, which is still out of range.
std::optional<long long> integer_literal(std::string_view token) {
  if (token.empty()) return std::nullopt;
  bool negative = false;
  if (token.front() == '+' || token.front() == '-') {
    negative = token.front() == '-';
    token.remove_prefix(1);
  }
  int base = 10;
  if (token.size() > 2 && token[0] == '0' && (token[1] == 'x' || token[1] == 'X')) {
    base = 16;
    token.remove_prefix(2);
  }
  if (token.empty()) return std::nullopt;
  constexpr long long kClamp = 1LL << 62;
  long long v = 0;
  for (const char ch : token) {
    int d;
    if (ch >= '0' && ch <= '9') {
      d = ch - '0';
    } else if (base == 16 && ch >= 'a' && ch <= 'f') {
      d = ch - 'a' + 10;
    } else if (base == 16 && ch >= 'A' && ch <= 'F') {
      d = ch - 'A' + 10;
    } else {
      return std::nullopt;
    }
    // Clamped before the step that would pass the clamp, so that v * base never overflows.
    v = v > (kClamp - d) / base ? kClamp : v * base + d;
  }
  return negative ? -v : v;
}

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r'; }

}  // namespace

void check_int_literals(const YamlChecker& checker, const std::string& text) {
  struct Key {
    std::size_t indent;
    std::string name;
  };
  std::vector<Key> stack;  // block-map keys leading to the current line
  int depth = 0;           // flow nesting ([ and {) carried across lines
  std::string flow_key;    // the last key seen inside a flow map
  std::size_t line_start = 0;
  for (int line_number = 1; line_start <= text.size(); ++line_number) {
    std::size_t end = text.find('\n', line_start);
    if (end == std::string::npos) end = text.size();
    const std::string_view line(text.data() + line_start, end - line_start);
    line_start = end + 1;

    std::size_t i = 0;
    while (i < line.size() && line[i] == ' ') ++i;
    bool first_token = depth == 0;
    bool first_key_pushed = false;
    while (i < line.size()) {
      const char c = line[i];
      if (is_space(c) || c == ',') {
        ++i;
        continue;
      }
      if (c == '#') break;  // a comment: '#' at a token's start
      if (c == '[' || c == '{') {
        ++depth;
        ++i;
        first_token = false;
        continue;
      }
      if (c == ']' || c == '}') {
        depth = std::max(0, depth - 1);
        if (depth == 0) flow_key.clear();
        ++i;
        continue;
      }
      if (c == '-' && depth == 0 && (i + 1 == line.size() || line[i + 1] == ' ')) {
        ++i;  // a block sequence's item marker
        continue;
      }
      if (c == '"' || c == '\'') {
        const std::size_t close = line.find(c, i + 1);
        i = close == std::string_view::npos ? line.size() : close + 1;
        first_token = false;
        continue;
      }
      // A plain scalar: up to white space, a flow delimiter, or ": ".
      const std::size_t start = i;
      while (i < line.size() && !is_space(line[i]) && line[i] != ',' && line[i] != '[' &&
             line[i] != ']' && line[i] != '{' && line[i] != '}' &&
             !(line[i] == ':' && (i + 1 == line.size() || is_space(line[i + 1])))) {
        ++i;
      }
      const std::string_view token = line.substr(start, i - start);
      if (i < line.size() && line[i] == ':') {
        ++i;
        if (first_token && !first_key_pushed) {
          while (!stack.empty() && stack.back().indent >= start) stack.pop_back();
          stack.push_back({start, std::string(token)});
          first_key_pushed = true;
        } else if (depth > 0) {
          flow_key = std::string(token);
        }
        first_token = false;
        continue;
      }
      first_token = false;
      const auto value = integer_literal(token);
      if (value &&
          (*value > std::numeric_limits<int>::max() || *value < std::numeric_limits<int>::min())) {
        std::string field;
        for (const auto& k : stack) field = join_field(field, k.name);
        if (depth > 0 && !flow_key.empty()) field = join_field(field, flow_key);
        checker.fail(field, "line " + std::to_string(line_number) + ": the integer " +
                                std::string(token) +
                                " is out of range (an integer here is at most " +
                                std::to_string(std::numeric_limits<int>::max()) + ")");
      }
    }
  }
}

void check_single_document(const YamlChecker& checker, const std::string& text) {
  bool started = false;     // the "---" line has been seen
  bool first_field = true;  // no field line yet
  std::size_t line_start = 0;
  for (int line_number = 1; line_start < text.size(); ++line_number) {
    std::size_t end = text.find('\n', line_start);
    if (end == std::string::npos) end = text.size();
    const std::string_view line(text.data() + line_start, end - line_start);
    line_start = end + 1;
    const bool marker = line.substr(0, 3) == "---";
    const std::string where = "line " + std::to_string(line_number) + ": ";
    const std::size_t first = line.find_first_not_of(" \t\r");
    if (first_field && first != std::string_view::npos && line[first] != '#' &&
        line[first] != '%' && !marker) {
      first_field = false;
      // cv::FileStorage writes the top-level fields at the first column. OpenCV 4.6's parser
      // loops forever on some text after an indented first field (" a: 1" then "--" and "-"
      // lines, or "-" lines; fuzz/fuzz_target_file and fuzz_rig_file found several).
      if (first > 0) {
        checker.fail("", where +
                             "the first field is indented; the top-level fields start at the "
                             "first column, remove the spaces before it");
      }
    }
    if (!marker && line.substr(0, 2) == "--") {
      // " a: 1", "--", "-": OpenCV 4.6's parser loops forever on it (a fuzzer's find).
      checker.fail("", where +
                           "a line that starts with '--' and is not the document marker '---'; "
                           "remove it, or indent it if it is a value");
    }
    if (!marker && line.substr(0, 3) != "...") continue;
    if (started || !marker) {
      checker.fail("", where + "a second YAML document or a document end ('" +
                           std::string(line.substr(0, 3)) +
                           "'); the file holds one document, remove the line and what follows it");
    }
    const std::size_t rest = line.find_first_not_of(" \t\r", 3);
    if (rest != std::string_view::npos && line[rest] != '#') {
      checker.fail("", where +
                           "text after the document marker '---'; put the fields on the lines "
                           "after it, '---' alone on its line");
    }
    started = true;
  }
}

std::string yaml_parse_error(const cv::Exception& e) {
  const std::string& f = e.func;
  const auto close = f.find("): ");
  if (!f.empty() && f[0] == '(' && close != std::string::npos) {
    return "line " + f.substr(1, close - 1) + ": " + f.substr(close + 3);
  }
  return e.err.empty() ? std::string(e.what()) : e.err;
}

void open_yaml_text(const YamlChecker& c, const std::string& text, const std::string& kind,
                    cv::FileStorage& fs) {
  if (const std::string looks = binary_content_kind(text); !looks.empty()) {
    c.fail("", "is not a " + kind + " (it looks like " + looks + ")",
           "give the " + kind + ", a YAML text file");
  }
  if (text.find_first_not_of(" \t\r\n") == std::string::npos) {
    c.fail("", "the " + kind + " is empty");
  }
  const std::string bom = "\xEF\xBB\xBF";
  const std::size_t start = text.compare(0, bom.size(), bom) == 0 ? bom.size() : 0;
  if (text.compare(start, 5, "%YAML") != 0) {
    c.fail("", "not a YAML " + kind + " (it does not start with %YAML:1.0)");
  }
  check_int_literals(c, text);
  check_single_document(c, text);
  try {
    fs.open(text, cv::FileStorage::READ | cv::FileStorage::MEMORY | cv::FileStorage::FORMAT_YAML);
  } catch (const cv::Exception& e) {
    c.fail("", "not valid YAML: " + yaml_parse_error(e));
  } catch (const std::exception& e) {
    // OpenCV 4.6's YAML parser lets some damaged text escape as a standard exception: a key
    // with no name (": [ 1 ]") makes it build a string of length -1 (std::length_error).
    c.fail("", std::string("not valid YAML: cannot be parsed (") + e.what() + ")");
  }
  if (!fs.isOpened()) c.fail("", "not valid YAML: cannot be parsed");
  const cv::FileNode root = fs.root();
  if (root.isNone()) c.fail("", "the " + kind + " has no fields");
  c.check_map(root, "", "a map of fields at the top level");
}

// ---------------------------------------------------------------------------------------------

std::string describe_node(const cv::FileNode& n) {
  if (n.isNone()) return "nothing";
  if (n.isInt()) return "the integer " + std::to_string(static_cast<int>(n));
  if (n.isReal()) return "the real number " + yaml_number(n.real());
  if (n.isString()) return "the string \"" + n.string() + "\"";
  if (n.isSeq()) return "a sequence of " + std::to_string(n.size());
  if (n.isMap()) return "a map";
  return "an unknown node";
}

std::string join_field(const std::string& parent, const std::string& key) {
  return parent.empty() ? key : parent + "." + key;
}

int stored_distortion_count(DistortionModel model) {
  return model == DistortionModel::kNone ? 5 : distortion_size(model);
}

Eigen::MatrixXd stored_distortion_row(DistortionModel model, const DistortionCoeffs& values) {
  Eigen::MatrixXd row = Eigen::MatrixXd::Zero(1, stored_distortion_count(model));
  for (int i = 0; i < distortion_size(model); ++i) row(0, i) = values[i];
  return row;
}

std::string distortion_row_note(DistortionModel model) {
  return " for distortion_model " + std::string(to_string(model)) + " (" + model_terms(model) + ")";
}

void write_matrix(cv::FileStorage& fs, const std::string& key, const Eigen::MatrixXd& m) {
  cv::Mat mat;
  cv::eigen2cv(m, mat);
  cv::write(fs, key, mat);
}

void write_camera(cv::FileStorage& fs, const Camera& cam, const CameraYamlForm& form) {
  fs.startWriteStruct("image_size", cv::FileNode::SEQ | cv::FileNode::FLOW);
  cv::write(fs, "", cam.image_size.width);
  cv::write(fs, "", cam.image_size.height);
  fs.endWriteStruct();
  // cv::write rather than operator<<, which would read a string starting with '[' or '{' as the
  // start of a structure.
  if (form.model_key) cv::write(fs, "model", std::string(kCameraModel));
  cv::write(fs, "distortion_model", std::string(to_string(cam.model)));
  write_matrix(fs, "camera_matrix", cam.intrinsics.matrix());
  write_matrix(fs, "distortion_coefficients", stored_distortion_row(cam.model, cam.dist));
  write_matrix(fs, "R", cam.pose.R);
  write_matrix(fs, "t", cam.pose.t);
}

Camera read_camera(const YamlChecker& c, const cv::FileNode& node, const std::string& name,
                   const CameraYamlForm& form) {
  c.check_map(node, name, "a map of the camera's fields");
  Camera cam;
  cam.name = name;

  const std::string size_field = name + ".image_size";
  const cv::FileNode size = c.child(node, name, "image_size");
  if (!size.isSeq() || size.size() != 2) {
    c.fail(size_field, "expected [ width, height ], got " + describe_node(size));
  }
  cam.image_size = {c.to_int(size[0], size_field), c.to_int(size[1], size_field)};

  if (form.model_key) {
    const std::string model = c.read_string(node, name, "model");
    if (model != kCameraModel) {
      c.fail(name + ".model", "unknown camera model \"" + model +
                                  "\", this stationd knows only \"" + kCameraModel + "\"");
    }
  }
  const std::string dist_name = c.read_string(node, name, "distortion_model");
  const auto dist_model = parse_distortion_model(dist_name);
  if (!dist_model) {
    c.fail(name + ".distortion_model", "unknown distortion model \"" + dist_name +
                                           "\": it is not " + distortion_model_choices());
  }
  cam.model = *dist_model;

  using Values = YamlChecker::Values;
  const Eigen::Matrix3d K = c.read_matrix(node, name, "camera_matrix", 3, 3, Values::kFinite);
  if (K(1, 0) != 0.0 || K(2, 0) != 0.0 || K(2, 1) != 0.0 || K(2, 2) != 1.0) {
    c.fail(name + ".camera_matrix",
           "expected [ fx, skew, cx, 0, fy, cy, 0, 0, 1 ]: zeros below the diagonal and a 1 in "
           "the corner");
  }
  cam.intrinsics = Intrinsics::from_matrix(K);

  const Eigen::MatrixXd dist =
      c.read_matrix(node, name, "distortion_coefficients", 1, stored_distortion_count(cam.model),
                    Values::kFinite, distortion_row_note(cam.model));
  cam.dist.fill(0.0);
  for (int i = 0; i < distortion_size(cam.model); ++i) cam.dist[i] = dist(0, i);
  if (cam.model == DistortionModel::kNone && !dist.isZero(0.0)) {
    c.fail(name + ".distortion_coefficients",
           "distortion_model none has no distortion, expected five zeros");
  }

  cam.pose.R = c.read_matrix(node, name, "R", 3, 3, Values::kFinite);
  cam.pose.t = c.read_matrix(node, name, "t", 3, 1, Values::kFinite);
  return cam;
}

void validate_camera(const YamlChecker& c, const Camera& cam) {
  const std::string& n = cam.name;
  const Intrinsics& k = cam.intrinsics;
  const std::string km = n + ".camera_matrix";
  c.check_finite(km, Eigen::MatrixXd(k.matrix()));
  if (!(k.fx > 0.0)) c.fail(km, "fx must be positive, got " + yaml_number(k.fx));
  if (!(k.fy > 0.0)) c.fail(km, "fy must be positive, got " + yaml_number(k.fy));
  for (int i = 0; i < distortion_size(cam.model); ++i) {
    c.check_finite(n + ".distortion_coefficients", cam.dist[i]);
  }
  c.check_rotation(n + ".R", cam.pose.R);
  c.check_finite(n + ".t", Eigen::MatrixXd(cam.pose.t));
}

}  // namespace station::calib
