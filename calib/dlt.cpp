// DLT estimation: the paper's m12 = 1 least squares and the Hartley-normalised SVD.
#include "calib/dlt.h"

#include <algorithm>
#include <cmath>
#include <sstream>

#include <Eigen/Dense>

#include "calib/error.h"
#include "calib/normalize.h"

namespace station::calib {

namespace {

std::string point_text(const Eigen::Vector3d& p) {
  std::ostringstream os;
  os << "(" << p.x() << ", " << p.y() << ", " << p.z() << ")";
  return os.str();
}

}  // namespace

void validate_correspondences(const Point3List& world, const Point2List& image, const char* what) {
  if (world.size() != image.size()) {
    std::ostringstream os;
    os << what << ": " << world.size() << " world points but " << image.size()
       << " image points; give one image point for every world point";
    throw CalibError(os.str());
  }
  if (world.size() < 6) {
    std::ostringstream os;
    os << what << ": " << world.size()
       << " correspondences, a camera needs at least 6 non-coplanar points (11 unknowns); add "
          "points";
    throw CalibError(os.str());
  }
  for (size_t i = 0; i < world.size(); ++i) {
    if (!world[i].allFinite() || !image[i].allFinite()) {
      std::ostringstream os;
      os << what << ": point " << i << " has a non-finite coordinate; remove or fix it";
      throw CalibError(os.str());
    }
  }
  // Duplicates: sort indices by coordinates and compare neighbours.
  std::vector<size_t> order(world.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return std::lexicographical_compare(world[a].data(), world[a].data() + 3, world[b].data(),
                                        world[b].data() + 3);
  });
  for (size_t k = 1; k < order.size(); ++k) {
    if (world[order[k]] == world[order[k - 1]]) {
      std::ostringstream os;
      os << what << ": points " << std::min(order[k], order[k - 1]) << " and "
         << std::max(order[k], order[k - 1]) << " have the same world coordinates "
         << point_text(world[order[k]]) << "; each target point may appear once";
      throw CalibError(os.str());
    }
  }
  // Rank of the centred cloud.
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& p : world) mean += p;
  mean /= static_cast<double>(world.size());
  Eigen::MatrixXd A(world.size(), 3);
  for (size_t i = 0; i < world.size(); ++i) A.row(i) = (world[i] - mean).transpose();
  const Eigen::Vector3d sv = Eigen::JacobiSVD<Eigen::MatrixXd>(A).singularValues();
  if (!(sv(0) > 0.0) || sv(1) < kDegeneracyTolerance * sv(0)) {
    std::ostringstream os;
    os << what << ": the world points are collinear (singular values " << sv.transpose()
       << ", tolerance " << kDegeneracyTolerance
       << " of the largest); use a 3D target with points on two planes";
    throw CalibError(os.str());
  }
  if (sv(2) < kDegeneracyTolerance * sv(0)) {
    std::ostringstream os;
    os << what << ": the world points are coplanar (singular values " << sv.transpose()
       << ", tolerance " << kDegeneracyTolerance
       << " of the largest); a single-image DLT needs a 3D target with points on two planes";
    throw CalibError(os.str());
  }
}

ProjectionMatrix estimate_projection_dlt(const Point3List& world, const Point2List& image,
                                         DltMethod method) {
  validate_correspondences(world, image);
  const auto n = static_cast<Eigen::Index>(world.size());
  ProjectionMatrix P;
  if (method == DltMethod::kPaper) {
    // Paper eq. (6): m12 = 1, 2n equations in m1..m11, least squares.
    Eigen::MatrixXd A = Eigen::MatrixXd::Zero(2 * n, 11);
    Eigen::VectorXd b(2 * n);
    for (Eigen::Index i = 0; i < n; ++i) {
      const Eigen::Vector3d& X = world[i];
      const double u = image[i].x(), v = image[i].y();
      A.row(2 * i) << X.x(), X.y(), X.z(), 1, 0, 0, 0, 0, -u * X.x(), -u * X.y(), -u * X.z();
      A.row(2 * i + 1) << 0, 0, 0, 0, X.x(), X.y(), X.z(), 1, -v * X.x(), -v * X.y(), -v * X.z();
      b(2 * i) = u;
      b(2 * i + 1) = v;
    }
    Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(A);
    // Column scales differ by the coordinate magnitudes: judge rank relative to the largest pivot.
    qr.setThreshold(1e-12);
    if (qr.rank() < 11) {
      throw CalibError(
          "DLT (paper, m12 = 1): the system is singular, the world origin lies near the camera's "
          "principal plane; use the normalised DLT (the default)");
    }
    const Eigen::VectorXd m = qr.solve(b);
    P << m(0), m(1), m(2), m(3), m(4), m(5), m(6), m(7), m(8), m(9), m(10), 1.0;
    if (!P.allFinite()) throw CalibError("DLT (paper, m12 = 1): no finite solution");
    return P;
  }
  // Hartley-Zisserman alg. 7.1: normalise, solve A m = 0 with |m| = 1 by SVD, denormalise.
  const Eigen::Matrix4d T = normalization<3>(world, Spread::kMeanDistance, std::sqrt(3.0)).matrix();
  const Eigen::Matrix3d U = normalization<2>(image, Spread::kMeanDistance, std::sqrt(2.0)).matrix();
  Eigen::MatrixXd A(2 * n, 12);
  for (Eigen::Index i = 0; i < n; ++i) {
    const Eigen::Vector4d X = T * world[i].homogeneous();
    const Eigen::Vector3d x = U * image[i].homogeneous();
    A.row(2 * i) << X.transpose(), Eigen::RowVector4d::Zero(), -x.x() * X.transpose();
    A.row(2 * i + 1) << Eigen::RowVector4d::Zero(), X.transpose(), -x.y() * X.transpose();
  }
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeFullV);
  const Eigen::VectorXd m = svd.matrixV().col(11);
  ProjectionMatrix Pn;
  Pn << m.segment<4>(0).transpose(), m.segment<4>(4).transpose(), m.segment<4>(8).transpose();
  P = U.inverse() * Pn * T;
  P /= P.norm();
  return P;
}

}  // namespace station::calib
