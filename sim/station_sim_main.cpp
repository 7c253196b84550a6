// station-sim: synthetic data of the station's rig (for now: target correspondences).
#include <cstdio>
#include <exception>
#include <string>

#include <CLI/CLI.hpp>

#include "calib/error.h"
#include "sim/synthetic_points.h"

int main(int argc, char** argv) {
  CLI::App app{"station-sim: synthetic data of the stereo inspection station"};
  app.set_version_flag("--version", STATION_VERSION);
  app.require_subcommand(1);

  auto* points = app.add_subcommand(
      "points", "Project the paper's two-plane target into the paper's rig, with image noise");
  double noise_px = 0.0;
  std::uint64_t seed = 1;
  std::string out, pixels_out;
  points->add_option("--noise-px", noise_px, "RMS 2D image noise in px (default 0)")
      ->check(CLI::NonNegativeNumber);
  points->add_option("--seed", seed, "noise seed (default 1)");
  points->add_option("--out", out, "X,Y,Z,uL,vL,uR,vR CSV to write")->required();
  points->add_option("--pixels-out", pixels_out, "also write uL,vL,uR,vR (for triangulate)");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);
    return code == 0 ? 0 : 2;
  }
  try {
    const auto c = station::sim::observe_target(station::calib::paper_rig(),
                                                station::calib::paper_target(), noise_px, seed);
    station::sim::write_points_csv(out, c);
    if (!pixels_out.empty()) station::sim::write_pixels_csv(pixels_out, c);
    std::printf("wrote %zu correspondences to %s\n", c.world.size(), out.c_str());
    return 0;
  } catch (const station::calib::CalibError& e) {
    std::fprintf(stderr, "station-sim: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "station-sim: unexpected error: %s\n", e.what());
    return 1;
  }
}
