// `stationctl calibrate --points CSV`: reads correspondences, calibrates, reports, saves.
#include "daemon/cmd_calibrate.h"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "calib/calib_file.h"
#include "calib/correspondence_csv.h"
#include "calib/cross_validation.h"
#include "calib/distortion.h"
#include "calib/error.h"
#include "calib/image_file.h"
#include "calib/laser_plane.h"
#include "calib/model_selection.h"
#include "calib/refine.h"
#include "calib/stereo.h"
#include "calib/target_detect.h"
#include "calib/target_file.h"
#include "daemon/cmd_online.h"
#include "daemon/report.h"
#include "measure/error.h"
#include "measure/fit.h"
#include "measure/pairing.h"
#include "measure/pipeline.h"
#include "measure/stripe_extractor.h"
#include "measure/stripe_methods.h"
#include "measure/triangulate_pairs.h"

namespace station::daemon {

namespace {

struct CalibrateArgs {
  std::string points;
  std::vector<std::string> images;  // left, right
  std::string target;
  std::string report_dir;
  std::string model = "brown";  // or "auto": chosen by leave-one-out error
  std::string terms;
  bool terms_given = false;
  bool fix_skew = false;
  bool equal_focal = false;
  std::string loss = "none";
  std::string loss_scale = "1";  // pixels; parsed by parse_number
  std::string image_size;
  std::string target_id;
  std::string out;
  bool json = false;
  bool loo = false;
  std::vector<std::string> laser;      // --laser: left, right with the laser on
  std::vector<std::string> laser_off;  // --laser-off: left, right of the same view, laser off
  std::string laser_cylinder;          // --laser-cylinder MM: the laser images show this part
  std::string socket = default_control_socket();  // online form
  bool dry_run = false;                           // online form
  bool force = false;                             // online form
};

std::string lowercase(std::string_view s) {
  std::string r(s);
  std::transform(r.begin(), r.end(), r.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return r;
}

std::string trim(std::string_view s) {
  const size_t first = s.find_first_not_of(" \t");
  if (first == std::string_view::npos) return {};
  return std::string(s.substr(first, s.find_last_not_of(" \t") - first + 1));
}

// "k1,k2" -> {"k1", "k2"}; "" and "none" mean no terms. Which names exist is
// calib::validate_options's business.
std::vector<std::string> parse_terms(const std::string& text) {
  const std::string all = lowercase(trim(text));
  if (all.empty() || all == "none") return {};
  std::vector<std::string> terms;
  size_t start = 0;
  while (true) {
    const size_t comma = all.find(',', start);
    const std::string term = trim(std::string_view(all).substr(
        start, comma == std::string::npos ? std::string::npos : comma - start));
    if (term.empty()) {
      throw UsageError("--terms '" + text +
                       "' has an empty term; give names separated by commas, e.g. --terms k1,k2");
    }
    terms.push_back(term);
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return terms;
}

// "1280x1024" -> {1280, 1024}. Every character must belong to one of the two numbers.
calib::ImageSize parse_image_size(const std::string& text) {
  const std::string bad = "--image-size '" + text +
                          "' is not WxH; give the image width and height in pixels, e.g. "
                          "--image-size 1280x1024";
  const size_t x = text.find_first_of("xX");
  if (x == std::string::npos) throw UsageError(bad);
  // A generous bound that still catches a typo such as an extra digit.
  constexpr int kMaxSide = 65536;
  const std::string range = "--image-size '" + text + "': width and height must be between 1 and " +
                            std::to_string(kMaxSide) + " pixels";
  auto parse_int = [&](std::string_view s) {
    int v = 0;
    const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
    if (s.empty() || ptr != s.data() + s.size()) throw UsageError(bad);
    if (ec == std::errc::result_out_of_range) throw UsageError(range);  // never wrapped
    if (ec != std::errc()) throw UsageError(bad);
    return v;
  };
  const std::string_view all = text;
  const int w = parse_int(all.substr(0, x));
  const int h = parse_int(all.substr(x + 1));
  if (w <= 0 || h <= 0 || w > kMaxSide || h > kMaxSide) throw UsageError(range);
  return {w, h};
}

// Calibration errors name points by index; add the CSV line so that the row can be found.
std::string with_lines(const std::string& message, const std::vector<int>& lines) {
  const std::string_view text = message;
  auto ends_with = [&](size_t end, std::string_view word) {
    return end >= word.size() && text.substr(end - word.size(), word.size()) == word;
  };
  auto is_digit = [&](size_t i) { return std::isdigit(static_cast<unsigned char>(text[i])); };
  auto is_word = [&](size_t i) { return std::isalnum(static_cast<unsigned char>(text[i])); };
  std::string result;
  bool pair_open = false;  // after "points N": " and M" names a point too
  size_t i = 0;
  while (i < text.size()) {
    if (!is_digit(i) || (i > 0 && is_word(i - 1))) {
      result += text[i++];
      continue;
    }
    size_t j = i;
    while (j < text.size() && is_digit(j)) ++j;
    const bool whole = j == text.size() ||
                       !(is_word(j) || (text[j] == '.' && j + 1 < text.size() && is_digit(j + 1)));
    const bool plural = ends_with(i, "points ");
    const bool names_point =
        ends_with(i, "point ") || plural || (pair_open && ends_with(i, " and "));
    result.append(text.substr(i, j - i));
    // Nine digits at most, so that the index fits an int.
    if (whole && names_point && j - i <= 9) {
      const int index = std::stoi(std::string(text.substr(i, j - i)));
      if (index < static_cast<int>(lines.size())) {
        result += " (line " + std::to_string(lines[index]) + ")";
      }
    }
    pair_open = whole && plural;
    i = j;
  }
  return result;
}

// --model auto: the model and its terms are chosen among calib::model_candidates().
bool auto_model(const CalibrateArgs& a) { return lowercase(a.model) == "auto"; }

// The options as given. With --model auto, the default model (brown k1,k2) with the other options
// given: the base of every candidate, and what --images detects the target with.
calib::RefineOptions refine_options(const CalibrateArgs& a) {
  calib::RefineOptions o;
  if (auto_model(a)) {
    if (a.terms_given) {
      throw UsageError(
          "--model auto and --terms do not go together: auto chooses the terms with the model; "
          "leave out --terms, or give a model with it (--model " +
          calib::distortion_model_choices() + ")");
    }
  } else {
    const auto model = calib::parse_distortion_model(lowercase(a.model));
    if (!model) {
      throw UsageError("--model: unknown distortion model '" + a.model + "'; choose " +
                       calib::distortion_model_choices() + ", or auto");
    }
    o.model = *model;
  }
  o.terms = a.terms_given ? parse_terms(a.terms) : calib::default_terms(o.model);
  o.fix_skew = a.fix_skew;
  o.equal_focal = a.equal_focal;
  const auto loss = calib::parse_loss(lowercase(a.loss));
  if (!loss)
    throw UsageError("--loss: unknown loss '" + a.loss + "'; choose none, huber or cauchy");
  o.loss = *loss;
  o.loss_scale_px =
      parse_number("--loss-scale", a.loss_scale, "pixels", NumberRange::kPositive, "1.5");
  try {
    calib::validate_options(o);
  } catch (const calib::CalibError& e) {
    // The loss scale is checked above, so what is left is about the distortion terms.
    throw UsageError(std::string("--terms: ") + e.what());
  }
  return o;
}

// Prints the report in the form asked for.
void print_report(const CalibrationReport& report, bool as_json, std::ostream& out,
                  std::ostream& err) {
  if (as_json) {
    // Replace, not throw, on bytes that are not UTF-8 (a path or target id can hold any).
    out << calibration_json(report).dump(-1, ' ', false,
                                         nlohmann::ordered_json::error_handler_t::replace)
        << "\n";
  } else {
    print_calibration_text(out, report);
    for (const auto& note : calibration_notes(report)) err << "stationctl: note: " << note << "\n";
  }
  out.flush();
}

// The files the offline forms read and write, checked against each other before any work.
void check_files(const CalibrateArgs& a) {
  std::vector<FileUse> inputs, outputs;
  if (!a.points.empty()) inputs.push_back({"--points", a.points, a.points});
  for (const auto& image : a.images) inputs.push_back({"--images", image, image});
  for (const auto& image : a.laser) inputs.push_back({"--laser", image, image});
  for (const auto& image : a.laser_off) inputs.push_back({"--laser-off", image, image});
  if (!a.target.empty()) inputs.push_back({"--target", a.target, a.target});
  if (!a.out.empty()) {
    outputs.push_back({"--out", a.out, a.out});
    // Saving over an existing file keeps it as .bak, which replaces whatever had that name.
    std::error_code ec;
    if (std::filesystem::exists(a.out, ec)) outputs.push_back({"--out", a.out, a.out + ".bak"});
  }
  if (!a.report_dir.empty()) {
    for (const char* name :
         {"left_overlay.png", "right_overlay.png", "left_detection.png", "right_detection.png"}) {
      outputs.push_back(
          {"--report", a.report_dir, (std::filesystem::path(a.report_dir) / name).string()});
    }
  }
  check_outputs(inputs, outputs);
  if (!a.out.empty()) check_output_file("--out", a.out);
}

// Saves the calibration to --out and prints the report. A calibration that cannot be saved is
// still printed (it may have taken minutes), then the save's error: exit 2, nothing was saved.
int save_and_print(const CalibrateArgs& a, CalibrationReport& report,
                   const calib::CalibrationData& data, std::ostream& out, std::ostream& err) {
  std::string save_error;
  if (!a.out.empty()) {
    try {
      calib::save_calibration(a.out, data);
      report.saved_to = a.out;
    } catch (const calib::CalibError& e) {
      save_error = e.what();
    }
  }
  print_report(report, a.json, out, err);
  if (!save_error.empty()) {
    err << "stationctl: " << save_error << "; the calibration printed above was NOT saved\n";
    return kExitUsage;
  }
  return kExitOk;
}

// The target points found in both images and their pixels in each, as the calibration used them.
struct PairPoints {
  calib::Point3List world;
  std::vector<calib::Point2List> image;  // left, right
};

PairPoints pair_points(const calib::StereoImageCalibration& s, const calib::Target& target) {
  const calib::Point3List all = target.points();
  PairPoints p;
  p.image.resize(2);
  for (int id : s.ids) {
    p.world.push_back(all[id]);
    p.image[0].push_back(s.left.find(id)->image_px);
    p.image[1].push_back(s.right.find(id)->image_px);
  }
  return p;
}

// --model auto: every candidate scored on the points; the error when none calibrates names
// `input` (empty where the caller names it) and the option.
calib::ModelSelection select_model(const calib::Point3List& world,
                                   const std::vector<calib::Point2List>& image,
                                   calib::ImageSize size, const calib::RefineOptions& base,
                                   const std::string& input = {}) {
  try {
    return calib::select_distortion_model(world, image, size, base);
  } catch (const calib::CalibError& e) {
    throw calib::CalibError((input.empty() ? "" : input + ": ") + "--model auto: " + e.what());
  }
}

bool same_model(const calib::RefineOptions& a, const calib::RefineOptions& b) {
  return a.model == b.model && a.terms == b.terms;
}

// --laser L_ON R_ON [--laser-off L_OFF R_OFF] [--laser-cylinder MM]: the laser's images, read
// before the calibration so that a wrong file is reported at once.
struct LaserImages {
  std::string label;  // "L_ON R_ON", for messages and the report
  cv::Mat left, right, left_off, right_off;
  std::optional<double> cylinder_mm;
};

void check_laser_options(const CalibrateArgs& a) {
  if (a.laser.empty()) {
    if (!a.laser_off.empty()) {
      throw UsageError(
          "--laser-off goes with --laser: give the laser-on images with --laser L_ON R_ON");
    }
    if (!a.laser_cylinder.empty()) {
      throw UsageError(
          "--laser-cylinder goes with --laser: give the laser-on images of the part with --laser "
          "L_ON R_ON");
    }
    return;
  }
  if (a.images.empty()) {
    throw UsageError(
        "--laser goes with --images L R --target T: the laser plane is triangulated with the "
        "calibration made from the target images");
  }
  if (a.laser.size() != 2) {
    throw UsageError("--laser takes two files, the left and the right image with the laser on");
  }
  if (!a.laser_off.empty() && a.laser_off.size() != 2) {
    throw UsageError(
        "--laser-off takes two files, the left and the right image with the laser off");
  }
}

LaserImages load_laser_images(const CalibrateArgs& a, cv::Size size) {
  LaserImages images;
  images.label = a.laser[0] + " " + a.laser[1];
  if (!a.laser_cylinder.empty()) {
    images.cylinder_mm = parse_number("--laser-cylinder", a.laser_cylinder, "millimetres",
                                      NumberRange::kPositive, "101.417");
  }
  // The stripe is triangulated with the cameras calibrated from the target images: the laser
  // images must come from the same cameras at the same size.
  calib::ImageLimits limits;
  limits.expected = size;
  images.left = calib::read_grey_image(a.laser[0], "--laser left image", limits);
  images.right = calib::read_grey_image(a.laser[1], "--laser right image", limits);
  if (!a.laser_off.empty()) {
    images.left_off = calib::read_grey_image(a.laser_off[0], "--laser-off left image", limits);
    images.right_off = calib::read_grey_image(a.laser_off[1], "--laser-off right image", limits);
    for (int k = 0; k < 2; ++k) {
      const cv::Mat& on = k == 0 ? images.left : images.right;
      const cv::Mat& off = k == 0 ? images.left_off : images.right_off;
      if (on.depth() != off.depth()) {
        throw UsageError("--laser-off '" + a.laser_off[k] + "' has " +
                         std::to_string(off.depth() == CV_16U ? 16 : 8) + "-bit pixels, --laser '" +
                         a.laser[k] + "' " + std::to_string(on.depth() == CV_16U ? 16 : 8) +
                         "-bit: give laser-off images taken as the laser-on ones were");
      }
    }
  }
  return images;
}

// The stripe's centres in one camera's laser image; no stripe is the user's to fix.
measure::Polylines extract_stripe(const cv::Mat& on, const cv::Mat& off, const std::string& path,
                                  const char* side) {
  const measure::StripeOptions options;  // the defaults, as `stationctl measure` uses them
  const auto extractor = measure::make_stripe_extractor(options);
  measure::Polylines stripes;
  try {
    extractor->extract(on, off, &stripes);
  } catch (const measure::MeasureError& e) {
    throw calib::CalibError("--laser " + std::string(side) + " image '" + path + "': " + e.what());
  }
  if (stripes.size() == 0) {
    throw calib::CalibError(
        "--laser " + std::string(side) + " image '" + path + "': no laser stripe found (no ridge " +
        std::to_string(std::lround(options.min_length_px)) + " px long rises " +
        std::to_string(std::lround(options.start_contrast_dn)) + " DN over " +
        (off.empty() ? "its surroundings" : "the laser-off image") +
        "); check that the laser was on and its stripe crosses the target in view of both "
        "cameras, and that the exposure does not saturate it");
  }
  return stripes;
}

// The laser plane from the stripe in the laser images, triangulated with the calibration just
// made: the points lie on the sheet where it crosses the target's two plates (or the part).
LaserPlaneReport calibrate_laser_plane(const LaserImages& images, const CalibrateArgs& a,
                                       const calib::StereoCalibration& stereo) {
  LaserPlaneReport r;
  r.images = images.label;
  const measure::Polylines left = extract_stripe(images.left, images.left_off, a.laser[0], "left");
  const measure::Polylines right =
      extract_stripe(images.right, images.right_off, a.laser[1], "right");
  r.left_stripe_points = left.total_points();
  r.right_stripe_points = right.total_points();
  const calib::Camera& lc = stereo.left.camera;
  const calib::Camera& rc = stereo.right.camera;
  std::vector<measure::StripePair> pairs;
  std::vector<Eigen::Vector3d> points;
  measure::TriangulationStats triangulation;
  try {
    measure::PairingStats pairing;
    pairs = measure::pair_stripes(lc, rc, left, right, {}, &pairing);
    measure::triangulate_pairs(lc, rc, pairs, {}, &points, &triangulation);
  } catch (const measure::MeasureError& e) {
    throw calib::CalibError("--laser " + images.label + ": " + e.what());
  }
  r.pairs = static_cast<int>(pairs.size());
  // The sheet gate's limit (measure/pipeline.h, PlausibilityOptions): the points of one sheet
  // scatter by the stripe noise times the cameras' scale at them.
  const measure::PlausibilityOptions gates;
  calib::LaserPlaneOptions options;
  if (!points.empty()) {
    const double scatter_mm = gates.stripe_noise_px * measure::mean_mm_per_px(lc, rc, points);
    options.max_rms_mm = std::max(gates.max_plane_rms_factor * scatter_mm, gates.min_rms_limit_mm);
  }
  r.max_rms_mm = options.max_rms_mm;
  const std::string source = images.cylinder_mm ? "cylinder" : "target images";
  r.estimate = calib::estimate_laser_plane(points, options, "--laser " + images.label, source);
  if (images.cylinder_mm) {
    // The part's known diameter checks the plane's points: the ellipse of the section has it as
    // its minor axis whatever the sheet's tilt.
    const std::vector<calib::Point3List> profiles = {points};
    const measure::FitResult fit =
        measure::fit_profiles(measure::FitModel::kEllipse, profiles, measure::FitOptions{});
    r.cylinder_mm = *images.cylinder_mm;
    r.fitted_diameter_mm = fit.valid ? fit.diameter_mm : NAN;
    r.fitted_uncertainty_mm = fit.valid ? fit.uncertainty_mm : NAN;
  }
  return r;
}

// `--images L R --target T`: detect the target in both images, calibrate the pair (with the
// dots' perspective-bias correction), write overlays into --report DIR, save. With --model auto
// the candidates are scored on the points as calibrated with the default model, and the pair is
// then calibrated from the images with the chosen one, as that --model and --terms would.
int run_calibrate_images(const CalibrateArgs& a, calib::RefineOptions options, std::ostream& out,
                         std::ostream& err) {
  if (a.images.size() != 2) {
    throw UsageError("--images takes two files, the left and the right image");
  }
  if (a.target.empty()) {
    throw UsageError("--images needs --target T.yaml, the target file the images show");
  }
  if (!a.points.empty()) throw UsageError("give either --points or --images, not both");
  if (!a.image_size.empty()) {
    throw UsageError("--image-size does not go with --images: the size is read from the images");
  }
  const calib::Target target = calib::load_target(a.target);
  const cv::Mat left = calib::load_target_image(a.images[0]);
  const cv::Mat right = calib::load_target_image(a.images[1]);
  std::optional<LaserImages> laser;
  if (!a.laser.empty()) laser = load_laser_images(a, left.size());
  calib::StereoImageCalibration s;
  std::optional<calib::ModelSelection> selection;
  try {
    s = calib::calibrate_from_images(left, right, target, options);
    if (auto_model(a)) {
      const PairPoints p = pair_points(s, target);
      selection = select_model(p.world, p.image, s.stereo.left.camera.image_size, options,
                               a.images[0] + " " + a.images[1]);
      const calib::RefineOptions chosen =
          calib::candidate_options(options, selection->chosen_result().candidate);
      if (!same_model(chosen, options))
        s = calib::calibrate_from_images(left, right, target, chosen);
      options = chosen;
    }
  } catch (const calib::TargetDetectionError& e) {
    std::string where;
    if (!e.overlay().empty()) {
      // Without --report the overlay goes to a new private directory: a fixed name in the shared
      // temporary directory could be a link planted by another user. The message says where.
      const bool is_left = std::string_view(e.what()).rfind("left", 0) == 0;
      const char* name = is_left ? "left_detection.png" : "right_detection.png";
      try {
        const std::string dir =
            a.report_dir.empty() ? make_private_temp_dir("stationctl-detection") : a.report_dir;
        const std::string path = (std::filesystem::path(dir) / name).string();
        write_png(path, e.overlay(), "detection overlay");
        where = "; what was found is drawn in " + path;
        if (a.report_dir.empty()) where += " (give --report DIR to choose the directory)";
      } catch (const calib::CalibError& overlay_error) {
        where = std::string("; no overlay was drawn: ") + overlay_error.what();
      }
    }
    throw calib::CalibError(std::string(e.what()) + where);
  }
  CalibrationReport report;
  report.points_file = a.images[0] + " " + a.images[1];
  report.line_numbers = s.ids;
  report.point_key = "id";
  report.options = options;
  report.target_id = a.target_id.empty() ? target.id : a.target_id;
  report.cameras = {s.stereo.left, s.stereo.right};
  report.rig = s.stereo.geometry;
  report.epipolar_rms_px = s.stereo.epipolar_rms_px;
  report.model_selection = selection;
  if (laser) report.laser_plane = calibrate_laser_plane(*laser, a, s.stereo);
  if (selection && a.loo) {
    report.loo = selection->chosen_result().loo;  // the chosen candidate's, on the same points
  } else if (a.loo) {
    const PairPoints p = pair_points(s, target);
    report.loo = calib::leave_one_out(p.world, p.image, s.stereo.left.camera.image_size, options);
  }
  // The overlays are a side output: if they cannot be written, the calibration is still saved
  // and printed, and the exit status says that only they are missing.
  std::string overlay_error;
  if (!a.report_dir.empty()) {
    try {
      // Residual vectors drawn 100 times longer: a technician sees at a glance whether the
      // calibration is good (short, random arrows) or not (long or systematic ones).
      const std::filesystem::path dir = a.report_dir;
      write_png((dir / "left_overlay.png").string(),
                calib::draw_detection_overlay(left, s.left, target, s.stereo.left.camera, 100.0),
                "report overlay");
      write_png((dir / "right_overlay.png").string(),
                calib::draw_detection_overlay(right, s.right, target, s.stereo.right.camera, 100.0),
                "report overlay");
    } catch (const calib::CalibError& e) {
      overlay_error = e.what();
    }
  }
  if (!a.json) {
    out << "detected     " << s.ids.size() << " of " << target.point_count()
        << " target points in both images";
    if (target.feature == calib::TargetFeature::kDots) {
      out << "; dot centres corrected for perspective (largest " << s.max_bias_px << " px, "
          << s.bias_iterations << " recalibrations)";
    }
    out << "\n";
    if (!a.report_dir.empty() && overlay_error.empty())
      out << "report       " << a.report_dir << "/{left,right}_overlay.png\n";
  }
  calib::CalibrationData data = calib::make_calibration_data(s.stereo, report.target_id);
  if (report.laser_plane) data.laser_plane = report.laser_plane->estimate.plane;
  const int status = save_and_print(a, report, data, out, err);
  if (!overlay_error.empty()) {
    err << "stationctl: warning: --report '" << a.report_dir << "': " << overlay_error
        << "; the calibration itself is " << (report.saved_to.empty() ? "printed" : "saved")
        << ", only the overlays are missing\n";
    if (status == kExitOk) return kExitSideOutput;
  }
  return status;
}

int run_calibrate(const CalibrateArgs& a, std::ostream& out, std::ostream& err) {
  // Options first: a typo in an option should not wait for a slow calibration to be reported.
  calib::RefineOptions options = refine_options(a);
  const calib::ImageSize size =
      a.image_size.empty() ? calib::ImageSize{0, 0} : parse_image_size(a.image_size);
  check_laser_options(a);
  if (a.images.empty() && !a.report_dir.empty()) {
    throw UsageError(
        "--report goes with --images: the overlays are drawn on the target images; leave it out "
        "with --points");
  }
  check_files(a);

  if (!a.images.empty()) return run_calibrate_images(a, options, out, err);
  const calib::Correspondences c = calib::read_correspondence_csv(a.points);
  CalibrationReport report;
  report.points_file = a.points;
  report.line_numbers = c.line_numbers;
  report.options = options;
  report.target_id = a.target_id;
  std::optional<calib::StereoCalibration> stereo;
  // Data from other tools often has a world frame that is left-handed with respect to the image
  // axes; it is calibrated in its mirror, where the rotations are proper, and the file says so.
  calib::Point3List world;
  try {
    report.world_frame = calib::detect_world_frame(c.world, c.image, c.camera_names, options.dlt);
    world = report.world_frame.to_calibration_frame(c.world);
    if (auto_model(a)) {
      report.model_selection = select_model(world, c.image, size, options);
      for (auto& candidate : report.model_selection->candidates) {
        candidate.failure = with_lines(candidate.failure, c.line_numbers);
      }
      // From here on, exactly what --model and --terms of the chosen candidate do.
      options =
          calib::candidate_options(options, report.model_selection->chosen_result().candidate);
      report.options = options;
    }
    if (c.stereo()) {
      stereo = calib::calibrate_stereo(world, c.image[0], c.image[1], size, size, options);
      report.cameras = {stereo->left, stereo->right};
      report.rig = stereo->geometry;
      report.epipolar_rms_px = stereo->epipolar_rms_px;
    } else {
      report.cameras = {
          calib::calibrate_camera_blaming(world, c.image[0], size, options, "camera")};
    }
  } catch (const calib::CalibError& e) {
    throw calib::CalibError(a.points + ": " + with_lines(e.what(), c.line_numbers));
  }
  // Distances and pixels do not change under the mirror: the calibration frame serves.
  if (report.model_selection && a.loo) {
    report.loo = report.model_selection->chosen_result().loo;  // the same calibrations
  } else if (a.loo) {
    report.loo = calib::leave_one_out(world, c.image, size, options);
  }

  calib::CalibrationData data =
      stereo ? calib::make_calibration_data(*stereo, a.target_id)
             : calib::make_calibration_data(report.cameras.front(), a.target_id);
  data.world_frame = report.world_frame;
  return save_and_print(a, report, data, out, err);
}

}  // namespace

Command add_calibrate_command(CLI::App& parent) {
  auto args = std::make_shared<CalibrateArgs>();
  CLI::App* app = parent.add_subcommand(
      "calibrate",
      "Calibrate the running station (online), or one camera or a stereo pair from a CSV of "
      "target points and their pixels or from target images (offline)");
  app->footer(
      "CSV layouts (header line optional): X,Y,Z,u,v for one camera, X,Y,Z,uL,vL,uR,vR for a\n"
      "stereo pair; X,Y,Z in target mm, u,v in pixels. Blank lines and # comments are allowed.\n"
      "Exit status: 0 done, 2 bad options or data (or --out could not be written: the report is\n"
      "printed, nothing saved), 4 calibration saved but the --report overlays could not be\n"
      "written, 1 unexpected failure or stationd refused.");
  CLI::Option* points =
      app->add_option("--points", args->points, "correspondence CSV file")->type_name("FILE.csv");
  CLI::Option* images =
      app->add_option("--images", args->images, "the left and the right image of the target")
          ->expected(2)
          ->type_name("L.png R.png");
  points->excludes(images);
  app->add_option("--laser", args->laser,
                  "with --images: the left and the right image of the same target pose with the "
                  "laser on; the stripe is triangulated and the laser plane estimated and saved "
                  "(docs/calibration.md, \"The laser plane\")")
      ->expected(2)
      ->type_name("L_ON.png R_ON.png");
  app->add_option("--laser-off", args->laser_off,
                  "with --laser: the same view with the laser off, subtracted before the stripe "
                  "is searched")
      ->expected(2)
      ->type_name("L_OFF.png R_OFF.png");
  app->add_option("--laser-cylinder", args->laser_cylinder,
                  "with --laser: the laser images show a cylinder of this diameter (mm) instead "
                  "of the target; its section's fitted diameter is reported as a check")
      ->type_name("MM");
  app->add_option("--target", args->target, "target file (YAML) shown in the images")
      ->type_name("T.yaml");
  app->add_option("--report", args->report_dir,
                  "with --images: write per-camera overlays (points, ids, residuals x100)")
      ->type_name("DIR");
  app->add_option("--model", args->model,
                  "distortion model: " + calib::distortion_model_choices() +
                      ", or auto: the candidate with the smallest leave-one-out error (mm for a "
                      "pair, px for one camera; the simplest within " +
                      std::to_string(std::lround(100.0 * calib::kModelSelectionTolerance)) +
                      "% of it wins), its table printed (docs/calibration.md; one calibration "
                      "per point and candidate)")
      ->capture_default_str()
      ->type_name("MODEL");
  CLI::Option* terms =
      app->add_option("--terms", args->terms,
                      "distortion terms to estimate, comma separated (brown: k1 k2 p1 p2 k3, "
                      "paper: k1 k2); \"\" or none for none [default: k1,k2, none for --model "
                      "none; not with --model auto]")
          ->type_name("LIST");
  app->add_flag("--fix-skew", args->fix_skew, "keep the skew at 0");
  app->add_flag("--equal-focal", args->equal_focal, "estimate one focal length, fy = fx");
  app->add_option("--loss", args->loss, "robust loss: none, huber or cauchy")
      ->capture_default_str()
      ->type_name("LOSS");
  app->add_option("--loss-scale", args->loss_scale,
                  "residual (px) where the robust loss starts to bend")
      ->capture_default_str()
      ->type_name("PX");
  app->add_option("--image-size", args->image_size,
                  "image size of the camera(s) in pixels, recorded in the file [default: unknown]")
      ->type_name("WxH");
  app->add_option("--target-id", args->target_id, "id of the target, recorded in the file")
      ->type_name("ID");
  app->add_option("--out", args->out,
                  "write the calibration file (atomically, the previous one kept as .bak)")
      ->type_name("calib.yaml");
  app->add_flag("--loo", args->loo,
                "leave-one-out cross-validation: each point predicted by a calibration without "
                "it (px per camera; mm triangulated for a pair)");
  app->add_flag("--json", args->json, "print one JSON object instead of the report");
  app->add_option("--socket", args->socket,
                  "online form (no --points, no --images): stationd's control socket; stationd "
                  "captures the target with the laser off, calibrates, checks, saves and reloads")
      ->capture_default_str()
      ->type_name("PATH");
  app->add_flag("--dry-run", args->dry_run, "online form: calibrate and report, save nothing");
  app->add_flag("--force", args->force,
                "online form: accept a calibration that moves the target's points by more than "
                "calibration.max_change_mm (after the rig was moved on purpose)");
  CLI::App* app_ref = app;
  return {app, [args, terms, points, images, app_ref](std::ostream& out, std::ostream& err) {
            if (points->count() == 0 && images->count() == 0) {
              // Options of the offline forms without their input are a mistake, not a request
              // to the daemon.
              for (const char* name :
                   {"--target", "--report", "--out", "--image-size", "--target-id", "--loo",
                    "--terms", "--model", "--loss", "--loss-scale", "--fix-skew", "--equal-focal",
                    "--laser", "--laser-off", "--laser-cylinder"}) {
                if (app_ref->count(name) > 0) {
                  throw UsageError(std::string(name) +
                                   " belongs to the offline forms: give --points FILE.csv or "
                                   "--images L.png R.png with it (without them, calibrate asks "
                                   "the running stationd)");
                }
              }
              return run_online_calibrate(args->socket, args->dry_run, args->force, args->json, out,
                                          err);
            }
            if (args->dry_run || args->force) {
              throw UsageError(
                  "--dry-run and --force go with the online form (stationd); offline, "
                  "leave out --out to save nothing");
            }
            args->terms_given = terms->count() > 0;
            return run_calibrate(*args, out, err);
          }};
}

}  // namespace station::daemon
