// The seed paper's stereo rig (sec. 4, with the corrected right R), the product's reference rig.
#pragma once

#include "calib/camera.h"

namespace station::calib {

struct StereoRig {
  Camera left;
  Camera right;
};

// 1280 x 1024 cameras with the published refined parameters and `paper` distortion. The printed
// rotations carry four decimals; they are projected onto the nearest rotation so that the rig is
// exactly rigid.
StereoRig paper_rig();

// Nearest rotation matrix (Frobenius norm) to a 3x3 matrix, by SVD.
Eigen::Matrix3d nearest_rotation(const Eigen::Matrix3d& M);

}  // namespace station::calib
