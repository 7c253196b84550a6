// `station-sim render`: scene set-up, rendering of both cameras, images, truth and calibration.
#include "sim/render_command.h"

#include <charconv>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <system_error>

#include <opencv2/imgcodecs.hpp>

#include "calib/calib_file.h"
#include "calib/stereo.h"
#include "calib/target_file.h"
#include "sim/camera_rays.h"
#include "sim/error.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/scene_target.h"
#include "sim/seed.h"
#include "sim/truth.h"

#ifndef STATION_VERSION
#define STATION_VERSION "0.0.0-unknown"
#endif

namespace station::sim {

namespace {

namespace fs = std::filesystem;

constexpr double kMaxTiltDeg = 60.0;

void validate(const RenderRequest& r) {
  if (r.out_dir.empty()) throw SimError("--out: give the output directory");
  if (!(r.diameter_mm > 0.0 && r.diameter_mm < 1000.0)) {
    throw SimError("--diameter: must be in (0, 1000) mm");
  }
  if (!(std::abs(r.laser_tilt_deg) <= kMaxTiltDeg)) {
    throw SimError("--laser-tilt-deg: must be within +-60 degrees");
  }
  if (!(r.noise_scale >= 0.0 && std::isfinite(r.noise_scale))) {
    throw SimError("--noise-scale: must be a finite number >= 0");
  }
  if (r.speckle_contrast && !(*r.speckle_contrast >= 0.0 && *r.speckle_contrast <= 1.0)) {
    throw SimError("--speckle: must be in [0, 1]");
  }
  if (r.bit_depth && *r.bit_depth != 8 && *r.bit_depth != 12 && *r.bit_depth != 16) {
    throw SimError("--bit-depth " + std::to_string(*r.bit_depth) + ": give 8, 12 or 16");
  }
}

void write_png(const std::string& path, const cv::Mat& image, RenderReport* report) {
  bool ok = false;
  try {
    ok = cv::imwrite(path, image);
  } catch (const cv::Exception& e) {
    throw SimError(path + ": cannot write the image: " + e.msg);
  }
  if (!ok) throw SimError(path + ": cannot write the image; check the directory and free space");
  report->files.push_back(path);
}

void write_json(const std::string& path, const nlohmann::json& j, RenderReport* report) {
  std::ofstream out(path);
  out << j.dump(1) << '\n';
  out.close();
  if (!out) throw SimError(path + ": cannot write; check the directory and free space");
  report->files.push_back(path);
}

// The rig's true calibration: what a perfect `stationctl calibrate` would find.
void write_calibration(const std::string& path, const SimRig& rig, const std::string& target_id,
                       int n_points, RenderReport* report) {
  calib::CalibrationData data;
  for (const SimCamera* c : {&rig.left, &rig.right}) {
    calib::CameraRecord record;
    record.camera = c->camera;
    record.rms_px = 0.0;
    record.n_points = n_points;
    data.cameras.push_back(record);
  }
  data.cameras[0].camera.name = "left";
  data.cameras[1].camera.name = "right";
  data.rig = calib::rig_geometry(rig.left.camera, rig.right.camera);
  data.epipolar_rms_px = 0.0;
  data.target_id = target_id;
  data.software_version = STATION_VERSION;
  calib::save_calibration(path, data);
  report->files.push_back(path);
}

nlohmann::json noise_json(const SimRig& rig, double noise_scale) {
  return {{"noise_scale", noise_scale},
          {"model",
           "electrons = radiance_e_per_us * exposure_us, clipped to full_well_e; shot noise "
           "Poisson in electrons (Gaussian of equal variance above 30 e-); DN = electrons * "
           "dn_per_electron + Gaussian read noise of read_noise_dn; rounded and clipped to "
           "[0, 2^bit_depth - 1]; shot and read noise scaled by noise_scale"},
          {"left", to_json(rig.left.sensor)},
          {"right", to_json(rig.right.sensor)}};
}

}  // namespace

RenderReport run_render(const RenderRequest& request) {
  validate(request);
  SimRig rig = request.rig_path.empty() ? default_rig() : load_rig(request.rig_path);
  if (request.bit_depth) {
    rig.left.sensor = with_bit_depth(rig.left.sensor, *request.bit_depth);
    rig.right.sensor = with_bit_depth(rig.right.sensor, *request.bit_depth);
  }
  std::error_code ec;
  fs::create_directories(request.out_dir, ec);
  if (ec || !fs::is_directory(request.out_dir)) {
    throw SimError(request.out_dir + ": cannot create the output directory: " +
                   (ec ? ec.message() : std::string("not a directory")));
  }
  const fs::path dir(request.out_dir);
  const auto file = [&](const char* name) { return (dir / name).string(); };

  RenderReport report;
  nlohmann::json truth = {{"format", "stationd-sim-truth"},
                          {"format_version", 1},
                          {"software_version", STATION_VERSION},
                          {"seed", request.seed},
                          {"pixel_convention",
                           "OpenCV: pixel (x, y) is centred on image point (x, y); (0, 0) is "
                           "the centre of the top-left pixel"},
                          {"rig", to_json(rig)},
                          {"noise", noise_json(rig, request.noise_scale)}};

  const SimCamera* cams[2] = {&rig.left, &rig.right};
  const char* names[2] = {"left", "right"};
  std::unique_ptr<Scene> scene;
  std::string target_id;
  int n_points = 0;
  if (request.scene == SceneKind::kTarget) {
    const calib::Target target = calib::paper_target(request.variant);
    auto target_scene = std::make_unique<TargetScene>(target);
    const auto points = target_truth(rig, *target_scene);
    for (const auto& p : points) {
      report.left_points += p.left ? 1 : 0;
      report.right_points += p.right ? 1 : 0;
    }
    n_points = target.point_count();
    target_id = target.id;
    const TargetLook& look = target_scene->look();
    truth["scene"] = "target";
    truth["target"] = {{"id", target.id},
                       {"feature", std::string(calib::to_string(target.feature))},
                       {"dot_diameter_mm", target.dot_diameter_mm},
                       {"file", "target.yaml"},
                       {"look", "black features on a white plate"},
                       {"radiance_e_per_us",
                        {{"white", look.white_e_per_us},
                         {"black", look.black_e_per_us},
                         {"background", look.background_e_per_us}}}};
    truth["points"] = to_json(points, target.feature == calib::TargetFeature::kDots);
    truth["images"] = {{"left", "left.png"}, {"right", "right.png"}};
    scene = std::move(target_scene);
  } else {
    CylinderSceneParams params =
        default_cylinder_scene(request.diameter_mm, request.laser_tilt_deg);
    if (request.speckle_contrast) params.laser.speckle_contrast = *request.speckle_contrast;
    auto cylinder = std::make_unique<CylinderScene>(params);
    const StripeTruth stripe = stripe_truth(rig, *cylinder);
    report.left_points = report.right_points = static_cast<int>(stripe.points.size());
    report.lit_arc_deg = stripe.lit_arc_deg;
    target_id = "station-sim ground truth";
    truth["scene"] = "cylinder";
    truth.update(to_json(cylinder->params()));
    truth.update(to_json(stripe));
    truth["images"] = {{"left", "left.png"},
                       {"right", "right.png"},
                       {"left_off", "left_off.png"},
                       {"right_off", "right_off.png"}};
    scene = std::move(cylinder);
  }

  for (int k = 0; k < 2; ++k) {
    const std::string name = names[k];
    const CameraRays rays(cams[k]->camera);
    const RenderedScene clean =
        render_clean(rays, cams[k]->sensor, *scene, derive_seed(request.seed, "speckle/" + name));
    ExposeOptions options;
    options.noise_scale = request.noise_scale;
    write_png(file((name + ".png").c_str()),
              expose(clean, derive_seed(request.seed, "noise/" + name), options), &report);
    if (request.scene == SceneKind::kCylinder) {
      options.laser_on = false;
      write_png(file((name + "_off.png").c_str()),
                expose(clean, derive_seed(request.seed, "noise/" + name + "_off"), options),
                &report);
    }
  }
  if (request.scene == SceneKind::kTarget) {
    calib::save_target(file("target.yaml"), calib::paper_target(request.variant));
    report.files.push_back(file("target.yaml"));
  }
  write_calibration(file("calib.yaml"), rig, target_id, n_points, &report);
  write_json(file("truth.json"), truth, &report);
  return report;
}

std::uint64_t parse_seed(const std::string& text, const std::string& option) {
  std::uint64_t value = 0;
  const char* first = text.data();
  const char* last = text.data() + text.size();
  // from_chars takes no sign for an unsigned type, no spaces and no base prefix.
  const auto [end, ec] = std::from_chars(first, last, value);
  if (text.empty() || ec != std::errc() || end != last) {
    const bool too_big = ec == std::errc::result_out_of_range;
    throw SimError(option + " '" + text +
                   "': " + (too_big ? "more than 64 bits; " : "not a whole number; ") +
                   "give a seed from 0 to 18446744073709551615");
  }
  return value;
}

}  // namespace station::sim
