// Synthetic correspondences: a target seen by a rig, with seeded image noise.
#pragma once

#include <cstdint>
#include <string>

#include "calib/dlt.h"
#include "calib/paper_rig.h"
#include "calib/target.h"

namespace station::sim {

struct StereoCorrespondences {
  calib::Point3List world;
  calib::Point2List left;
  calib::Point2List right;
};

// Projects every target point into both cameras and adds isotropic Gaussian noise whose 2D RMS
// displacement is noise_rms_px (noise_rms_px / sqrt(2) per coordinate). Throws CalibError if a
// point does not project into a camera.
StereoCorrespondences observe_target(const calib::StereoRig& rig, const calib::Target& target,
                                     double noise_rms_px, std::uint64_t seed);

// Writes X,Y,Z,uL,vL,uR,vR with a header line (the format of `stationctl calibrate --points`).
void write_points_csv(const std::string& path, const StereoCorrespondences& c);
// Writes uL,vL,uR,vR with a header line (the format of `stationctl triangulate --points`).
void write_pixels_csv(const std::string& path, const StereoCorrespondences& c);

}  // namespace station::sim
