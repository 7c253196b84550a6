// `stationctl measure`: stripe, pairing, triangulation and fit on image files (offline form).
#include "daemon/cmd_measure.h"
#include "daemon/cmd_online.h"

#include <cmath>
#include <filesystem>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>

#include "calib/calib_file.h"
#include "calib/error.h"
#include "calib/image_file.h"
#include "daemon/report.h"
#include "measure/error.h"
#include "measure/pipeline.h"

namespace station::daemon {

namespace {

struct MeasureArgs {
  std::string calib;
  std::vector<std::string> images;  // left, right, for each profile
  std::vector<std::string> off;     // left_off, right_off: one pair for all, or one per profile
  std::string model = "circle-axis";
  std::string axis;
  std::string nominal, tolerance;  // mm, as typed; parsed by parse_number
  bool nominal_given = false, tolerance_given = false;
  std::string overlay_dir;
  bool json = false;
  bool one_camera = false;  // a pair one camera does not see, by the other and the laser plane
  std::string socket = default_control_socket();  // online form
  std::string part_id;                            // online form
};

// A frame of `camera`: its size must be the calibration's (checked from the file's header,
// before any pixel is decoded), or at most the documented maximum if the calibration has none.
cv::Mat read_frame(const std::string& path, const std::string& what, const calib::Camera& camera) {
  calib::ImageLimits limits;
  if (!camera.image_size.empty()) {
    limits.expected = cv::Size(camera.image_size.width, camera.image_size.height);
  }
  return calib::read_grey_image(path, what, limits);
}

// "1280 x 1024, 8-bit", for messages about frames that do not match.
std::string describe(const cv::Mat& image) {
  const int bits = image.depth() == CV_16U ? 16 : image.depth() == CV_8U ? 8 : 0;
  return std::to_string(image.cols) + " x " + std::to_string(image.rows) + ", " +
         (bits ? std::to_string(bits) + "-bit" : std::string("not 8- or 16-bit"));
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
  const Eigen::Vector3d a =
      v.size() == 3 ? Eigen::Vector3d(v[0], v[1], v[2]) : Eigen::Vector3d::Zero();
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

}  // namespace

void print_result(const measure::Result& result, std::ostream& out) {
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
    std::snprintf(line, sizeof line, "expanded     +- %.4f mm (k = %g)\n",
                  result.expanded_uncertainty_mm, result.coverage_factor);
    out << line;
    for (const measure::UncertaintyComponent& c : result.uncertainty_budget) {
      std::snprintf(line, sizeof line, "budget       %-13s %.4f mm\n", c.name.c_str(), c.mm);
      out << line;
    }
    if (!result.uncertainty_note.empty()) out << "budget       " << result.uncertainty_note << "\n";
    std::snprintf(line, sizeof line, "profiles     %d\n", result.n_profiles);
    out << line;
    if (result.cameras_used == 1) {
      out << "cameras      1 (degraded: a stripe seen by one camera only, measured through the "
             "laser plane)\n";
    }
    if (std::isfinite(result.nominal_mm)) {
      std::snprintf(line, sizeof line, "tolerance    %.4f +- %.4f mm\n", result.nominal_mm,
                    result.tolerance_mm);
      out << line;
    }
  } else {
    out << "reason       " << result.reason << "\n";
  }
}

namespace {

// left_overlay.png for one pair; left_overlay_1.png, _2, ... for several.
std::string overlay_path(const std::string& dir, const char* side, size_t i, size_t n_pairs) {
  const std::string suffix = n_pairs == 1 ? "" : "_" + std::to_string(i + 1);
  return (std::filesystem::path(dir) / (std::string(side) + "_overlay" + suffix + ".png")).string();
}

// The overlays must not land on an input (an --images file in the --overlay directory).
void check_files(const MeasureArgs& a, size_t n_pairs) {
  std::vector<FileUse> inputs = {{"--calib", a.calib, a.calib}};
  for (const auto& image : a.images) inputs.push_back({"--images", image, image});
  for (const auto& image : a.off) inputs.push_back({"--off", image, image});
  std::vector<FileUse> outputs;
  if (!a.overlay_dir.empty()) {
    for (size_t i = 0; i < n_pairs; ++i) {
      for (const char* side : {"left", "right"}) {
        outputs.push_back(
            {"--overlay", a.overlay_dir, overlay_path(a.overlay_dir, side, i, n_pairs)});
      }
    }
  }
  check_outputs(inputs, outputs);
}

// stationctl's words for a fit model's unmet needs (measure::check_fit_needs).
const measure::FitNeedMessages& fit_need_messages() {
  using measure::FitModelInfo;
  static const measure::FitNeedMessages messages{
      [](const FitModelInfo& m) {
        return "--model " + std::string(m.name) +
               " needs the cylinder's axis direction: give --axis X,Y,Z (world frame of the "
               "calibration), or use --model " +
               measure::fit_model_names(
                   [](const FitModelInfo& o) { return o.axis != measure::AxisUse::kRequired; });
      },
      [](const FitModelInfo& m, int profiles) {
        return "--model " + std::string(m.name) +
               " fits one section: give one --images pair, or use --model " +
               measure::fit_model_names([&](const FitModelInfo& o) { return o.takes(profiles); }) +
               " for " + std::to_string(profiles) + " profiles";
      }};
  return messages;
}

int run_measure(const MeasureArgs& a, std::ostream& out, std::ostream& err) {
  measure::PipelineOptions options;
  const measure::FitModelInfo* model = measure::find_fit_model(a.model);
  if (model == nullptr) {
    throw UsageError("--model: unknown fit model '" + a.model + "'; choose " +
                     measure::fit_model_choices());
  }
  options.model = model->model;
  if (!a.axis.empty()) options.fit.axis_direction = parse_axis(a.axis);
  if (std::string why = measure::check_fit_needs(
          *model, std::nullopt, options.fit.axis_direction.has_value(), fit_need_messages());
      !why.empty()) {
    throw UsageError(why);
  }
  if (a.nominal_given != a.tolerance_given) {
    throw UsageError("give --nominal MM and --tolerance MM together, or neither");
  }
  if (a.nominal_given) {
    options.tolerance.nominal_mm =
        parse_number("--nominal", a.nominal, "millimetres", NumberRange::kPositive, "101.4");
    options.tolerance.tolerance_mm =
        parse_number("--tolerance", a.tolerance, "millimetres", NumberRange::kNonNegative, "0.2");
  }
  try {
    measure::validate(options);
  } catch (const measure::MeasureError& e) {
    throw UsageError(e.what());
  }
  if (a.images.size() % 2 != 0) {
    throw UsageError("--images takes pairs of files, left then right: " +
                     std::to_string(a.images.size()) + " given");
  }
  const size_t n_pairs = a.images.size() / 2;
  if (a.off.size() % 2 != 0 ||
      (a.off.size() != 0 && a.off.size() != 2 && a.off.size() != a.images.size())) {
    throw UsageError(
        "--off takes the left and the right laser-off image, once for all the "
        "--images pairs or once per pair: " +
        std::to_string(a.off.size()) + " files for " + std::to_string(n_pairs) + " pairs");
  }
  if (std::string why =
          measure::check_fit_needs(*model, static_cast<int>(n_pairs),
                                   options.fit.axis_direction.has_value(), fit_need_messages());
      !why.empty()) {
    throw UsageError(why);
  }

  check_files(a, n_pairs);

  const calib::CalibrationData data = calib::load_calibration(a.calib);
  const calib::CameraRecord* left = data.find("left");
  const calib::CameraRecord* right = data.find("right");
  if (!left || !right) {
    throw UsageError(a.calib +
                     ": measuring needs cameras 'left' and 'right'; calibrate the pair "
                     "with stationctl calibrate --images or a stereo --points file");
  }
  // The cameras' frame, as the file keeps it: stereo points off the sheet are dropped.
  options.laser_plane = data.laser_plane;
  if (a.one_camera) {
    if (!data.laser_plane) {
      throw UsageError("--one-camera needs the laser plane, and " + a.calib +
                       " has none: calibrate it with stationctl calibrate --images ... --laser "
                       "(docs/calibration.md, \"The laser plane\"), or leave --one-camera out");
    }
    options.one_camera = true;
  }
  // The calibration's share of the uncertainty, for the cameras whose file records a covariance.
  options.left_covariance = left->covariance;
  options.right_covariance = right->covariance;
  std::vector<measure::StereoFrames> frames(n_pairs);
  for (size_t i = 0; i < n_pairs; ++i) {
    measure::StereoFrames& f = frames[i];
    f.left = read_frame(a.images[2 * i], "left image", left->camera);
    f.right = read_frame(a.images[2 * i + 1], "right image", right->camera);
    if (f.left.size() != f.right.size() || f.left.type() != f.right.type()) {
      throw UsageError("'" + a.images[2 * i] + "' (" + describe(f.left) + ") and '" +
                       a.images[2 * i + 1] + "' (" + describe(f.right) +
                       ") differ in size or pixel type; give a left and a right image of the "
                       "same capture");
    }
    if (a.off.empty()) continue;
    // One laser-off pair per laser-on pair, or the first for all of them.
    const bool own = a.off.size() == a.images.size();
    const size_t k = own ? i : 0;
    if (own || i == 0) {
      f.left_off = read_frame(a.off[2 * k], "left laser-off image", left->camera);
      f.right_off = read_frame(a.off[2 * k + 1], "right laser-off image", right->camera);
    } else {
      f.left_off = frames[0].left_off;
      f.right_off = frames[0].right_off;
    }
    if (f.left_off.size() != f.left.size() || f.right_off.size() != f.right.size() ||
        f.left_off.type() != f.left.type() || f.right_off.type() != f.right.type()) {
      throw UsageError("the laser-off images '" + a.off[2 * k] + "' (" + describe(f.left_off) +
                       ") and '" + a.off[2 * k + 1] + "' (" + describe(f.right_off) +
                       ") must have the size and pixel type of the laser-on images '" +
                       a.images[2 * i] + "' (" + describe(f.left) + ") and '" +
                       a.images[2 * i + 1] + "' (" + describe(f.right) + ")");
    }
  }

  // --axis is in the user's frame; the cameras map the calibration frame, its mirror when the
  // user's frame is left-handed.
  if (options.fit.axis_direction) {
    options.fit.axis_direction = data.world_frame.to_calibration_frame(*options.fit.axis_direction);
  }
  measure::Pipeline pipeline(options);
  const measure::Result result = pipeline.measure_profiles(left->camera, right->camera, frames);

  // The overlays are a side output: if they cannot be written, the result is still printed and
  // the exit status says that only they are missing.
  std::string overlay_error;
  if (!a.overlay_dir.empty()) {
    try {
      for (size_t i = 0; i < n_pairs && static_cast<int>(i) < pipeline.profiles(); ++i) {
        write_png(overlay_path(a.overlay_dir, "left", i, n_pairs),
                  draw_overlay(frames[i].left, pipeline.left_stripes(static_cast<int>(i)),
                               pipeline.fit(), left->camera),
                  "overlay");
        write_png(overlay_path(a.overlay_dir, "right", i, n_pairs),
                  draw_overlay(frames[i].right, pipeline.right_stripes(static_cast<int>(i)),
                               pipeline.fit(), right->camera),
                  "overlay");
      }
    } catch (const calib::CalibError& e) {
      overlay_error = e.what();
    }
  }

  if (a.json) {
    nlohmann::json j = result;
    out << j.dump() << "\n";
  } else {
    print_result(result, out);
  }
  out.flush();
  if (!overlay_error.empty()) {
    err << "stationctl: warning: --overlay '" << a.overlay_dir << "': " << overlay_error
        << "; the result above is complete, only the overlays are missing\n";
  }
  if (!result.valid()) {
    err << "stationctl: no valid measurement: " << result.reason << "\n";
    return kExitInvalidMeasurement;
  }
  return overlay_error.empty() ? kExitOk : kExitSideOutput;
}

}  // namespace

Command add_measure_command(CLI::App& parent) {
  auto args = std::make_shared<MeasureArgs>();
  CLI::App* app = parent.add_subcommand(
      "measure",
      "Measure the diameter of a part from a left and a right laser image, or from several pairs "
      "(profiles of a moving part) fitted together (offline)");
  app->footer(
      "Exit status: 0 a valid result (pass or fail), 3 no valid result (decision invalid, the\n"
      "reason printed), 4 a valid result printed but the --overlay images could not be written,\n"
      "2 bad options or files, 1 unexpected failure or stationd refused.");
  app->add_option("--calib", args->calib, "stereo calibration file (offline form)")
      ->type_name("C.yaml");
  app->add_option("--images", args->images,
                  "left and right laser-on images; more pairs (L2 R2 ...) are profiles of the "
                  "same part, fitted together (circle-axis, cylinder)")
      ->expected(2, CLI::detail::expected_max_vector_size)
      ->type_name("L.png R.png");
  app->add_option("--off", args->off,
                  "left and right laser-off images (background): one pair for all the --images "
                  "pairs, or one per pair")
      ->expected(2, CLI::detail::expected_max_vector_size)
      ->type_name("Loff.png Roff.png");
  app->add_option("--model", args->model, "fit: " + measure::fit_model_choices())
      ->capture_default_str();
  app->add_option("--axis", args->axis,
                  "cylinder axis direction X,Y,Z (circle-axis; cylinder start)")
      ->type_name("X,Y,Z");
  CLI::Option* nominal =
      app->add_option("--nominal", args->nominal, "nominal diameter, mm")->type_name("MM");
  CLI::Option* tolerance =
      app->add_option("--tolerance", args->tolerance, "allowed deviation from nominal, mm")
          ->type_name("MM");
  app->add_option("--overlay", args->overlay_dir,
                  "write each image with the stripe centres and the fitted curve")
      ->type_name("DIR");
  app->add_flag("--json", args->json, "print the result as one JSON object");
  app->add_flag("--one-camera", args->one_camera,
                "measure a pair whose stripe one camera does not see from the other camera and "
                "the calibration's laser plane (degraded; the result says cameras_used 1)");
  app->add_option("--socket", args->socket,
                  "online form (no --calib, no --images): stationd's control socket")
      ->capture_default_str()
      ->type_name("PATH");
  app->add_option("--part", args->part_id, "online form: the part id stored with the result")
      ->type_name("ID");
  CLI::App* app_ref = app;
  return {app, [args, nominal, tolerance, app_ref](std::ostream& out, std::ostream& err) {
            if (args->calib.empty() && args->images.empty()) {
              for (const char* name : {"--off", "--model", "--axis", "--nominal", "--tolerance",
                                       "--overlay", "--one-camera"}) {
                if (app_ref->count(name) > 0) {
                  throw UsageError(std::string(name) +
                                   " belongs to the offline form: give --calib C.yaml and "
                                   "--images L.png R.png with it (without them, measure asks "
                                   "the running stationd, which uses its configuration)");
                }
              }
              return run_online_measure(args->socket, args->part_id, args->json, out, err);
            }
            if (args->calib.empty())
              throw UsageError("--images needs --calib C.yaml, the stereo calibration");
            if (args->images.empty())
              throw UsageError("--calib needs --images L.png R.png, the laser-on images");
            if (!args->part_id.empty())
              throw UsageError("--part goes with the online form (stationd), not with --images");
            args->nominal_given = nominal->count() > 0;
            args->tolerance_given = tolerance->count() > 0;
            return run_measure(*args, out, err);
          }};
}

}  // namespace station::daemon
