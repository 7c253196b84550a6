// The simulated rig: two calibrated cameras with their sensors, and its YAML file.
#pragma once

#include <string>

#include "calib/camera.h"
#include "calib/paper_rig.h"
#include "sim/sensor.h"

namespace station::sim {

struct SimCamera {
  calib::Camera camera;  // image size, intrinsics, distortion, world-to-camera pose
  SensorModel sensor;
};

struct SimRig {
  std::string id = "paper-rig";
  SimCamera left;
  SimCamera right;

  calib::StereoRig stereo() const { return {left.camera, right.camera}; }
};

// The product's reference rig: calib::paper_rig() (1280 x 1024, `paper` distortion) with the
// default SensorModel (8-bit mono, 10 000 e- full well mapped to 255, 2 DN read noise, PSF sigma
// 0.7 px, 1000 us).
SimRig default_rig();

// File layout (YAML through cv::FileStorage; every field required). Each camera map uses the keys
// of the calibration file (calib/calib_file.cpp), plus the sensor's:
//   format: stationd-sim-rig
//   format_version: 1
//   id: paper-rig
//   left:                             and the same for right
//      image_size: [ 1280, 1024 ]     width, height
//      distortion_model: paper        paper | brown | none
//      camera_matrix: !!opencv-matrix 3x3: fx skew cx / 0 fy cy / 0 0 1
//      distortion_coefficients: !!opencv-matrix   1xN: paper N=2 (k1 k2), brown N=5
//                                     (k1 k2 p1 p2 k3), none N=5 zeros
//      R: !!opencv-matrix             3x3 world to camera, Xc = R Xw + t
//      t: !!opencv-matrix             3x1, mm
//      bit_depth: 8                   8, 10, 12, 14 or 16
//      exposure_us: 1000.
//      full_well_e: 10000.
//      read_noise_dn: 2.
//      psf_sigma_px: 0.7
//      gain: 1.
void save_rig(const std::string& path, const SimRig& rig);

// Reads and validates every field; throws SimError naming the file and the field for a missing
// file or one that is not a regular file (a directory, a FIFO), a file over 1 MiB, an empty or
// binary file, bad YAML, a key given twice, an integer out of range, a missing field, a wrong type
// or size, a non-finite number, an R that is not a rotation, a camera matrix that is not upper
// triangular with fx, fy > 0, an unknown distortion model, a wrong number of coefficients, an image
// size < 1, a bit depth other than 8, 10, 12, 14 or 16, an exposure, full well or gain <= 0, a read
// noise < 0 or a PSF sigma outside [0, 20] px.
SimRig load_rig(const std::string& path);

// The checks of load_rig for a rig built in code; `where` names it in the messages.
void validate_rig(const SimRig& rig, const std::string& where);

}  // namespace station::sim
