// `stationctl measure`: stripe, pairing, triangulation and fit on image files (offline form).
#include "daemon/cmd_measure.h"

#include <cmath>
#include <filesystem>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "calib/calib_file.h"
#include "calib/error.h"
#include "measure/error.h"
#include "measure/pipeline.h"

namespace station::daemon {

namespace {

struct MeasureArgs {
  std::string calib;
  std::vector<std::string> images;  // left, right
  std::vector<std::string> off;     // left_off, right_off
  std::string model = "circle-axis";
  std::string axis;
  double nominal_mm = NAN;
  double tolerance_mm = NAN;
  bool nominal_given = false, tolerance_given = false;
  std::string overlay_dir;
  bool json = false;
};

cv::Mat read_image(const std::string& path, const char* what) {
  if (!std::filesystem::exists(path)) {
    throw UsageError(std::string(what) + " '" + path + "' does not exist; check the path");
  }
  cv::Mat m = cv::imread(path, cv::IMREAD_UNCHANGED);
  if (m.empty()) {
    throw UsageError(std::string(what) + " '" + path +
                     "' is not an image OpenCV can read; give a PNG (8- or 16-bit grey)");
  }
  if (m.channels() == 3) cv::cvtColor(m, m, cv::COLOR_BGR2GRAY);
  if (m.channels() == 4) cv::cvtColor(m, m, cv::COLOR_BGRA2GRAY);
  return m;
}

// "0,1,0" -> unit vector.
Eigen::Vector3d parse_axis(const std::string& text) {
  std::stringstream ss(text);
  std::string part;
  std::vector<double> v;
  while (std::getline(ss, part, ',')) {
    try {
      size_t used = 0;
      v.push_back(std::stod(part, &used));
      if (used != part.size() && part.find_first_not_of(' ', used) != std::string::npos) {
        throw std::invalid_argument(part);
      }
    } catch (const std::exception&) {
      throw UsageError("--axis '" + text + "': '" + part + "' is not a number; give X,Y,Z");
    }
  }
  const Eigen::Vector3d a = v.size() == 3 ? Eigen::Vector3d(v[0], v[1], v[2])
                                          : Eigen::Vector3d::Zero();
  if (v.size() != 3 || !a.allFinite() || a.norm() < 1e-12) {
    throw UsageError("--axis '" + text +
                     "' is not a direction; give three numbers X,Y,Z (world frame), e.g. 0,1,0");
  }
  return a.normalized();
}

// The image with the stripe centres found (green) and the fitted section reprojected (red).
cv::Mat draw_overlay(const cv::Mat& image, const measure::Polylines& stripes,
                     const measure::FitResult& fit, const calib::Camera& cam) {
  cv::Mat gray8;
  if (image.depth() == CV_16U) {
    image.convertTo(gray8, CV_8U, 1.0 / 257.0);
  } else {
    image.convertTo(gray8, CV_8U);
  }
  cv::Mat bgr;
  cv::cvtColor(gray8, bgr, cv::COLOR_GRAY2BGR);
  constexpr int kShift = 4;  // sub-pixel drawing
  for (int i = 0; i < stripes.size(); ++i) {
    for (const auto& p : stripes[i]) {
      cv::circle(bgr, cv::Point(cvRound(p.x * (1 << kShift)), cvRound(p.y * (1 << kShift))),
                 1 << kShift, cv::Scalar(0, 255, 0), 1, cv::LINE_AA, kShift);
    }
  }
  if (fit.valid && fit.section) {
    std::vector<cv::Point> curve;
    for (int k = 0; k <= 720; ++k) {
      const auto px = cam.project(fit.section->point(k * M_PI / 360.0));
      if (!px) continue;
      curve.emplace_back(cvRound(px->x() * (1 << kShift)), cvRound(px->y() * (1 << kShift)));
    }
    if (curve.size() > 1) {
      cv::polylines(bgr, curve, false, cv::Scalar(0, 0, 255), 1, cv::LINE_AA, kShift);
    }
  }
  return bgr;
}

void save_png(const std::string& path, const cv::Mat& image) {
  if (!cv::imwrite(path, image)) {
    throw UsageError("cannot write overlay '" + path + "'; check that the directory is writable");
  }
}

int run_measure(const MeasureArgs& a, std::ostream& out, std::ostream& err) {
  measure::PipelineOptions options;
  const auto model = measure::parse_fit_model(a.model);
  if (!model) {
    throw UsageError("--model: unknown fit model '" + a.model +
                     "'; choose ellipse, circle-axis or cylinder");
  }
  options.model = *model;
  if (!a.axis.empty()) options.fit.axis_direction = parse_axis(a.axis);
  if (options.model == measure::FitModel::kCircleAxis && !options.fit.axis_direction) {
    throw UsageError(
        "--model circle-axis needs the cylinder's axis direction: give --axis X,Y,Z (world "
        "frame of the calibration), or use --model ellipse or cylinder");
  }
  if (a.nominal_given != a.tolerance_given) {
    throw UsageError("give --nominal MM and --tolerance MM together, or neither");
  }
  if (a.nominal_given) {
    options.tolerance.nominal_mm = a.nominal_mm;
    options.tolerance.tolerance_mm = a.tolerance_mm;
  }
  try {
    measure::validate(options);
  } catch (const measure::MeasureError& e) {
    throw UsageError(e.what());
  }
  if (a.off.size() != 0 && a.off.size() != 2) {
    throw UsageError("--off takes two files, the left and the right laser-off image");
  }

  const calib::CalibrationData data = calib::load_calibration(a.calib);
  const calib::CameraRecord* left = data.find("left");
  const calib::CameraRecord* right = data.find("right");
  if (!left || !right) {
    throw UsageError(a.calib + ": measuring needs cameras 'left' and 'right'; calibrate the pair "
                     "with stationctl calibrate --images or a stereo --points file");
  }
  const cv::Mat li = read_image(a.images[0], "left image");
  const cv::Mat ri = read_image(a.images[1], "right image");
  cv::Mat lo, ro;
  if (a.off.size() == 2) {
    lo = read_image(a.off[0], "left laser-off image");
    ro = read_image(a.off[1], "right laser-off image");
    if (lo.size() != li.size() || ro.size() != ri.size()) {
      throw UsageError("the laser-off images must have the size of the laser-on images");
    }
  }

  measure::Pipeline pipeline(options);
  const measure::Result result = pipeline.measure_pair(left->camera, right->camera, li, ri, lo, ro);

  if (!a.overlay_dir.empty()) {
    std::filesystem::create_directories(a.overlay_dir);
    save_png(a.overlay_dir + "/left_overlay.png",
             draw_overlay(li, pipeline.left_stripes(), pipeline.fit(), left->camera));
    save_png(a.overlay_dir + "/right_overlay.png",
             draw_overlay(ri, pipeline.right_stripes(), pipeline.fit(), right->camera));
  }

  if (a.json) {
    nlohmann::json j = result;
    out << j.dump() << "\n";
  } else {
    out << "decision     " << measure::to_string(result.decision) << "\n";
    if (result.valid()) {
      char line[256];
      std::snprintf(line, sizeof line, "diameter     %.4f mm +- %.4f mm (1 sigma, %s fit)\n",
                    result.diameter_mm, result.uncertainty_mm, result.model.c_str());
      out << line;
      std::snprintf(line, sizeof line,
                    "section      major axis %.4f mm, %d points, RMS residual %.4f mm, lit arc "
                    "%.1f deg\n",
                    result.major_axis_mm, result.n_points, result.rms_fit_mm, result.arc_deg);
      out << line;
      if (std::isfinite(result.nominal_mm)) {
        std::snprintf(line, sizeof line, "tolerance    %.4f +- %.4f mm\n", result.nominal_mm,
                      result.tolerance_mm);
        out << line;
      }
    } else {
      out << "reason       " << result.reason << "\n";
    }
  }
  out.flush();
  if (!result.valid()) {
    err << "stationctl: no valid measurement: " << result.reason << "\n";
    return kExitInvalidMeasurement;
  }
  return kExitOk;
}

}  // namespace

Command add_measure_command(CLI::App& parent) {
  auto args = std::make_shared<MeasureArgs>();
  CLI::App* app = parent.add_subcommand(
      "measure", "Measure the diameter of a part from a left and a right laser image (offline)");
  app->footer(
      "Exit status: 0 a valid result (pass or fail), 3 no valid result (decision invalid, the\n"
      "reason printed), 2 bad options or files, 1 unexpected failure.");
  app->add_option("--calib", args->calib, "stereo calibration file")
      ->required()
      ->type_name("C.yaml");
  app->add_option("--images", args->images, "left and right laser-on images")
      ->required()
      ->expected(2)
      ->type_name("L.png R.png");
  app->add_option("--off", args->off, "left and right laser-off images (background)")
      ->expected(2)
      ->type_name("Loff.png Roff.png");
  app->add_option("--model", args->model, "fit: ellipse (the paper's), circle-axis, cylinder")
      ->capture_default_str();
  app->add_option("--axis", args->axis, "cylinder axis direction X,Y,Z (circle-axis; cylinder start)")
      ->type_name("X,Y,Z");
  CLI::Option* nominal = app->add_option("--nominal", args->nominal_mm, "nominal diameter, mm");
  CLI::Option* tolerance =
      app->add_option("--tolerance", args->tolerance_mm, "allowed deviation from nominal, mm");
  app->add_option("--overlay", args->overlay_dir,
                  "write each image with the stripe centres and the fitted curve")
      ->type_name("DIR");
  app->add_flag("--json", args->json, "print the result as one JSON object");
  return {app, [args, nominal, tolerance](std::ostream& out, std::ostream& err) {
            args->nominal_given = nominal->count() > 0;
            args->tolerance_given = tolerance->count() > 0;
            return run_measure(*args, out, err);
          }};
}

}  // namespace station::daemon
