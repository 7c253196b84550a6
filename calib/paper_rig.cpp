// Published parameters of the seed paper's rig (seed paper sec. 4.1, with the corrected right R).
#include "calib/paper_rig.h"

#include <Eigen/Dense>

namespace station::calib {

Eigen::Matrix3d nearest_rotation(const Eigen::Matrix3d& M) {
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  D(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0;
  return svd.matrixU() * D * svd.matrixV().transpose();
}

StereoRig paper_rig() {
  StereoRig rig;
  Camera& l = rig.left;
  l.name = "left";
  l.image_size = {1280, 1024};
  l.intrinsics = {1670.8614, 1675.5853, -2.8913, 645.8673, 504.2020};
  l.model = DistortionModel::kPaper;
  l.dist = {-1.3228e-9, 2.2160e-9, 0, 0, 0};
  Eigen::Matrix3d Rl;
  Rl << 0.1357, 0.9866, 0.0908, 0.5633, -0.0014, -0.8263, -0.8150, 0.1633, -0.5559;
  l.pose.R = nearest_rotation(Rl);
  l.pose.t = {-137.5283, 14.8007, 589.8045};

  Camera& r = rig.right;
  r.name = "right";
  r.image_size = {1280, 1024};
  r.intrinsics = {1673.2659, 1678.2689, -1.4853, 576.4805, 542.6358};
  r.model = DistortionModel::kPaper;
  r.dist = {-2.0815e-9, 1.7977e-9, 0, 0, 0};
  Eigen::Matrix3d Rr;  // r6 = -0.8163: the printed +0.8163 is not a rotation (errata)
  Rr << -0.1540, 0.9795, -0.1293, 0.5774, -0.0170, -0.8163, -0.8018, -0.2004, -0.5630;
  r.pose.R = nearest_rotation(Rr);
  r.pose.t = {-127.0538, 11.9658, 622.4112};
  return rig;
}

}  // namespace station::calib
