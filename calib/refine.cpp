// Ceres refinement of intrinsics, distortion and pose, with covariance and outlier report.
#include "calib/refine.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include "calib/decompose.h"
#include "calib/error.h"

namespace station::calib {

std::optional<LossKind> parse_loss(std::string_view name) {
  if (name == "none") return LossKind::kNone;
  if (name == "huber") return LossKind::kHuber;
  if (name == "cauchy") return LossKind::kCauchy;
  return std::nullopt;
}

std::string_view to_string(LossKind loss) {
  switch (loss) {
    case LossKind::kNone:
      return "none";
    case LossKind::kHuber:
      return "huber";
    case LossKind::kCauchy:
      return "cauchy";
  }
  return "none";
}

namespace {

// Reprojection residual of one world point (Ceres examples, snavely_reprojection_error.h).
struct ReprojectionError {
  ReprojectionError(const Eigen::Vector3d& X, const Eigen::Vector2d& observed,
                    DistortionModel model, bool equal_focal)
      : X_(X),
        observed_(observed),
        model_(model),
        // The solver's coefficients are the model's over its solve scale (DistortionModelInfo).
        terms_(distortion_info(model).size),
        scale_(distortion_info(model).solve_scale),
        equal_focal_(equal_focal) {}

  template <typename T>
  bool operator()(const T* intr, const T* dist, const T* rotation, const T* t, T* residual) const {
    const T Xw[3] = {T(X_.x()), T(X_.y()), T(X_.z())};
    T pc[3];
    ceres::AngleAxisRotatePoint(rotation, Xw, pc);
    pc[0] += t[0];
    pc[1] += t[1];
    pc[2] += t[2];
    const T k[kIntrinsicCount] = {intr[kFx], equal_focal_ ? intr[kFx] : intr[kFy], intr[kSkew],
                                  intr[kCx], intr[kCy]};
    T d[5] = {dist[0], dist[1], dist[2], dist[3], dist[4]};
    if (scale_ != 1.0) {
      for (int i = 0; i < terms_; ++i) d[i] *= T(scale_);
    }
    T u, v;
    if (!camera_to_pixel(model_, k, d, pc, &u, &v)) return false;
    residual[0] = u - T(observed_.x());
    residual[1] = v - T(observed_.y());
    return true;
  }

  static ceres::CostFunction* Create(const Eigen::Vector3d& X, const Eigen::Vector2d& observed,
                                     DistortionModel model, bool equal_focal) {
    return new ceres::AutoDiffCostFunction<ReprojectionError, 2, kIntrinsicCount, 5, 3, 3>(
        new ReprojectionError(X, observed, model, equal_focal));
  }

  Eigen::Vector3d X_;
  Eigen::Vector2d observed_;
  DistortionModel model_;
  int terms_;
  double scale_;
  bool equal_focal_;
};

// Indices (into the 5-vector) of the distortion terms the options leave free.
std::vector<int> free_distortion_indices(const RefineOptions& options) {
  const auto names = distortion_term_names(options.model);
  std::vector<int> free;
  for (const auto& term : options.terms) {
    const auto it = std::find(names.begin(), names.end(), term);
    free.push_back(static_cast<int>(it - names.begin()));
  }
  std::sort(free.begin(), free.end());
  return free;
}

}  // namespace

std::vector<std::string> default_terms(DistortionModel model) {
  std::vector<std::string> terms = distortion_term_names(model);
  terms.resize(distortion_info(model).default_terms);
  return terms;
}

void validate_options(const RefineOptions& options) {
  const auto names = distortion_term_names(options.model);
  std::vector<std::string> seen;
  for (const auto& term : options.terms) {
    if (std::find(names.begin(), names.end(), term) == names.end()) {
      std::ostringstream os;
      os << "distortion term '" << term << "' does not exist in the '" << to_string(options.model)
         << "' model; ";
      if (names.empty()) {
        os << "the model has no terms, give none";
      } else {
        os << "choose from";
        for (const auto& n : names) os << " " << n;
      }
      throw CalibError(os.str());
    }
    if (std::find(seen.begin(), seen.end(), term) != seen.end()) {
      throw CalibError("distortion term '" + term + "' is given twice; name each term once");
    }
    seen.push_back(term);
  }
  if (!(options.loss_scale_px > 0.0) || !std::isfinite(options.loss_scale_px)) {
    throw CalibError("robust loss scale must be a positive number of pixels");
  }
  if (options.max_iterations < 1) throw CalibError("max iterations must be at least 1");
  if (!(options.outlier_sigma > 0.0)) throw CalibError("outlier threshold must be positive");
}

CameraCalibration refine_camera(const Camera& initial, const Point3List& world,
                                const Point2List& image, const RefineOptions& options) {
  validate_options(options);
  validate_correspondences(world, image, initial.name.c_str());

  auto intr = initial.intrinsics.as_array();
  DistortionCoeffs dist{};
  const std::vector<int> free_dist = free_distortion_indices(options);
  const double dist_scale = distortion_info(options.model).solve_scale;
  if (initial.model == options.model) {
    for (int i : free_dist) dist[i] = initial.dist[i] / dist_scale;
  }
  if (options.fix_skew) intr[kSkew] = 0.0;
  if (options.equal_focal) intr[kFy] = intr[kFx] = 0.5 * (intr[kFx] + intr[kFy]);
  Eigen::Vector3d rotation;
  ceres::RotationMatrixToAngleAxis(ceres::ColumnMajorAdapter3x3(initial.pose.R.data()),
                                   rotation.data());
  Eigen::Vector3d t = initial.pose.t;

  ceres::Problem problem;
  ceres::LossFunction* loss = nullptr;
  for (size_t i = 0; i < world.size(); ++i) {
    if (options.loss == LossKind::kHuber) loss = new ceres::HuberLoss(options.loss_scale_px);
    if (options.loss == LossKind::kCauchy) loss = new ceres::CauchyLoss(options.loss_scale_px);
    problem.AddResidualBlock(
        ReprojectionError::Create(world[i], image[i], options.model, options.equal_focal), loss,
        intr.data(), dist.data(), rotation.data(), t.data());
  }

  std::vector<int> fixed_intr;
  if (options.equal_focal) fixed_intr.push_back(kFy);
  if (options.fix_skew) fixed_intr.push_back(kSkew);
  if (options.fix_principal_point) {
    fixed_intr.push_back(kCx);
    fixed_intr.push_back(kCy);
  }
  if (!fixed_intr.empty()) {
    problem.SetManifold(intr.data(), new ceres::SubsetManifold(kIntrinsicCount, fixed_intr));
  }
  std::vector<int> fixed_dist;
  for (int i = 0; i < 5; ++i) {
    if (std::find(free_dist.begin(), free_dist.end(), i) == free_dist.end())
      fixed_dist.push_back(i);
  }
  const bool dist_constant = free_dist.empty();
  if (dist_constant) {
    problem.SetParameterBlockConstant(dist.data());
  } else if (!fixed_dist.empty()) {
    problem.SetManifold(dist.data(), new ceres::SubsetManifold(5, fixed_dist));
  }

  ceres::Solver::Options solver_options;
  solver_options.linear_solver_type = ceres::DENSE_QR;
  solver_options.max_num_iterations = options.max_iterations;
  solver_options.function_tolerance = 1e-15;
  solver_options.gradient_tolerance = 1e-15;
  solver_options.parameter_tolerance = 1e-14;
  solver_options.num_threads = 1;
  solver_options.logging_type = ceres::SILENT;
  ceres::Solver::Summary summary;
  ceres::Solve(solver_options, &problem, &summary);
  if (!summary.IsSolutionUsable()) {
    throw CalibError(initial.name + ": refinement failed (" + summary.message +
                     "); check the correspondences and the distortion model");
  }

  CameraCalibration result;
  result.initial = initial;
  result.iterations = static_cast<int>(summary.iterations.size());
  result.converged = summary.termination_type == ceres::CONVERGENCE;
  if (options.equal_focal) intr[kFy] = intr[kFx];
  Camera& cam = result.camera;
  cam.name = initial.name;
  cam.image_size = initial.image_size;
  cam.intrinsics = Intrinsics{intr[kFx], intr[kFy], intr[kSkew], intr[kCx], intr[kCy]};
  cam.model = options.model;
  for (int i = 0; i < 5; ++i) cam.dist[i] = dist[i] * dist_scale;
  ceres::AngleAxisToRotationMatrix(rotation.data(),
                                   ceres::ColumnMajorAdapter3x3(cam.pose.R.data()));
  cam.pose.t = t;

  // Residuals, RMS and the per-coordinate sigma.
  const int n = static_cast<int>(world.size());
  result.n_points = n;
  result.n_parameters = 6 + kIntrinsicCount - static_cast<int>(fixed_intr.size()) +
                        static_cast<int>(free_dist.size());
  double ssr = 0.0;
  result.residuals.resize(n);
  for (int i = 0; i < n; ++i) {
    const auto p = cam.project(world[i]);
    if (!p) {
      throw CalibError(cam.name + ": point " + std::to_string(i) +
                       " does not project after refinement (behind the camera or outside the "
                       "distortion model's range); check that point");
    }
    result.residuals[i] = *p - image[i];
    ssr += result.residuals[i].squaredNorm();
  }
  result.rms_px = std::sqrt(ssr / n);
  const int dof = 2 * n - result.n_parameters;
  result.sigma_px = dof > 0 ? std::sqrt(ssr / dof) : std::numeric_limits<double>::quiet_NaN();

  // Outliers against a robust RMS (from the median residual length, Rayleigh-distributed for
  // Gaussian noise: median = sigma sqrt(2 ln 2), RMS = sigma sqrt(2)), so that the outliers
  // themselves do not hide by inflating the threshold.
  std::vector<double> lengths(n);
  for (int i = 0; i < n; ++i) lengths[i] = result.residuals[i].norm();
  std::vector<double> sorted = lengths;
  std::nth_element(sorted.begin(), sorted.begin() + n / 2, sorted.end());
  const double robust_rms = sorted[n / 2] / std::sqrt(std::log(2.0));
  for (int i = 0; i < n; ++i) {
    if (lengths[i] > options.outlier_sigma * robust_rms && lengths[i] > 1e-9) {
      result.outliers.push_back(i);
    }
  }

  // Covariance of the parameters, scaled by the residual variance: every pair of blocks, so that
  // the joint matrix (calib/camera_covariance.h) holds the correlations too.
  ceres::Covariance::Options cov_options;
  cov_options.algorithm_type = ceres::DENSE_SVD;
  cov_options.num_threads = 1;
  ceres::Covariance covariance(cov_options);
  // Each block, its size and its first index in the 16-vector, and the factor from the solver's
  // units to the Camera's (the distortion is solved scaled by dist_scale).
  struct Block {
    const double* data;
    int size;
    int start;
    double scale;
  };
  std::vector<Block> parts = {{intr.data(), kIntrinsicCount, kCovFx, 1.0},
                              {rotation.data(), 3, kCovRotation, 1.0},
                              {t.data(), 3, kCovT, 1.0}};
  if (!dist_constant) parts.push_back({dist.data(), 5, kCovDistortion, dist_scale});
  std::vector<std::pair<const double*, const double*>> blocks;
  for (size_t a = 0; a < parts.size(); ++a) {
    for (size_t b = a; b < parts.size(); ++b) blocks.emplace_back(parts[a].data, parts[b].data);
  }
  const double nan = std::numeric_limits<double>::quiet_NaN();
  if (dof > 0 && covariance.Compute(blocks, &problem)) {
    const double s2 = ssr / dof;
    CameraCovariance& C = result.covariance;
    C.setZero();
    double buffer[25];
    for (const Block& a : parts) {
      for (const Block& b : parts) {
        covariance.GetCovarianceBlock(a.data, b.data, buffer);  // row-major, a.size x b.size
        for (int i = 0; i < a.size; ++i) {
          for (int j = 0; j < b.size; ++j) {
            C(a.start + i, b.start + j) = buffer[i * b.size + j] * s2 * a.scale * b.scale;
          }
        }
      }
    }
    if (options.equal_focal) {
      // fy is fx: the same row and column, fully correlated.
      C.row(kCovFy) = C.row(kCovFx);
      C.col(kCovFy) = C.col(kCovFx);
    }
    C = 0.5 * (C + C.transpose()).eval();
    result.std = std_from_covariance(C);
    result.covariance_ok = true;
  } else {
    ParameterStd& sd = result.std;
    sd.fx = sd.fy = sd.skew = sd.cx = sd.cy = nan;
    sd.dist.fill(nan);
    sd.rotation.setConstant(nan);
    sd.t.setConstant(nan);
    result.covariance.setConstant(nan);
  }
  return result;
}

CameraCalibration calibrate_camera(const Point3List& world, const Point2List& image,
                                   ImageSize image_size, const RefineOptions& options,
                                   const std::string& name) {
  validate_options(options);
  validate_correspondences(world, image, name.c_str());
  const ProjectionMatrix P = estimate_projection_dlt(world, image, options.dlt);
  const Decomposition d = decompose_projection(P);
  Camera initial;
  initial.name = name;
  initial.image_size = image_size;
  initial.intrinsics = d.intrinsics;
  initial.model = options.model;
  initial.pose = d.pose;
  // Points must lie in front of the camera. All of them behind it: the world frame is a mirror
  // image of a right-handed one. Some behind: no frame explains the data.
  size_t behind = 0, first_behind = 0;
  for (size_t i = 0; i < world.size(); ++i) {
    if (!(initial.pose.to_camera(world[i]).z() > 0.0)) {
      if (behind++ == 0) first_behind = i;
    }
  }
  if (behind == world.size()) {
    throw CalibError(name +
                     ": every point lies behind the camera of the linear solution: the world "
                     "frame is left-handed with respect to the image axes (a mirrored target or "
                     "image); calibrate it with `stationctl calibrate --points`, which calibrates "
                     "such a frame in its mirror, or relabel one axis of the target");
  }
  if (behind > 0) {
    throw CalibError(name + ": point " + std::to_string(first_behind) +
                     " lies behind the camera of the linear solution while others lie in front: "
                     "neither the world frame nor its mirror puts every point in front, so the "
                     "correspondences are inconsistent (mixed-up points); check that each row's "
                     "pixels belong to its target point");
  }
  return refine_camera(initial, world, image, options);
}

namespace {

// RMS reprojection error (px) of the points through a projection matrix; infinite for a point at
// infinity.
double dlt_rms_px(const ProjectionMatrix& P, const Point3List& world, const Point2List& image) {
  double sum = 0.0;
  for (size_t i = 0; i < world.size(); ++i) {
    const Eigen::Vector3d x = P * world[i].homogeneous();
    if (!(std::abs(x.z()) > 0.0)) return std::numeric_limits<double>::infinity();
    sum += (x.hnormalized() - image[i]).squaredNorm();
  }
  return std::sqrt(sum / static_cast<double>(world.size()));
}

// Above this many points the search below (one linear solution per point) is not worth its time.
constexpr size_t kMaxPointsForOutlierSearch = 2000;

// One wrong pixel drags the linear solution so far that good points can end up behind the camera,
// and the failure then names the first of those instead of the wrong one. The point without which
// the linear solution fits the others far better is the wrong one; empty if there is none.
std::string find_inconsistent_point(const Point3List& world, const Point2List& image,
                                    DltMethod method) {
  if (world.size() < 8 || world.size() > kMaxPointsForOutlierSearch) return {};
  try {
    const double all_rms = dlt_rms_px(estimate_projection_dlt(world, image, method), world, image);
    size_t best = 0;
    double best_rms = std::numeric_limits<double>::infinity();
    Point3List w;
    Point2List p;
    for (size_t k = 0; k < world.size(); ++k) {
      w.clear();
      p.clear();
      for (size_t i = 0; i < world.size(); ++i) {
        if (i == k) continue;
        w.push_back(world[i]);
        p.push_back(image[i]);
      }
      const double rms = dlt_rms_px(estimate_projection_dlt(w, p, method), w, p);
      if (rms < best_rms) {
        best_rms = rms;
        best = k;
      }
    }
    if (!(all_rms > 1.0 && all_rms > 10.0 * best_rms)) return {};
    std::ostringstream os;
    os.precision(4);
    os << "point " << best
       << " does not fit the others: without it the linear solution fits them to " << best_rms
       << " px RMS, with it to " << all_rms
       << " px; check that point's pixel and target coordinates";
    return os.str();
  } catch (const CalibError&) {
    return {};  // degenerate without one point: no single point to blame
  }
}

}  // namespace

std::optional<Handedness> world_handedness(const Point3List& world, const Point2List& image,
                                           DltMethod method) {
  const ProjectionMatrix P = estimate_projection_dlt(world, image, method);
  const double det = P.leftCols<3>().determinant();
  if (!std::isfinite(det) || det == 0.0) return std::nullopt;  // not a finite camera
  // The depth of X has the sign of det(M) * (P X)_3 (Hartley-Zisserman 6.2.3, eq. 6.15).
  size_t front = 0, behind = 0;
  for (const auto& X : world) {
    const double w = P.row(2).dot(X.homogeneous()) * (det > 0.0 ? 1.0 : -1.0);
    if (w > 0.0) {
      ++front;
    } else {
      ++behind;
    }
  }
  if (behind == 0) return Handedness::kRight;
  if (front == 0) return Handedness::kLeft;
  return std::nullopt;
}

WorldFrame detect_world_frame(const Point3List& world, const std::vector<Point2List>& image,
                              const std::vector<std::string>& names, DltMethod method) {
  std::vector<std::optional<Handedness>> seen;
  for (size_t k = 0; k < image.size(); ++k) {
    const std::string name = k < names.size() ? names[k] : "camera " + std::to_string(k);
    validate_correspondences(world, image[k], name.c_str());
    seen.push_back(world_handedness(world, image[k], method));
  }
  const auto implies = [&](Handedness h) {
    for (size_t k = 0; k < seen.size(); ++k) {
      if (seen[k] == h) return static_cast<int>(k);
    }
    return -1;
  };
  const int right = implies(Handedness::kRight);
  const int left = implies(Handedness::kLeft);
  WorldFrame frame;
  if (left < 0) return frame;
  if (right >= 0) {
    const auto name = [&](int k) {
      return static_cast<size_t>(k) < names.size() ? names[k] : "camera " + std::to_string(k);
    };
    throw CalibError(
        "the " + name(right) + " camera's points imply a right-handed world frame and the " +
        name(left) +
        " camera's a left-handed one (a mirror image): no one world frame explains both, so the "
        "correspondences are inconsistent; check that both cameras' pixel columns belong to the "
        "same target points and that neither camera's pixels are mirrored (u or v flipped)");
  }
  frame.handedness = Handedness::kLeft;
  frame.mirrored_axis = 2;
  return frame;
}

CameraCalibration calibrate_camera_blaming(const Point3List& world, const Point2List& px,
                                           ImageSize size, const RefineOptions& options,
                                           const std::string& name) {
  try {
    return calibrate_camera(world, px, size, options, name);
  } catch (const CalibError&) {
    // The original failure named a point only because the wrong one had moved it.
    const std::string culprit = find_inconsistent_point(world, px, options.dlt);
    if (culprit.empty()) throw;
    throw CalibError(name + ": " + culprit);
  }
}

}  // namespace station::calib
