// station-sim: synthetic data of the station's rig: target correspondences and rendered scenes.
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <map>
#include <string>

#include <CLI/CLI.hpp>

#include "calib/error.h"
#include "calib/input_file.h"
#include "calib/target.h"
#include "sim/error.h"
#include "sim/render_command.h"
#include "sim/rig_file.h"
#include "sim/synthetic_points.h"

namespace {

int run_points(double noise_px, std::uint64_t seed, const std::string& out,
               const std::string& pixels_out) {
  const auto c = station::sim::observe_target(station::calib::paper_rig(),
                                              station::calib::paper_target(), noise_px, seed);
  station::sim::write_points_csv(out, c);
  if (!pixels_out.empty()) station::sim::write_pixels_csv(pixels_out, c);
  std::printf("wrote %zu correspondences to %s\n", c.world.size(), out.c_str());
  return 0;
}

int render_and_report(const station::sim::RenderRequest& request) {
  const auto report = station::sim::run_render(request);
  for (const auto& f : report.files) std::printf("wrote %s\n", f.c_str());
  if (request.scene == station::sim::SceneKind::kTarget) {
    std::printf("target points seen: left %d, right %d\n", report.left_points, report.right_points);
  } else {
    std::printf("stripe points seen by both cameras: %d over %.1f degrees of lit arc\n",
                report.left_points, report.lit_arc_deg);
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"station-sim: synthetic data of the stereo inspection station"};
  app.set_version_flag("--version", STATION_VERSION);
  app.require_subcommand(1);

  auto* points = app.add_subcommand(
      "points", "Project the paper's two-plane target into the paper's rig, with image noise");
  double noise_px = 0.0;
  // Seeds are read as text: CLI11 would wrap -1 into an unsigned (parse_seed says why).
  std::string points_seed = "1";
  std::string points_out, pixels_out;
  points->add_option("--noise-px", noise_px, "RMS 2D image noise in px (default 0)")
      ->check(CLI::NonNegativeNumber);
  points->add_option("--seed", points_seed, "noise seed, 0 to 2^64 - 1 (default 1)");
  points->add_option("--out", points_out, "X,Y,Z,uL,vL,uR,vR CSV to write")->required();
  points->add_option("--pixels-out", pixels_out, "also write uL,vL,uR,vR (for triangulate)");

  auto* render = app.add_subcommand(
      "render",
      "Render a scene for a rig: left.png, right.png (cylinder: also left_off.png, "
      "right_off.png), truth.json, calib.yaml (target: also target.yaml)");
  station::sim::RenderRequest request;
  const std::map<std::string, station::sim::SceneKind> scenes = {
      {"target", station::sim::SceneKind::kTarget},
      {"cylinder", station::sim::SceneKind::kCylinder}};
  const std::map<std::string, station::calib::TargetFeature> variants = {
      {"dots", station::calib::TargetFeature::kDots},
      {"corners", station::calib::TargetFeature::kCorners}};
  double speckle = 0.0;
  render->add_option("--scene", request.scene, "target or cylinder")
      ->required()
      ->transform(CLI::CheckedTransformer(scenes, CLI::ignore_case));
  render->add_option("--rig", request.rig_path, "rig file (default: the paper rig)")
      ->check(CLI::ExistingFile);
  render->add_option("--variant", request.variant, "target: dots (default) or corners")
      ->transform(CLI::CheckedTransformer(variants, CLI::ignore_case));
  render->add_option("--diameter", request.diameter_mm, "cylinder diameter, mm (default 101.417)")
      ->check(CLI::Range(0.001, 999.0));
  render
      ->add_option("--laser-tilt-deg", request.laser_tilt_deg,
                   "roll of the laser about its central ray, degrees (default 0)")
      ->check(CLI::Range(-60.0, 60.0));
  render
      ->add_option("--speckle", speckle,
                   "contrast of the laser speckle on the stripe (default 0.10; 0: none)")
      ->check(CLI::Range(0.0, 1.0));
  std::string render_seed = "1";
  render->add_option("--seed", render_seed,
                     "seed of speckle and sensor noise, 0 to 2^64 - 1 (default 1)");
  // Text as well, so that an overflowing number gets the same answer as any other wrong one.
  std::string bit_depth;
  render
      ->add_option("--bit-depth", bit_depth,
                   "bit depth of both cameras: 8, 12 or 16 (default: the rig's); above 8 a 16-bit "
                   "PNG holding 0..2^bits - 1")
      ->check(CLI::IsMember({"8", "12", "16"}));
  render
      ->add_option("--noise-scale", request.noise_scale,
                   "scale of shot and read noise (default 1; 0: noise-free, still quantised)")
      ->check(CLI::NonNegativeNumber);
  render->add_option("--out", request.out_dir, "output directory (created)")->required();

  auto* rig = app.add_subcommand("rig", "Write the default rig file (the paper rig), to edit");
  std::string rig_out;
  rig->add_option("--out", rig_out, "rig YAML file to write")->required();

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);
    return code == 0 ? 0 : 2;
  }
  try {
    if (*points) {
      // CLI11's NonNegativeNumber lets a NaN through.
      if (!std::isfinite(noise_px)) {
        throw station::sim::SimError("--noise-px: give a finite number of px >= 0");
      }
      if (!pixels_out.empty() && station::calib::same_file(points_out, pixels_out)) {
        throw station::sim::SimError("--out '" + points_out + "' and --pixels-out '" + pixels_out +
                                     "' name the same file: one would overwrite the other; give "
                                     "them different paths");
      }
      return run_points(noise_px, station::sim::parse_seed(points_seed, "--seed"), points_out,
                        pixels_out);
    }
    if (*render) {
      // count(), not a sentinel value: a NaN must reach run_render's check, not vanish.
      if (render->count("--speckle") > 0) request.speckle_contrast = speckle;
      if (!bit_depth.empty()) request.bit_depth = std::stoi(bit_depth);
      request.seed = station::sim::parse_seed(render_seed, "--seed");
      if (!request.rig_path.empty()) {
        for (const char* name : {"left.png", "right.png", "left_off.png", "right_off.png",
                                 "truth.json", "calib.yaml", "target.yaml"}) {
          const std::string written = request.out_dir + "/" + name;
          if (!station::calib::same_file(request.rig_path, written)) continue;
          throw station::sim::SimError("--rig '" + request.rig_path + "' is the file --out '" +
                                       request.out_dir + "' would write as " + name +
                                       ": rendering would destroy it; give --out another "
                                       "directory");
        }
      }
      return render_and_report(request);
    }
    station::sim::save_rig(rig_out, station::sim::default_rig());
    std::printf("wrote %s\n", rig_out.c_str());
    return 0;
  } catch (const station::calib::CalibError& e) {
    std::fprintf(stderr, "station-sim: %s\n", e.what());
    return 2;
  } catch (const station::sim::SimError& e) {
    std::fprintf(stderr, "station-sim: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "station-sim: unexpected error: %s\n", e.what());
    return 1;
  }
}
