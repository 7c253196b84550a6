// Typed, validating readers of cv::FileStorage fields, shared by the project's YAML files.
#pragma once

#include <cmath>
#include <cstdio>
#include <string>

#include <opencv2/core/persistence.hpp>

namespace station::calib {

// Every failure throws Error("<where>: <field>: <what>"), so that a message names the file and
// the field; Error is the module's own exception type (CalibError, sim::SimError, ...).
template <class Error>
struct YamlFields {
  [[noreturn]] static void fail(const std::string& where, const std::string& field,
                                const std::string& what) {
    throw Error(where + ": " + field + ": " + what);
  }

  static void check_finite(const std::string& where, const std::string& field, double v) {
    if (!std::isfinite(v)) fail(where, field, "not a finite number");
  }

  static cv::FileNode require(const cv::FileNode& parent, const std::string& key,
                              const std::string& where, const std::string& field) {
    const cv::FileNode node = parent[key];
    if (node.empty() || node.isNone()) fail(where, field, "missing");
    return node;
  }

  static double read_real(const cv::FileNode& node, const std::string& where,
                          const std::string& field) {
    if (!node.isReal() && !node.isInt()) fail(where, field, "not a number");
    const double v = node.real();
    check_finite(where, field, v);
    return v;
  }

  static int read_int(const cv::FileNode& node, const std::string& where,
                      const std::string& field) {
    if (!node.isInt()) fail(where, field, "not an integer");
    return static_cast<int>(node);
  }

  static std::string read_string(const cv::FileNode& node, const std::string& where,
                                 const std::string& field) {
    if (!node.isString()) fail(where, field, "not a string");
    return node.string();
  }
};

// A number for a message: nine significant digits.
inline std::string format_field_number(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.9g", v);
  return buf;
}

}  // namespace station::calib
