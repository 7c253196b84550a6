// Factoring a projection matrix into intrinsics, rotation and translation (paper sec. 2.3).
#pragma once

#include <Eigen/Core>

#include "calib/camera.h"
#include "calib/dlt.h"

namespace station::calib {

struct Decomposition {
  Intrinsics intrinsics;  // fx, fy > 0, skew kept
  Pose pose;              // det(R) = +1
  Eigen::Vector3d center = Eigen::Vector3d::Zero();  // camera centre in world coordinates
};

// RQ decomposition of P = lambda K [R | t] with the signs fixed so that fx, fy > 0, det R = +1
// and lambda > 0. Not the seed paper's printed steps (sec. 2.3): its fy = (I3 x gamma3) / |I3| is
// zero, since gamma3 = I3 / |I3|.
// Throws CalibError if the left 3x3 block is singular (not a finite camera).
Decomposition decompose_projection(const ProjectionMatrix& P);

}  // namespace station::calib
