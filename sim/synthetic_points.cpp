// Synthetic correspondences for calibration demos and tests.
#include "sim/synthetic_points.h"

#include <cmath>
#include <fstream>
#include <random>

#include "calib/error.h"

namespace station::sim {

StereoCorrespondences observe_target(const calib::StereoRig& rig, const calib::Target& target,
                                     double noise_rms_px, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> noise(0.0, noise_rms_px / std::sqrt(2.0));
  StereoCorrespondences c;
  c.world = target.points();
  for (size_t i = 0; i < c.world.size(); ++i) {
    const auto l = rig.left.project(c.world[i]);
    const auto r = rig.right.project(c.world[i]);
    if (!l || !r) {
      throw calib::CalibError("target point " + std::to_string(i) +
                              " does not project into both cameras; check the rig and target");
    }
    c.left.push_back(*l + Eigen::Vector2d(noise(rng), noise(rng)));
    c.right.push_back(*r + Eigen::Vector2d(noise(rng), noise(rng)));
  }
  return c;
}

namespace {

std::ofstream open_or_throw(const std::string& path) {
  std::ofstream out(path);
  if (!out) throw calib::CalibError(path + ": cannot open for writing; check the directory");
  out.precision(17);
  return out;
}

void close_or_throw(std::ofstream& out, const std::string& path) {
  out.close();
  if (!out) throw calib::CalibError(path + ": write failed; check free space");
}

}  // namespace

void write_points_csv(const std::string& path, const StereoCorrespondences& c) {
  std::ofstream out = open_or_throw(path);
  out << "X,Y,Z,uL,vL,uR,vR\n";
  for (size_t i = 0; i < c.world.size(); ++i) {
    out << c.world[i].x() << ',' << c.world[i].y() << ',' << c.world[i].z() << ',' << c.left[i].x()
        << ',' << c.left[i].y() << ',' << c.right[i].x() << ',' << c.right[i].y() << '\n';
  }
  close_or_throw(out, path);
}

void write_pixels_csv(const std::string& path, const StereoCorrespondences& c) {
  std::ofstream out = open_or_throw(path);
  out << "uL,vL,uR,vR\n";
  for (size_t i = 0; i < c.world.size(); ++i) {
    out << c.left[i].x() << ',' << c.left[i].y() << ',' << c.right[i].x() << ',' << c.right[i].y()
        << '\n';
  }
  close_or_throw(out, path);
}

}  // namespace station::sim
