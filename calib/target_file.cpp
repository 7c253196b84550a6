// Target file reading, validation and writing with cv::FileStorage.
#include "calib/target_file.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <set>
#include <system_error>
#include <utility>
#include <vector>

#include <Eigen/Dense>
#include <opencv2/core.hpp>

#include "calib/camera_yaml.h"
#include "calib/error.h"
#include "calib/input_file.h"
#include "calib/yaml_fields.h"

namespace station::calib {

std::string_view to_string(TargetFeature feature) {
  switch (feature) {
    case TargetFeature::kDots:
      return "dots";
    case TargetFeature::kCorners:
      return "corners";
  }
  return "dots";
}

std::optional<TargetFeature> parse_target_feature(std::string_view name) {
  if (name == "dots") return TargetFeature::kDots;
  if (name == "corners") return TargetFeature::kCorners;
  return std::nullopt;
}

namespace {

using Fields = YamlFields<CalibError>;

[[noreturn]] void fail(const std::string& where, const std::string& field,
                       const std::string& what) {
  Fields::fail(where, field, what);
}

std::string format_number(double v) { return format_field_number(v); }

// Typed readers: each names the field it failed on (calib/yaml_fields.h).
constexpr auto check_finite = &Fields::check_finite;
constexpr auto require = &Fields::require;
constexpr auto read_real = &Fields::read_real;
constexpr auto read_int = &Fields::read_int;
constexpr auto read_string = &Fields::read_string;

void check_vector(const std::string& where, const std::string& field, const Eigen::VectorXd& v) {
  for (int i = 0; i < v.size(); ++i) check_finite(where, field, v[i]);
}

void validate_plane(const TargetPlane& p, const std::string& where, const std::string& prefix) {
  if (p.name.empty()) fail(where, prefix + ".name", "empty; give each plane a name");
  check_vector(where, prefix + ".origin", p.origin);
  check_vector(where, prefix + ".axis_u", p.axis_u);
  check_vector(where, prefix + ".axis_v", p.axis_v);
  check_vector(where, prefix + ".first_offset_mm", p.first_offset_mm);
  check_finite(where, prefix + ".pitch_mm", p.pitch_mm);
  const auto check_extent = [&](const char* key, const Eigen::VectorXd& v) {
    for (int i = 0; i < v.size(); ++i) {
      if (std::abs(v[i]) > kMaxTargetCoordinateMm) {
        fail(where, prefix + "." + key,
             "entry " + std::to_string(i) + " is " + format_number(v[i]) +
                 " mm, beyond the limit of +-" + format_number(kMaxTargetCoordinateMm) +
                 " mm; give the coordinates in mm");
      }
    }
  };
  check_extent("origin", p.origin);
  check_extent("first_offset_mm", p.first_offset_mm);
  for (const auto& [name, axis] : {std::pair{"axis_u", p.axis_u}, std::pair{"axis_v", p.axis_v}}) {
    if (std::abs(axis.norm() - 1.0) > kTargetAxisTolerance) {
      fail(where, prefix + "." + name,
           "not a unit vector (norm " + format_number(axis.norm()) +
               "); give a unit vector to within " + format_number(kTargetAxisTolerance));
    }
  }
  const double dot = p.axis_u.dot(p.axis_v);
  if (std::abs(dot) > kTargetAxisTolerance) {
    fail(where, prefix + ".axis_v",
         "not perpendicular to axis_u (dot product " + format_number(dot) +
             "); the plane's axes must be orthonormal");
  }
  const auto check_side = [&](const char* key, int n) {
    if (n < 1 || n > kMaxGridSide) {
      fail(where, prefix + "." + key,
           "must be at least 1 and at most " + std::to_string(kMaxGridSide) +
               " (grid points along one side), got " + std::to_string(n));
    }
  };
  check_side("rows", p.rows);
  check_side("columns", p.columns);
  if (!(p.pitch_mm > 0.0) || p.pitch_mm > kMaxPitchMm) {
    fail(where, prefix + ".pitch_mm",
         "must be positive and at most " + format_number(kMaxPitchMm) + " mm, got " +
             format_number(p.pitch_mm) +
             " mm; give the distance between neighbouring grid points in mm");
  }
}

// Two planes sharing a point (the same plane given twice, under another name) would give one
// target point two ids; the points are compared on a grid of kCoincidentPointMm.
void check_distinct_points(const Target& target, const std::string& where) {
  struct Entry {
    std::array<long long, 3> key;
    int plane, row, column;
  };
  std::vector<Entry> entries;
  entries.reserve(static_cast<std::size_t>(target.point_count()));
  for (int k = 0; k < static_cast<int>(target.planes.size()); ++k) {
    const TargetPlane& pl = target.planes[k];
    for (int r = 0; r < pl.rows; ++r) {
      for (int c = 0; c < pl.columns; ++c) {
        const Eigen::Vector3d p = grid_point(pl, r, c) / kCoincidentPointMm;
        entries.push_back(
            {{std::llround(p.x()), std::llround(p.y()), std::llround(p.z())}, k, r, c});
      }
    }
  }
  std::sort(entries.begin(), entries.end(),
            [](const Entry& a, const Entry& b) { return a.key < b.key; });
  for (std::size_t i = 1; i < entries.size(); ++i) {
    if (entries[i].key != entries[i - 1].key) continue;
    const Entry& a = entries[i - 1].plane < entries[i].plane ? entries[i - 1] : entries[i];
    const Entry& b = entries[i - 1].plane < entries[i].plane ? entries[i] : entries[i - 1];
    const Eigen::Vector3d p = grid_point(target.planes[b.plane], b.row, b.column);
    const auto point = [&](const Entry& e) {
      return "planes[" + std::to_string(e.plane) + "] (" + target.planes[e.plane].name +
             ") point (row " + std::to_string(e.row) + ", column " + std::to_string(e.column) + ")";
    };
    fail(where, "planes[" + std::to_string(b.plane) + "]",
         point(b) + " at [" + format_number(p.x()) + ", " + format_number(p.y()) + ", " +
             format_number(p.z()) + "] mm coincides with " + point(a) +
             "; each target point may appear once: is a plane given twice?");
  }
}

Eigen::VectorXd read_vector(const cv::FileNode& node, int size, const std::string& where,
                            const std::string& field) {
  if (!node.isSeq() || static_cast<int>(node.size()) != size) {
    fail(where, field, "must be a sequence of " + std::to_string(size) + " numbers");
  }
  Eigen::VectorXd v(size);
  for (int i = 0; i < size; ++i) {
    v[i] = read_real(node[i], where, field + "[" + std::to_string(i) + "]");
  }
  return v;
}

}  // namespace

void validate_target(const Target& target, const std::string& where) {
  if (target.id.empty()) fail(where, "id", "empty; give the target an id");
  if (target.planes.empty()) fail(where, "planes", "no plane; a target needs at least one");
  std::set<std::string> names;
  double min_pitch = INFINITY;
  for (size_t i = 0; i < target.planes.size(); ++i) {
    const std::string prefix = "planes[" + std::to_string(i) + "]";
    validate_plane(target.planes[i], where, prefix);
    if (!names.insert(target.planes[i].name).second) {
      fail(where, prefix + ".name", "'" + target.planes[i].name + "' is used twice");
    }
    min_pitch = std::min(min_pitch, target.planes[i].pitch_mm);
  }
  const std::int64_t points = [&] {
    std::int64_t n = 0;
    for (const auto& p : target.planes) n += std::int64_t{p.rows} * p.columns;
    return n;
  }();
  if (points > kMaxTargetPoints) {
    fail(where, "planes",
         std::to_string(points) + " grid points in all, more than the limit of " +
             std::to_string(kMaxTargetPoints));
  }
  check_distinct_points(target, where);
  if (target.feature == TargetFeature::kDots) {
    check_finite(where, "dot_diameter_mm", target.dot_diameter_mm);
    if (!(target.dot_diameter_mm > 0.0) || !(target.dot_diameter_mm < min_pitch)) {
      fail(where, "dot_diameter_mm",
           "must be positive and smaller than the pitch (" + format_number(min_pitch) + " mm)");
    }
  }
}

void save_target(const std::string& path, const Target& target) {
  validate_target(target, path);
  std::error_code ec;
  const std::filesystem::path parent = std::filesystem::path(path).parent_path();
  if (!parent.empty() && !std::filesystem::is_directory(parent, ec)) {
    throw CalibError(path + ": the directory does not exist; create it first");
  }
  cv::FileStorage fs;
  try {
    if (!fs.open(path, cv::FileStorage::WRITE | cv::FileStorage::FORMAT_YAML)) {
      throw CalibError(path + ": cannot open for writing; check the directory and permissions");
    }
    // cv::write rather than operator<< for the strings, which would read one starting with '[',
    // '{', ']' or '}' as the start or end of a structure (calib/calib_file.cpp does the same).
    cv::write(fs, "id", target.id);
    cv::write(fs, "feature", std::string(to_string(target.feature)));
    if (target.feature == TargetFeature::kDots) fs << "dot_diameter_mm" << target.dot_diameter_mm;
    fs << "planes"
       << "[";
    for (const auto& p : target.planes) {
      fs << "{";
      cv::write(fs, "name", p.name);
      fs << "origin"
         << "[:" << p.origin.x() << p.origin.y() << p.origin.z() << "]";
      fs << "axis_u"
         << "[:" << p.axis_u.x() << p.axis_u.y() << p.axis_u.z() << "]";
      fs << "axis_v"
         << "[:" << p.axis_v.x() << p.axis_v.y() << p.axis_v.z() << "]";
      fs << "rows" << p.rows << "columns" << p.columns << "pitch_mm" << p.pitch_mm;
      fs << "first_offset_mm"
         << "[:" << p.first_offset_mm.x() << p.first_offset_mm.y() << "]";
      fs << "}";
    }
    fs << "]";
    fs.release();
  } catch (const cv::Exception& e) {
    throw CalibError(path + ": cannot write the target file: " + e.msg);
  }
}

Target load_target(const std::string& path) {
  const std::string text = read_file_limited(path, "target file", kMaxTargetFileBytes);
  const YamlChecker checker(path, "fix the target file", "add the field to the target file");
  cv::FileStorage fs;
  open_yaml_text(checker, text, "target file", fs);
  const cv::FileNode root = fs.root();
  Target t;
  t.id = read_string(require(root, "id", path, "id"), path, "id");
  const std::string feature =
      read_string(require(root, "feature", path, "feature"), path, "feature");
  const auto parsed = parse_target_feature(feature);
  if (!parsed) fail(path, "feature", "'" + feature + "' is not dots or corners");
  t.feature = *parsed;
  if (t.feature == TargetFeature::kDots) {
    t.dot_diameter_mm = read_real(require(root, "dot_diameter_mm", path, "dot_diameter_mm"), path,
                                  "dot_diameter_mm");
  }
  const cv::FileNode planes = require(root, "planes", path, "planes");
  if (!planes.isSeq()) fail(path, "planes", "must be a sequence of plane maps");
  for (int i = 0; i < static_cast<int>(planes.size()); ++i) {
    const std::string prefix = "planes[" + std::to_string(i) + "]";
    const cv::FileNode n = planes[i];
    if (!n.isMap()) fail(path, prefix, "must be a map");
    checker.check_map(n, prefix, "a map");
    auto field = [&](const char* key) { return require(n, key, path, prefix + "." + key); };
    auto name = [&](const char* key) { return prefix + "." + key; };
    TargetPlane p;
    p.name = read_string(field("name"), path, name("name"));
    p.origin = read_vector(field("origin"), 3, path, name("origin"));
    p.axis_u = read_vector(field("axis_u"), 3, path, name("axis_u"));
    p.axis_v = read_vector(field("axis_v"), 3, path, name("axis_v"));
    p.rows = read_int(field("rows"), path, name("rows"));
    p.columns = read_int(field("columns"), path, name("columns"));
    p.pitch_mm = read_real(field("pitch_mm"), path, name("pitch_mm"));
    p.first_offset_mm = read_vector(field("first_offset_mm"), 2, path, name("first_offset_mm"));
    t.planes.push_back(p);
  }
  validate_target(t, path);
  return t;
}

}  // namespace station::calib
