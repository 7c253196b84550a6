// `stationctl triangulate --calib C --points CSV`: loads a stereo calibration and triangulates.
#include "daemon/cmd_triangulate.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <memory>
#include <string>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "calib/calib_file.h"
#include "calib/correspondence_csv.h"
#include "calib/error.h"
#include "calib/triangulate.h"
#include "daemon/report.h"

namespace station::daemon {

namespace {

// Ordered, so that the keys come out in the documented order.
using json = nlohmann::ordered_json;

struct TriangulateArgs {
  std::string calib;
  std::string points;
  std::string method = "optimal";
  bool json = false;
};

std::string camera_names(const calib::CalibrationData& data) {
  std::string names;
  for (const auto& c : data.cameras) names += (names.empty() ? "'" : ", '") + c.camera.name + "'";
  return names.empty() ? "none" : names;
}

int run_triangulate(const TriangulateArgs& a, std::ostream& out, std::ostream& err) {
  std::string method_name = a.method;
  std::transform(method_name.begin(), method_name.end(), method_name.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  const auto method = calib::parse_triangulation_method(method_name);
  if (!method) {
    throw UsageError("--method: unknown method '" + a.method + "'; choose linear or optimal");
  }

  const calib::CalibrationData data = calib::load_calibration(a.calib);
  const calib::CameraRecord* left = data.find("left");
  const calib::CameraRecord* right = data.find("right");
  if (left == nullptr || right == nullptr) {
    throw calib::CalibError(a.calib +
                            ": triangulation needs cameras 'left' and 'right', the file "
                            "has " +
                            camera_names(data) +
                            "; give the calibration of a stereo pair (stationctl calibrate with "
                            "an X,Y,Z,uL,vL,uR,vR CSV)");
  }
  const calib::PixelPairs pairs = calib::read_pixel_pairs_csv(a.points);

  std::vector<calib::Triangulated> results;
  results.reserve(pairs.left.size());
  double sum_sq = 0.0;
  int n_valid = 0;
  for (size_t i = 0; i < pairs.left.size(); ++i) {
    results.push_back(
        calib::triangulate(left->camera, right->camera, pairs.left[i], pairs.right[i], *method));
    // The cameras map the calibration frame; the user's frame may be its mirror.
    results.back().point = data.world_frame.to_user_frame(results.back().point);
    const calib::Triangulated& t = results.back();
    if (t.valid) {
      sum_sq += t.error_left_px * t.error_left_px + t.error_right_px * t.error_right_px;
      ++n_valid;
    }
  }
  // RMS over both images of every valid point.
  const double rms = n_valid > 0 ? std::sqrt(sum_sq / (2.0 * n_valid)) : NAN;

  if (a.json) {
    json points = json::array();
    for (size_t i = 0; i < results.size(); ++i) {
      const calib::Triangulated& t = results[i];
      auto value = [&](double v) { return t.valid ? json_number(v) : json(nullptr); };
      points.push_back({{"index", i},
                        {"line", pairs.line_numbers[i]},
                        {"X", value(t.point.x())},
                        {"Y", value(t.point.y())},
                        {"Z", value(t.point.z())},
                        {"error_left_px", value(t.error_left_px)},
                        {"error_right_px", value(t.error_right_px)},
                        {"valid", t.valid}});
    }
    const json j = {{"method", method_name},
                    {"calib_file", a.calib},
                    {"points_file", a.points},
                    {"world_frame", std::string(calib::to_string(data.world_frame.handedness))},
                    {"n_points", results.size()},
                    {"n_valid", n_valid},
                    {"rms_error_px", json_number(rms)},
                    {"points", points}};
    // Replace, not throw, on bytes that are not UTF-8: a path can hold any.
    out << j.dump(-1, ' ', false, json::error_handler_t::replace) << "\n";
  } else {
    char row[200];
    std::snprintf(row, sizeof row, "%6s %6s %14s %14s %14s %10s %10s\n", "index", "line", "X (mm)",
                  "Y (mm)", "Z (mm)", "errL (px)", "errR (px)");
    out << row;
    for (size_t i = 0; i < results.size(); ++i) {
      const calib::Triangulated& t = results[i];
      if (t.valid) {
        std::snprintf(row, sizeof row, "%6zu %6d %14.6f %14.6f %14.6f %10.4f %10.4f\n", i,
                      pairs.line_numbers[i], t.point.x(), t.point.y(), t.point.z(), t.error_left_px,
                      t.error_right_px);
      } else {
        std::snprintf(row, sizeof row,
                      "%6zu %6d   invalid (undistortion failed, parallel rays or "
                      "behind a camera)\n",
                      i, pairs.line_numbers[i]);
      }
      out << row;
    }
    if (n_valid > 0) {
      std::snprintf(row, sizeof row, "RMS reprojection error %.4f px over %d of %zu points (%s)\n",
                    rms, n_valid, results.size(), method_name.c_str());
      out << row;
    } else {
      out << "no point could be triangulated (" << method_name << ")\n";
    }
    if (data.world_frame.left_handed()) {
      out << "world_frame left-handed: the points are in it (the calibration's mirror, "
          << data.world_frame.axis_name() << " negated, undone)\n";
    }
    if (n_valid < static_cast<int>(results.size())) {
      err << "stationctl: note: " << results.size() - n_valid << " of " << results.size()
          << " points could not be triangulated; check those rows of " << a.points
          << " and that the calibration belongs to these cameras\n";
    }
  }
  out.flush();
  return kExitOk;
}

}  // namespace

Command add_triangulate_command(CLI::App& parent) {
  auto args = std::make_shared<TriangulateArgs>();
  CLI::App* app = parent.add_subcommand(
      "triangulate", "Triangulate 3D points (mm) from left/right pixel pairs with a calibration");
  app->footer(
      "CSV layout (header line optional): uL,vL,uR,vR, distorted pixels of one point per line.\n"
      "Exit status: 0 done, 2 bad options, calibration or data, 1 unexpected failure.");
  app->add_option("--calib", args->calib, "stereo calibration file (cameras left and right)")
      ->required()
      ->type_name("calib.yaml");
  app->add_option("--points", args->points, "pixel-pair CSV file")
      ->required()
      ->type_name("FILE.csv");
  app->add_option("--method", args->method,
                  "linear (the paper's least squares) or optimal (minimum reprojection error)")
      ->capture_default_str()
      ->type_name("METHOD");
  app->add_flag("--json", args->json, "print one JSON object instead of the table");
  return {app, [args](std::ostream& out, std::ostream& err) {
            return run_triangulate(*args, out, err);
          }};
}

}  // namespace station::daemon
