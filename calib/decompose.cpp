// RQ decomposition of a projection matrix.
#include "calib/decompose.h"

#include <cmath>

#include <Eigen/Dense>

#include "calib/error.h"

namespace station::calib {

Decomposition decompose_projection(const ProjectionMatrix& P_in) {
  if (!P_in.allFinite()) throw CalibError("projection matrix has non-finite entries");
  ProjectionMatrix P = P_in;
  Eigen::Matrix3d M = P.leftCols<3>();
  const double det = M.determinant();
  if (!(std::abs(det) > 1e-300) ||
      std::abs(det) < 1e-12 * std::pow(M.norm(), 3.0)) {
    throw CalibError(
        "projection matrix: the left 3x3 block is singular, it is not a finite camera; check the "
        "correspondences");
  }
  // P is defined up to scale; the sign with det(M) > 0 makes lambda > 0 below and points in
  // front of the camera have positive depth (Hartley-Zisserman 6.2.3).
  if (det < 0.0) {
    P = -P;
    M = -M;
  }
  // RQ of M via QR of the row-and-column-reversed transpose.
  Eigen::Matrix3d flip;
  flip << 0, 0, 1, 0, 1, 0, 1, 0, 0;
  const Eigen::HouseholderQR<Eigen::Matrix3d> qr((flip * M).transpose());
  Eigen::Matrix3d Q = qr.householderQ();
  Eigen::Matrix3d Rq = qr.matrixQR().triangularView<Eigen::Upper>();
  Eigen::Matrix3d K = flip * Rq.transpose() * flip;
  Eigen::Matrix3d R = flip * Q.transpose();
  // Positive diagonal of K; R absorbs the signs.
  for (int i = 0; i < 3; ++i) {
    if (K(i, i) < 0.0) {
      K.col(i) *= -1.0;
      R.row(i) *= -1.0;
    }
  }
  const double lambda = K(2, 2);
  K /= lambda;
  if (R.determinant() < 0.0) {
    // Cannot happen for det(M) > 0 with a positive diagonal; guard against rounding.
    throw CalibError("projection matrix decomposition gave a reflection; check the data");
  }
  Decomposition d;
  d.intrinsics = Intrinsics::from_matrix(K);
  d.pose.R = R;
  d.pose.t = K.inverse() * P.col(3) / lambda;
  d.center = d.pose.center();
  return d;
}

}  // namespace station::calib
