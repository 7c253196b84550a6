// Our calibration against OpenCV's calibrateCamera on the same data, the same DLT start and the
// same distortion terms: reprojection RMS and the leave-one-out error of triangulated points.
#include <cmath>
#include <random>

#include <gtest/gtest.h>
#include <opencv2/calib3d.hpp>

#include "calib/decompose.h"
#include "calib/stereo.h"
#include "calib/triangulate.h"
#include "tests/calib/synthetic.h"

namespace station::calib {
namespace {

// A strongly distorting lens (about 10% radial displacement in the corners) on the paper's rig.
StereoRig strong_rig() {
  StereoRig rig = paper_rig();
  for (Camera* c : {&rig.left, &rig.right}) {
    c->model = DistortionModel::kBrown;
    c->dist = {-0.42, 0.25, 0.0, 0.0, 0.0};
  }
  return rig;
}

// OpenCV's calibrateCamera from our DLT start, k1 k2 only (no tangential, no k3), skew free is not
// possible in OpenCV, so the truth has skew 0 in this comparison.
Camera opencv_calibrate(const Point3List& world, const Point2List& image, const Camera& start) {
  std::vector<std::vector<cv::Point3f>> obj(1);
  std::vector<std::vector<cv::Point2f>> img(1);
  for (size_t i = 0; i < world.size(); ++i) {
    obj[0].emplace_back(world[i].x(), world[i].y(), world[i].z());
    img[0].emplace_back(image[i].x(), image[i].y());
  }
  cv::Matx33d K(start.intrinsics.fx, 0, start.intrinsics.cx, 0, start.intrinsics.fy,
                start.intrinsics.cy, 0, 0, 1);
  cv::Mat D = cv::Mat::zeros(1, 5, CV_64F);
  std::vector<cv::Mat> rvecs, tvecs;
  cv::calibrateCamera(obj, img, cv::Size(1280, 1024), K, D, rvecs, tvecs,
                      cv::CALIB_USE_INTRINSIC_GUESS | cv::CALIB_ZERO_TANGENT_DIST |
                          cv::CALIB_FIX_K3);
  Camera c = start;
  c.model = DistortionModel::kBrown;
  c.intrinsics = {K(0, 0), K(1, 1), 0.0, K(0, 2), K(1, 2)};
  for (int i = 0; i < 5; ++i) c.dist[i] = D.at<double>(i);
  cv::Mat R;
  cv::Rodrigues(rvecs[0], R);
  for (int r = 0; r < 3; ++r) {
    for (int k = 0; k < 3; ++k) c.pose.R(r, k) = R.at<double>(r, k);
    c.pose.t(r) = tvecs[0].at<double>(r);
  }
  return c;
}

Camera dlt_start(const Point3List& world, const Point2List& image) {
  const Decomposition d = decompose_projection(estimate_projection_dlt(world, image));
  Camera c;
  c.image_size = {1280, 1024};
  c.intrinsics = d.intrinsics;
  c.pose = d.pose;
  return c;
}

double rms(const Camera& c, const Point3List& world, const Point2List& image) {
  double s = 0;
  for (size_t i = 0; i < world.size(); ++i) s += (c.project(world[i]).value() - image[i]).squaredNorm();
  return std::sqrt(s / world.size());
}

template <typename T>
std::vector<T> without(const std::vector<T>& v, size_t i) {
  std::vector<T> out = v;
  out.erase(out.begin() + static_cast<long>(i));
  return out;
}

TEST(VsOpenCv, StrongDistortionReprojectionAndLeaveOneOut) {
  constexpr double kNoiseRmsPx = 0.1;
  StereoRig rig = strong_rig();
  rig.left.intrinsics.skew = rig.right.intrinsics.skew = 0.0;
  const Point3List world = paper_target().points();
  std::mt19937_64 rng(99);
  const Point2List left = testing::add_noise(testing::project_all(rig.left, world),
                                             kNoiseRmsPx / std::sqrt(2.0), rng);
  const Point2List right = testing::add_noise(testing::project_all(rig.right, world),
                                              kNoiseRmsPx / std::sqrt(2.0), rng);
  RefineOptions o;  // brown, k1 k2, skew free
  RefineOptions o_noskew = o;
  o_noskew.fix_skew = true;

  // Full-data reprojection RMS.
  const auto ours_l = calibrate_camera(world, left, {1280, 1024}, o, "left");
  const auto ours_r = calibrate_camera(world, right, {1280, 1024}, o, "right");
  const Camera cv_l = opencv_calibrate(world, left, dlt_start(world, left));
  const Camera cv_r = opencv_calibrate(world, right, dlt_start(world, right));
  const double cv_rms_l = rms(cv_l, world, left), cv_rms_r = rms(cv_r, world, right);
  std::printf("reprojection RMS px: ours %.4f / %.4f, OpenCV %.4f / %.4f\n", ours_l.rms_px,
              ours_r.rms_px, cv_rms_l, cv_rms_r);
  EXPECT_LE(ours_l.rms_px, cv_rms_l * 1.0001);
  EXPECT_LE(ours_r.rms_px, cv_rms_r * 1.0001);

  // Leave-one-out: calibrate both cameras without point i, triangulate point i, compare in mm.
  double ours = 0, ours_noskew = 0, opencv = 0;
  for (size_t i = 0; i < world.size(); ++i) {
    const Point3List w = without(world, i);
    const Point2List l = without(left, i), r = without(right, i);
    const auto a = calibrate_stereo(w, l, r, {1280, 1024}, {1280, 1024}, o);
    const auto b = calibrate_stereo(w, l, r, {1280, 1024}, {1280, 1024}, o_noskew);
    const Camera cl = opencv_calibrate(w, l, dlt_start(w, l));
    const Camera cr = opencv_calibrate(w, r, dlt_start(w, r));
    ours += (triangulate(a.left.camera, a.right.camera, left[i], right[i]).point - world[i])
                .squaredNorm();
    ours_noskew += (triangulate(b.left.camera, b.right.camera, left[i], right[i]).point - world[i])
                       .squaredNorm();
    opencv += (triangulate(cl, cr, left[i], right[i]).point - world[i]).squaredNorm();
  }
  const double n = static_cast<double>(world.size());
  std::printf("leave-one-out 3D RMS mm: ours %.4f (skew fixed %.4f), OpenCV %.4f\n",
              std::sqrt(ours / n), std::sqrt(ours_noskew / n), std::sqrt(opencv / n));
  // With the same model (skew fixed) the optimum is the same one: no worse than OpenCV.
  EXPECT_LE(std::sqrt(ours_noskew / n), std::sqrt(opencv / n) * 1.001);
  // The default (skew free) pays at most a few percent for its extra parameter on this data.
  EXPECT_LE(std::sqrt(ours / n), std::sqrt(opencv / n) * 1.05);
}

}  // namespace
}  // namespace station::calib
