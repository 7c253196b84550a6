// Station::calibrate: the target captured with the laser off, both cameras calibrated, checked
// against the limits and the current calibration, saved atomically and loaded.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "calib/calib_file.h"
#include "calib/distortion.h"
#include "calib/error.h"
#include "calib/target.h"
#include "calib/target_detect.h"
#include "calib/target_file.h"
#include "calib/triangulate.h"
#include "daemon/log.h"
#include "daemon/report.h"
#include "daemon/station.h"
#include "daemon/station_util.h"
#include "drivers/error.h"
#include "sim/sim_backend.h"

namespace station::daemon {

using detail::compact_utc;
using detail::error_reply;
using detail::format_mm;
using detail::ok_reply;
using detail::sim_station_name;
using nlohmann::json;

namespace {

// The laser plane of the file being replaced, carried into the new calibration: the laser is
// mounted with the cameras, so the sheet stays where it was relative to them, and a point the old
// calibration triangulates at X the new one triangulates at about T X, T the rigid motion that
// best maps the target's points as the old calibration triangulates them onto the same pixels'
// new triangulations (least squares, S. Umeyama, IEEE PAMI 13(4), 1991; Eigen::umeyama). Only
// for a rig that has not moved (the caller checks the target's points,
// calibration.max_change_mm).
calib::LaserPlane carry_laser_plane(const calib::LaserPlane& old,
                                    const std::vector<Eigen::Vector3d>& before,
                                    const std::vector<Eigen::Vector3d>& after) {
  const auto columns = [](const std::vector<Eigen::Vector3d>& v) {
    Eigen::Matrix3Xd m(3, static_cast<Eigen::Index>(v.size()));
    for (std::size_t i = 0; i < v.size(); ++i) m.col(static_cast<Eigen::Index>(i)) = v[i];
    return m;
  };
  const Eigen::Matrix4d T = Eigen::umeyama(columns(before), columns(after), false);
  calib::LaserPlane p = old;
  p.point = T.topLeftCorner<3, 3>() * old.point + T.topRightCorner<3, 1>();
  p.normal = (T.topLeftCorner<3, 3>() * old.normal).normalized();
  Eigen::Index largest;
  p.normal.cwiseAbs().maxCoeff(&largest);
  if (p.normal(largest) < 0.0) p.normal = -p.normal;  // the file's sign rule (calib/laser_plane.h)
  return p;
}

}  // namespace

json Station::calibrate(const Job& job) {
  const bool dry_run = job.args.value("dry_run", false);
  const bool force = job.args.value("force", false);
  set_state(StationState::kBusy);  // Triggering paused: the PLC sees busy, not trigger ready.
  const bool sim = config_.cameras.backend == "sim";
  json reply;
  try {
    // The target is seen with the laser off; on the sim backend the rig shows it on request.
    devices_->laser->off();
    if (sim) sim::show_scene(sim_station_name(config_), sim::SceneKind::kTarget);
    drivers::StereoPair pair;
    std::string capture_error;
    for (int attempt = 0; attempt < 3; ++attempt) {
      try {
        devices_->stereo->capture();  // The first frame may still show the part.
        pair = devices_->stereo->capture();
        capture_error.clear();
        break;
      } catch (const drivers::DeviceError& e) {
        capture_error = e.what();
      }
    }
    if (sim) sim::show_scene(sim_station_name(config_), sim::SceneKind::kCylinder);
    if (!capture_error.empty()) throw std::runtime_error("capturing the target: " + capture_error);
    notifier_.watchdog();
    // SIGTERM must end stationd within seconds: a calibration in progress is abandoned.
    const auto abandon_if_stopping = [this] {
      std::lock_guard lock(mutex_);
      if (stop_) throw std::runtime_error("stationd is stopping");
    };
    abandon_if_stopping();

    const calib::Target target = config_.calibration.target_file.empty()
                                     ? calib::paper_target(calib::TargetFeature::kDots)
                                     : calib::load_target(config_.calibration.target_file);
    calib::RefineOptions options;
    const auto model = calib::parse_distortion_model(config_.calibration.model);
    options.model = model ? *model : calib::DistortionModel::kPaper;
    options.terms = calib::default_terms(options.model);
    const std::string report_dir = (std::filesystem::path(config_.calibration.report_dir) /
                                    compact_utc(std::chrono::system_clock::now()))
                                       .string();
    std::filesystem::create_directories(report_dir);
    calib::StereoImageCalibration s;
    try {
      s = calib::calibrate_from_images(pair.left.image, pair.right.image, target, options);
    } catch (const calib::TargetDetectionError& e) {
      std::string where;
      if (!e.overlay().empty()) {
        const std::string path = report_dir + "/detection.png";
        calib::save_overlay(path, e.overlay());
        where = "; what was found is drawn in " + path;
      }
      throw std::runtime_error(std::string(e.what()) + where);
    }
    notifier_.watchdog();
    const std::string left_overlay = report_dir + "/left_overlay.png";
    const std::string right_overlay = report_dir + "/right_overlay.png";
    calib::save_overlay(left_overlay, calib::draw_detection_overlay(pair.left.image, s.left, target,
                                                                    s.stereo.left.camera, 100.0));
    calib::save_overlay(right_overlay,
                        calib::draw_detection_overlay(pair.right.image, s.right, target,
                                                      s.stereo.right.camera, 100.0));

    // The checks: how well each camera fits, and how far the new calibration moves the target's
    // points from where the current one puts them.
    std::vector<std::string> problems;
    const double max_rms = config_.calibration.max_rms_px;
    for (const calib::CameraCalibration* c : {&s.stereo.left, &s.stereo.right}) {
      if (!(c->rms_px <= max_rms)) {
        problems.push_back(c->camera.name + " camera RMS " + format_mm(c->rms_px, 3) +
                           " px is above calibration.max_rms_px " + format_mm(max_rms, 3));
      }
    }
    std::optional<double> change_mm;
    // The target's points as both calibrations triangulate them (columns), for the laser plane.
    std::vector<Eigen::Vector3d> points_before, points_after;
    if (left_camera_ && right_camera_) {
      const calib::Point2List lp = s.left.image();
      const calib::Point2List rp = s.right.image();
      double worst = 0.0;
      for (std::size_t i = 0; i < lp.size() && i < rp.size(); ++i) {
        const auto before = calib::triangulate(*left_camera_, *right_camera_, lp[i], rp[i]);
        const auto after =
            calib::triangulate(s.stereo.left.camera, s.stereo.right.camera, lp[i], rp[i]);
        if (before.valid && after.valid) {
          worst = std::max(worst, (before.point - after.point).norm());
          points_before.push_back(before.point);
          points_after.push_back(after.point);
        }
      }
      change_mm = worst;
      if (worst > config_.calibration.max_change_mm && !force) {
        problems.push_back("the target's points move by up to " + format_mm(worst, 3) +
                           " mm against the current calibration, above calibration.max_change_mm " +
                           format_mm(config_.calibration.max_change_mm, 3) +
                           " (was the rig moved? give --force to accept)");
      }
    }

    CalibrationReport report;
    report.points_file = "stationd capture";
    report.line_numbers = s.ids;
    report.point_key = "id";
    report.options = options;
    report.target_id = target.id;
    report.cameras = {s.stereo.left, s.stereo.right};
    report.rig = s.stereo.geometry;
    report.epipolar_rms_px = s.stereo.epipolar_rms_px;

    // The laser plane is calibrated offline (`stationctl calibrate --laser`); the target is
    // captured here with the laser off. The current file's plane is kept, moved into the new
    // world frame, when the rig has not moved; otherwise it is dropped and the reply says so.
    calib::CalibrationData data = calib::make_calibration_data(s.stereo, target.id);
    std::string laser_plane_note;
    std::optional<calib::LaserPlane> old_plane;
    try {
      if (left_camera_) old_plane = calib::load_calibration(config_.calibration.file).laser_plane;
    } catch (const calib::CalibError&) {
      // The current file cannot be read again (replaced meanwhile): nothing to carry.
    }
    if (old_plane) {
      if (change_mm && *change_mm <= config_.calibration.max_change_mm &&
          points_before.size() >= 3) {
        data.laser_plane = carry_laser_plane(*old_plane, points_before, points_after);
        laser_plane_note =
            "the laser plane of the previous calibration is kept (the rig has not moved: the "
            "target's points by " +
            format_mm(*change_mm, 3) +
            " mm), moved as the new calibration moves the target's points";
      } else {
        laser_plane_note =
            "the laser plane of the previous calibration is dropped: the rig moved (the target's "
            "points by " +
            format_mm(change_mm.value_or(NAN), 3) +
            " mm); calibrate it again with `stationctl calibrate --images L R --target T --laser "
            "L_ON R_ON`";
      }
    }

    bool saved = false;
    abandon_if_stopping();
    if (problems.empty() && !dry_run) {
      report.saved_to = config_.calibration.file;
      calib::save_calibration(config_.calibration.file, data);
      saved = true;
      load_calibration_file();
      log(Priority::kNotice, "calibration saved to " + config_.calibration.file);
    }
    reply = ok_reply();
    reply["report"] = calibration_json(report);
    reply["saved"] = saved;
    reply["saved_to"] = saved ? config_.calibration.file : std::string();
    reply["dry_run"] = dry_run;
    reply["accepted"] = problems.empty();
    reply["problems"] = problems;
    reply["change_mm"] = change_mm ? json(*change_mm) : json(nullptr);
    reply["points"] = s.ids.size();
    reply["overlays"] = {left_overlay, right_overlay};
    reply["laser_plane"] = laser_plane_note.empty() ? json(nullptr) : json(laser_plane_note);
    if (!laser_plane_note.empty()) log(Priority::kNotice, laser_plane_note);
    if (!problems.empty()) {
      reply["ok"] = false;
      std::string text = "calibration refused, nothing saved: ";
      for (std::size_t i = 0; i < problems.size(); ++i) text += (i ? "; " : "") + problems[i];
      reply["error"] = text;
      log(Priority::kWarning, text);
    }
  } catch (const std::exception& e) {
    if (sim) sim::show_scene(sim_station_name(config_), sim::SceneKind::kCylinder);
    reply = error_reply(std::string("calibration failed, nothing saved: ") + e.what());
    log(Priority::kWarning, reply["error"].get<std::string>());
  }
  set_state(left_camera_ ? StationState::kReady : StationState::kNotCalibrated);
  return reply;
}

}  // namespace station::daemon
