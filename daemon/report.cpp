// JSON and text output of a calibration run, overlay images, and the output-path checks.
#include "daemon/report.h"

#include "calib/input_file.h"

#include <stdlib.h>

#include <cerrno>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <system_error>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "calib/atomic_file.h"
#include "calib/error.h"
#include "daemon/command.h"

namespace station::daemon {

namespace {

using json = nlohmann::ordered_json;

// printf-style formatting: GCC 12's libstdc++ has no <format>, and iostream manipulators make
// aligned tables unreadable.
__attribute__((format(printf, 1, 2))) std::string format(const char* fmt, ...) {
  va_list args;
  va_start(args, fmt);
  va_list again;
  va_copy(again, args);  // a second pass for output longer than the buffer
  char buffer[256];
  const int n = std::vsnprintf(buffer, sizeof buffer, fmt, args);
  va_end(args);
  std::string s;
  if (n >= 0 && static_cast<size_t>(n) < sizeof buffer) {
    s.assign(buffer, static_cast<size_t>(n));
  } else if (n >= 0) {
    s.resize(static_cast<size_t>(n) + 1);
    std::vsnprintf(s.data(), s.size(), fmt, again);
    s.resize(static_cast<size_t>(n));
  }
  va_end(again);
  return s;
}

json vector_json(const Eigen::Vector3d& v) {
  return json::array({json_number(v.x()), json_number(v.y()), json_number(v.z())});
}

json matrix_json(const Eigen::Matrix3d& m) {
  json rows = json::array();
  for (int r = 0; r < 3; ++r) rows.push_back(vector_json(m.row(r).transpose()));
  return rows;
}

json dist_json(const calib::DistortionCoeffs& dist, calib::DistortionModel model) {
  json a = json::array();
  for (int i = 0; i < calib::distortion_size(model); ++i) a.push_back(json_number(dist[i]));
  return a;
}

int line_of(const std::vector<int>& lines, int index) {
  return index >= 0 && index < static_cast<int>(lines.size()) ? lines[index] : 0;
}

json camera_json(const calib::CameraCalibration& c, const calib::WorldFrame& frame,
                 const std::vector<int>& lines, const std::string& key) {
  const calib::Camera& cam = c.camera;
  const calib::Intrinsics& k = cam.intrinsics;
  json j;
  j["name"] = cam.name;
  j["image_size"] = json::array({cam.image_size.width, cam.image_size.height});
  j["model"] = std::string(calib::to_string(cam.model));
  j["dist_terms"] = calib::distortion_term_names(cam.model);
  j["fx"] = json_number(k.fx);
  j["fy"] = json_number(k.fy);
  j["skew"] = json_number(k.skew);
  j["cx"] = json_number(k.cx);
  j["cy"] = json_number(k.cy);
  j["dist"] = dist_json(cam.dist, cam.model);
  j["R"] = matrix_json(cam.pose.R);
  j["t"] = vector_json(cam.pose.t);
  j["center"] = vector_json(frame.to_user_frame(cam.pose.center()));  // a point: the user's frame
  j["rms_px"] = json_number(c.rms_px);
  j["sigma_px"] = json_number(c.sigma_px);
  j["n_points"] = c.n_points;
  j["n_parameters"] = c.n_parameters;
  j["converged"] = c.converged;
  j["iterations"] = c.iterations;
  j["covariance_ok"] = c.covariance_ok;
  const calib::ParameterStd& s = c.std;
  j["std"] = {{"fx", json_number(s.fx)},
              {"fy", json_number(s.fy)},
              {"skew", json_number(s.skew)},
              {"cx", json_number(s.cx)},
              {"cy", json_number(s.cy)},
              {"dist", dist_json(s.dist, cam.model)},
              {"rotation_rad", vector_json(s.rotation)},
              {"t_mm", vector_json(s.t)}};
  // "outliers" lists point indices (DESIGN's contract); "outlier_details" says where and how far.
  json outliers = json::array();
  json details = json::array();
  for (int i : c.outliers) {
    const double r = i < static_cast<int>(c.residuals.size()) ? c.residuals[i].norm() : NAN;
    outliers.push_back(i);
    details.push_back({{"index", i}, {key, line_of(lines, i)}, {"residual_px", json_number(r)}});
  }
  j["outliers"] = outliers;
  j["outlier_details"] = details;
  return j;
}

json numbers_json(const std::vector<double>& values) {
  json a = json::array();
  for (double v : values) a.push_back(json_number(v));
  return a;
}

// One candidate of --model auto: what it is, whether it was eligible, and its scores.
json candidate_json(const calib::ModelSelection& s, size_t index) {
  const calib::CandidateResult& c = s.candidates[index];
  json j = {{"model", std::string(calib::to_string(c.candidate.model))},
            {"terms", c.candidate.terms},
            {"ok", c.ok()},
            {"failure", c.ok() ? json(nullptr) : json(c.failure)},
            {"reprojection_rms_px", numbers_json(c.rms_px)},
            {"loo_rms_px", numbers_json(c.loo.rms_px)}};
  if (s.stereo) {
    j["loo_rms_mm"] = json_number(c.ok() ? c.loo.rms_mm : NAN);
    j["loo_max_mm"] = json_number(c.ok() ? c.max_error : NAN);
  } else {
    j["loo_max_px"] = json_number(c.ok() ? c.max_error : NAN);
  }
  j["chosen"] = static_cast<int>(index) == s.chosen;
  return j;
}

// "model_selection": every candidate's scores, the one chosen and the rule that chose it.
json model_selection_json(const calib::ModelSelection& s) {
  json candidates = json::array();
  for (size_t i = 0; i < s.candidates.size(); ++i) candidates.push_back(candidate_json(s, i));
  return {{"candidates", candidates},
          {"chosen", candidate_json(s, static_cast<size_t>(s.chosen))},
          {"rule", s.rule()},
          {"criterion", s.criterion()},
          {"tolerance", s.tolerance}};
}

// The candidates' table: one row each, the chosen one marked.
void print_model_selection(std::ostream& out, const calib::ModelSelection& s) {
  const char* unit = s.stereo ? "mm" : "px";
  out << "model choice (--model auto: each candidate calibrated from every point and "
         "leave-one-out)\n";
  out << format("  %-6s %-15s %-15s %12s %12s\n", "model", "terms",
                s.stereo ? "reproj px L/R" : "reproj px", format("LOO %s RMS", unit).c_str(),
                format("LOO %s max", unit).c_str());
  for (size_t i = 0; i < s.candidates.size(); ++i) {
    const calib::CandidateResult& c = s.candidates[i];
    std::string terms;
    for (const auto& t : c.candidate.terms) terms += (terms.empty() ? "" : ",") + t;
    std::string reprojection;
    for (double v : c.rms_px) reprojection += (reprojection.empty() ? "" : "/") + format("%.4f", v);
    out << format("  %-6s %-15s %-15s ", std::string(calib::to_string(c.candidate.model)).c_str(),
                  terms.empty() ? "-" : terms.c_str(),
                  reprojection.empty() ? "-" : reprojection.c_str());
    if (c.ok()) {
      out << format("%12.4f %12.4f", c.score, c.max_error)
          << (static_cast<int>(i) == s.chosen ? "  <- chosen" : "");
    } else {
      out << "failed: " << c.failure;
    }
    out << "\n";
  }
  out << "  rule: " << s.rule() << "\n\n";
}

// How a parameter entered the refinement, for the text report.
enum class ParamState { kFree, kFixed, kEqualsFx };

void print_param(std::ostream& out, const char* name, const std::string& value, double sd,
                 const std::string& sd_text, ParamState state, const char* unit) {
  out << format("  %-12s %16s", name, value.c_str());
  switch (state) {
    case ParamState::kFree:
      out << (std::isfinite(sd) ? " ± " + sd_text : std::string(" ± n/a"));
      break;
    case ParamState::kFixed:
      out << " (fixed)";
      break;
    case ParamState::kEqualsFx:
      out << " (= fx)";
      break;
  }
  out << (*unit != '\0' ? std::string(" ") + unit : std::string()) << "\n";
}

std::string vector_text(const Eigen::Vector3d& v, const char* fmt) {
  return "[" + format(fmt, v.x()) + ", " + format(fmt, v.y()) + ", " + format(fmt, v.z()) + "]";
}

void print_matrix(std::ostream& out, const char* name, const Eigen::Matrix3d& m) {
  for (int r = 0; r < 3; ++r) {
    out << format("  %-12s [%10.6f %10.6f %10.6f]\n", r == 0 ? name : "", m(r, 0), m(r, 1),
                  m(r, 2));
  }
}

std::string join_terms(const std::vector<std::string>& terms) {
  if (terms.empty()) return "no terms";
  std::string s;
  for (const auto& t : terms) s += (s.empty() ? "" : " ") + t;
  return s;
}

void print_camera(std::ostream& out, const calib::CameraCalibration& c,
                  const calib::RefineOptions& o, const calib::WorldFrame& frame,
                  const std::vector<int>& lines, const std::string& key) {
  const calib::Camera& cam = c.camera;
  const calib::Intrinsics& k = cam.intrinsics;
  const calib::ParameterStd& s = c.std;
  out << "camera " << cam.name << "\n";
  if (cam.image_size.empty()) {
    out << "  image size   unknown (0x0)\n";
  } else {
    out << format("  image size   %d x %d px\n", cam.image_size.width, cam.image_size.height);
  }
  auto px = [](double v) { return format("%.4f", v); };
  auto sd = [](double v) { return format("%#.2g", v); };
  const ParamState free = ParamState::kFree;
  print_param(out, "fx", px(k.fx), s.fx, sd(s.fx), free, "px");
  print_param(out, "fy", px(k.fy), s.fy, sd(s.fy), o.equal_focal ? ParamState::kEqualsFx : free,
              "px");
  print_param(out, "skew", px(k.skew), s.skew, sd(s.skew), o.fix_skew ? ParamState::kFixed : free,
              "px");
  const ParamState pp = o.fix_principal_point ? ParamState::kFixed : free;
  print_param(out, "cx", px(k.cx), s.cx, sd(s.cx), pp, "px");
  print_param(out, "cy", px(k.cy), s.cy, sd(s.cy), pp, "px");
  const auto names = calib::distortion_term_names(cam.model);
  for (size_t i = 0; i < names.size(); ++i) {
    bool estimated = false;
    for (const auto& t : o.terms) estimated = estimated || t == names[i];
    print_param(out, names[i].c_str(), format("%.6e", cam.dist[i]), s.dist[i], sd(s.dist[i]),
                estimated ? free : ParamState::kFixed, "");
  }
  print_matrix(out, "R", cam.pose.R);
  const char* axes[] = {"tx", "ty", "tz"};
  for (int i = 0; i < 3; ++i) {
    print_param(out, axes[i], px(cam.pose.t[i]), s.t[i], sd(s.t[i]), free, "mm");
  }
  const Eigen::Vector3d rot_mrad = 1e3 * s.rotation;
  out << "  rotation sd  "
      << (rot_mrad.allFinite() ? vector_text(rot_mrad, "%#.2g") + " mrad (angle-axis)" : "n/a")
      << "\n";
  out << "  centre       " << vector_text(frame.to_user_frame(cam.pose.center()), "%.3f")
      << " mm (world)\n";
  out << format(
      "  RMS error    %.4f px over %d points; sigma %.4f px per coordinate, "
      "%d parameters\n",
      c.rms_px, c.n_points, c.sigma_px, c.n_parameters);
  if (!c.covariance_ok) {
    out << "  std devs     unavailable (the problem is rank-deficient; fix more parameters)\n";
  }
  out << format("  refinement   %s after %d iterations\n",
                c.converged ? "converged" : "did NOT converge", c.iterations);
  if (c.outliers.empty()) {
    out << format("  outliers     none past %g x robust RMS\n", o.outlier_sigma);
  } else {
    out << format("  outliers     %zu past %g x robust RMS:\n", c.outliers.size(), o.outlier_sigma);
    for (int i : c.outliers) {
      const Eigen::Vector2d r = c.residuals.at(i);
      out << format("    point %4d (%s %d)  %.3f px  (du %+.3f, dv %+.3f)\n", i, key.c_str(),
                    line_of(lines, i), r.norm(), r.x(), r.y());
    }
  }
}

// Angle between the stereo baseline and the laser sheet (deg), NaN without two cameras.
double baseline_angle_deg(const CalibrationReport& report, const calib::LaserPlane& plane) {
  if (report.cameras.size() != 2) return NAN;
  const Eigen::Vector3d baseline =
      report.cameras[1].camera.pose.center() - report.cameras[0].camera.pose.center();
  return calib::angle_to_plane_deg(plane, baseline);
}

json laser_plane_json(const CalibrationReport& report, const LaserPlaneReport& l) {
  const calib::LaserPlane& p = l.estimate.plane;
  json j = {{"point", vector_json(p.point)},
            {"normal", vector_json(p.normal)},
            {"sigma_offset_mm", json_number(p.sigma_offset_mm)},
            {"sigma_tilt_deg",
             json::array({json_number(p.sigma_tilt_deg[0]), json_number(p.sigma_tilt_deg[1])})},
            {"tilt_axes",
             json::array({vector_json(l.estimate.long_axis), vector_json(l.estimate.short_axis)})},
            {"rms_mm", json_number(p.rms_mm)},
            {"max_rms_mm", json_number(l.max_rms_mm)},
            {"points", p.points},
            {"dropped", l.estimate.dropped},
            {"spread_mm", vector_json(l.estimate.spread_mm)},
            {"source", p.source},
            {"images", l.images},
            {"stripe_points", json::array({l.left_stripe_points, l.right_stripe_points})},
            {"pairs", l.pairs},
            {"baseline_angle_deg", json_number(baseline_angle_deg(report, p))}};
  if (l.cylinder_mm) {
    j["cylinder"] = {{"diameter_mm", json_number(*l.cylinder_mm)},
                     {"fitted_diameter_mm", json_number(l.fitted_diameter_mm)},
                     {"fitted_uncertainty_mm", json_number(l.fitted_uncertainty_mm)},
                     {"error_mm", json_number(l.fitted_diameter_mm - *l.cylinder_mm)}};
  }
  return j;
}

void print_laser_plane(std::ostream& out, const CalibrationReport& report,
                       const LaserPlaneReport& l) {
  const calib::LaserPlane& p = l.estimate.plane;
  out << "laser plane (" << p.source << ": " << l.images << ")\n";
  out << "  point        " << vector_text(p.point, "%.4f") << " mm\n";
  out << "  normal       " << vector_text(p.normal, "%.6f") << "\n";
  out << format(
      "  sigma        offset %#.2g mm; tilt %#.2g deg along the stripe, %#.2g deg across\n",
      p.sigma_offset_mm, p.sigma_tilt_deg[0], p.sigma_tilt_deg[1]);
  out << format("  RMS          %.4f mm over %d points (%d dropped; limit %.4f mm)\n", p.rms_mm,
                p.points, l.estimate.dropped, l.max_rms_mm);
  out << format("  stripe       %d / %d points left / right, %d pairs\n", l.left_stripe_points,
                l.right_stripe_points, l.pairs);
  out << format("  baseline     %.3f deg between the baseline and the sheet\n",
                baseline_angle_deg(report, p));
  if (l.cylinder_mm) {
    out << format("  cylinder     %.4f mm fitted +- %.4f, %.4f given: error %+.4f mm\n",
                  l.fitted_diameter_mm, l.fitted_uncertainty_mm, *l.cylinder_mm,
                  l.fitted_diameter_mm - *l.cylinder_mm);
  }
  out << "\n";
}

}  // namespace

json json_number(double value) { return std::isfinite(value) ? json(value) : json(nullptr); }

json calibration_json(const CalibrationReport& report) {
  json j;
  json cameras = json::array();
  for (const auto& c : report.cameras)
    cameras.push_back(camera_json(c, report.world_frame, report.line_numbers, report.point_key));
  j["cameras"] = cameras;
  const calib::WorldFrame& frame = report.world_frame;
  j["world_frame"] = std::string(calib::to_string(frame.handedness));
  j["world_mirror_axis"] =
      frame.left_handed() ? json(std::string(1, frame.axis_name())) : json(nullptr);
  if (report.rig) {
    const calib::RigGeometry& g = *report.rig;
    j["stereo"] = {{"baseline_mm", json_number(g.baseline_mm)},
                   {"R", matrix_json(g.R)},
                   {"t", vector_json(g.t)},
                   {"convergence_deg", json_number(g.convergence_deg)},
                   {"epipolar_rms_px", json_number(report.epipolar_rms_px)}};
  }
  if (report.loo) {
    const calib::LeaveOneOut& l = *report.loo;
    json loo = {{"rms_px", numbers_json(l.rms_px)}, {"failed", l.failed}};
    if (!l.error_mm.empty()) {
      loo["rms_mm"] = json_number(l.rms_mm);
      loo["max_mm"] = json_number(l.max_mm);
      loo["error_mm"] = numbers_json(l.error_mm);
    }
    j["leave_one_out"] = loo;
  }
  if (report.model_selection) j["model_selection"] = model_selection_json(*report.model_selection);
  if (report.laser_plane) j["laser_plane"] = laser_plane_json(report, *report.laser_plane);
  j["points_file"] = report.points_file;
  j["target_id"] = report.target_id;
  j["saved_to"] = report.saved_to.empty() ? json(nullptr) : json(report.saved_to);
  const calib::RefineOptions& o = report.options;
  j["options"] = {{"model", std::string(calib::to_string(o.model))},
                  {"terms", o.terms},
                  {"fix_skew", o.fix_skew},
                  {"equal_focal", o.equal_focal},
                  {"loss", std::string(calib::to_string(o.loss))},
                  {"loss_scale_px", json_number(o.loss_scale_px)},
                  {"outlier_sigma", json_number(o.outlier_sigma)}};
  return j;
}

void print_calibration_text(std::ostream& out, const CalibrationReport& report) {
  const calib::RefineOptions& o = report.options;
  std::string names;
  for (const auto& c : report.cameras) names += (names.empty() ? "" : ", ") + c.camera.name;
  const int n_points = report.cameras.empty() ? 0 : report.cameras.front().n_points;
  out << "calibration of " << (report.rig ? "a stereo pair (" + names + ")" : "one camera")
      << " from " << report.points_file << ", " << n_points << " points\n";
  if (!report.target_id.empty()) out << "target       " << report.target_id << "\n";
  out << "model        " << calib::to_string(o.model) << ", estimating " << join_terms(o.terms)
      << "; skew " << (o.fix_skew ? "fixed at 0" : "free") << "; "
      << (o.equal_focal ? "fy = fx" : "fx, fy free") << "; loss " << calib::to_string(o.loss);
  if (o.loss != calib::LossKind::kNone) out << format(" (scale %g px)", o.loss_scale_px);
  if (report.model_selection) out << " (chosen by --model auto, table below)";
  out << "\n";
  const calib::WorldFrame& frame = report.world_frame;
  out << "world_frame  " << calib::to_string(frame.handedness);
  if (frame.left_handed()) {
    out << " with respect to the image axes: calibrated in its mirror (" << frame.axis_name()
        << " negated), where R and t map it with proper rotations; centres and triangulated "
           "points are in your frame";
  }
  out << "\n\n";
  if (report.model_selection) print_model_selection(out, *report.model_selection);
  for (const auto& c : report.cameras) {
    print_camera(out, c, o, frame, report.line_numbers, report.point_key);
    out << "\n";
  }
  if (report.rig) {
    const calib::RigGeometry& g = *report.rig;
    out << "rig (right camera relative to left)\n";
    out << format("  baseline     %.4f mm\n", g.baseline_mm);
    out << format("  convergence  %.3f deg between the optical axes\n", g.convergence_deg);
    print_matrix(out, "R", g.R);
    out << "  t            " << vector_text(g.t, "%.4f") << " mm\n";
    out << format("  epipolar RMS %.4f px\n\n", report.epipolar_rms_px);
  }
  if (report.loo) {
    const calib::LeaveOneOut& l = *report.loo;
    out << "leave-one-out (each point predicted by a calibration without it)\n";
    for (size_t c = 0; c < l.rms_px.size() && c < report.cameras.size(); ++c) {
      out << format("  %-12s %.4f px RMS reprojection\n", report.cameras[c].camera.name.c_str(),
                    l.rms_px[c]);
    }
    if (!l.error_mm.empty()) {
      out << format("  triangulated %.4f mm RMS, %.4f mm worst\n", l.rms_mm, l.max_mm);
    }
    if (l.failed > 0) out << format("  %d calibrations failed without their point\n", l.failed);
    out << "\n";
  }
  if (report.laser_plane) print_laser_plane(out, report, *report.laser_plane);
  if (!report.saved_to.empty()) out << "saved        " << report.saved_to << "\n";
}

std::vector<std::string> calibration_notes(const CalibrationReport& report) {
  std::vector<std::string> notes;
  if (!report.cameras.empty() && report.cameras.front().camera.image_size.empty()) {
    notes.push_back(
        "no --image-size given: the image size is recorded as 0x0 (unknown); give "
        "--image-size WxH, e.g. 1280x1024");
  }
  for (const auto& c : report.cameras) {
    if (!c.outliers.empty()) {
      std::string which;
      for (int i : c.outliers) {
        which += (which.empty() ? "" : ", ") + std::to_string(i) + " (" + report.point_key + " " +
                 std::to_string(line_of(report.line_numbers, i)) + ")";
      }
      const bool one = c.outliers.size() == 1;
      notes.push_back("camera " + c.camera.name + ": " + std::to_string(c.outliers.size()) +
                      (one ? " outlier, point " : " outliers, points ") + which +
                      "; check those rows of " + report.points_file +
                      ", or give --loss huber to reduce their weight");
    }
    if (!c.converged) {
      notes.push_back("camera " + c.camera.name + ": the refinement did not converge in " +
                      std::to_string(c.iterations) +
                      " iterations; check the points and the distortion model");
    }
  }
  return notes;
}

namespace {

namespace fs = std::filesystem;

// "--out 'calib.yaml'", or "--report 'dir' (its left_overlay.png)" for a file in a directory.
std::string describe(const FileUse& use) {
  std::string s = use.option + " '" + use.given + "'";
  if (use.path != use.given) s += " (its " + fs::path(use.path).filename().string() + ")";
  return s;
}

}  // namespace

void check_outputs(const std::vector<FileUse>& inputs, const std::vector<FileUse>& outputs) {
  for (size_t i = 0; i < outputs.size(); ++i) {
    const FileUse& out = outputs[i];
    for (const FileUse& in : inputs) {
      if (!calib::same_file(out.path, in.path)) continue;
      throw UsageError(describe(out) + " is the file given to " + describe(in) +
                       ": writing it would destroy that input; give " + out.option +
                       " another path");
    }
    for (size_t j = i + 1; j < outputs.size(); ++j) {
      if (!calib::same_file(out.path, outputs[j].path)) continue;
      throw UsageError(describe(out) + " and " + describe(outputs[j]) +
                       " name the same file: one output would overwrite the other; give them "
                       "different paths");
    }
  }
}

void check_output_file(const std::string& option, const std::string& path) {
  std::error_code ec;
  if (fs::is_directory(path, ec)) {
    throw UsageError(option + " '" + path + "' is a directory; give a file name, e.g. " + option +
                     " " + (fs::path(path) / "calib.yaml").string());
  }
  // Not followed: a save replaces a link rather than writing through it, and refuses it.
  const fs::file_status status = fs::symlink_status(path, ec);
  if (fs::exists(status) && !fs::is_regular_file(status)) {
    throw UsageError(option + " '" + path +
                     "' exists and is not a regular file (a symbolic link, a FIFO, a device...); "
                     "give the path of a regular file or of a new one");
  }
  const fs::path parent = fs::path(path).parent_path();
  if (parent.empty()) return;  // the working directory
  if (!fs::exists(parent, ec)) {
    throw UsageError(option + " '" + path + "': the directory '" + parent.string() +
                     "' does not exist; create it first or give another path");
  }
  if (!fs::is_directory(parent, ec)) {
    throw UsageError(option + " '" + path + "': '" + parent.string() +
                     "' is not a directory; give a path in a directory");
  }
}

void write_png(const std::string& path, const cv::Mat& image, const std::string& what) {
  std::vector<uchar> bytes;
  try {
    if (image.empty() || !cv::imencode(".png", image, bytes)) {
      throw calib::CalibError("cannot save " + what + " " + path +
                              ": the image could not be encoded as PNG");
    }
  } catch (const cv::Exception& e) {
    throw calib::CalibError("cannot save " + what + " " + path + ": " + e.what());
  }
  const fs::path dir = fs::path(path).parent_path();
  std::error_code ec;
  // The nearest part of the directory that exists must be a directory ("--overlay FILE/x").
  for (fs::path p = dir; !p.empty(); p = p.parent_path()) {
    if (!fs::exists(p, ec)) {
      if (p == p.parent_path()) break;
      continue;
    }
    if (!fs::is_directory(p, ec)) {
      throw calib::CalibError("cannot save " + what + " " + path + ": " + p.string() +
                              " is a file, not a directory; give a directory");
    }
    break;
  }
  if (!dir.empty()) fs::create_directories(dir, ec);
  if (ec) {
    throw calib::CalibError("cannot save " + what + " " + path + ": cannot create the directory " +
                            dir.string() + ": " + ec.message() +
                            "; give a directory that can be created and written");
  }
  calib::AtomicWriteOptions options;
  options.what = what;
  calib::write_file_atomically(
      path, std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()), options);
}

std::string make_private_temp_dir(const std::string& prefix) {
  std::error_code ec;
  const fs::path base = fs::temp_directory_path(ec);
  if (ec) {
    throw calib::CalibError("no temporary directory: " + ec.message() + "; set TMPDIR");
  }
  std::string pattern = (base / (prefix + "-XXXXXX")).string();
  if (::mkdtemp(pattern.data()) == nullptr) {
    const int err = errno;
    throw calib::CalibError("cannot create a directory in " + base.string() + ": " +
                            std::strerror(err) + "; set TMPDIR to a writable directory");
  }
  return pattern;
}

}  // namespace station::daemon
