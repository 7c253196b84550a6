// The joint covariance of one camera's calibrated parameters, and a camera moved along a step.
#pragma once

#include <array>
#include <string_view>

#include <Eigen/Core>

#include "calib/camera.h"

namespace station::calib {

struct ParameterStd;  // calib/refine.h

// The parameter order of CameraCovariance and CameraStep, 16 in all:
//   0-4   fx fy skew cx cy                     px
//   5-9   distortion coefficients 0..4         the Camera's own units (not the solver's scaled
//                                              ones): k1 k2 p1 p2 k3 for brown, k1 k2 for paper
//   10-12 rotation, angle-axis of R            rad (R = AngleAxis(r), Xc = R Xw + t)
//   13-15 t                                    mm
// A fixed parameter has a zero row and column; with equal_focal fy is fx (rows 0 and 1 equal:
// fully correlated).
constexpr int kCameraParameterCount = 16;
enum CameraParameterIndex {
  kCovFx = 0,
  kCovFy = 1,
  kCovSkew = 2,
  kCovCx = 3,
  kCovCy = 4,
  kCovDistortion = 5,
  kCovRotation = 10,
  kCovT = 13,
};
using CameraCovariance = Eigen::Matrix<double, kCameraParameterCount, kCameraParameterCount>;
using CameraStep = Eigen::Matrix<double, kCameraParameterCount, 1>;

// The names of the 16 parameters in that order (fx ... dist0 ... r0 ... t2), for messages.
const std::array<std::string_view, kCameraParameterCount>& camera_parameter_names();

// The camera with every parameter moved by the step: intrinsics and distortion added, R =
// AngleAxis(angle_axis(R) + step[10..12]), t + step[13..15].
Camera perturbed(const Camera& camera, const CameraStep& step);

// The standard deviations on the covariance's diagonal, as ParameterStd holds them.
ParameterStd std_from_covariance(const CameraCovariance& covariance);

}  // namespace station::calib
