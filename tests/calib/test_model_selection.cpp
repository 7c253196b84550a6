// --model auto's choice of the distortion model by leave-one-out triangulation error, against
// synthetic truth, and the chosen model's accuracy on held-out points against OpenCV's.
//
// Scenario: the paper's rig and two-plane target (120 points), 1280 x 1024, each pixel with
// Gaussian noise of 0.1 px RMS (0.1 / sqrt(2) per coordinate), the lens of each case below.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <opencv2/calib3d.hpp>

#include "calib/decompose.h"
#include "calib/error.h"
#include "calib/model_selection.h"
#include "calib/stereo.h"
#include "calib/triangulate.h"
#include "tests/calib/synthetic.h"

namespace station::calib {
namespace {

using ::testing::HasSubstr;

// Limits, stated up front.
constexpr double kNoiseRmsPx = 0.1;  // per pixel, both images
// The chosen candidate's LOO RMS is within the rule's tolerance of every eligible candidate's.
constexpr double kTolerance = kModelSelectionTolerance;
// Without distortion the chosen model is one of the candidates with at most this many terms.
constexpr size_t kSimplestTerms = 1;
// Triangulation of held-out points (noise-free pixels, so that the error is the calibration's),
// pooled over the noise draws: ours, skew fixed as OpenCV's is, at most this factor of OpenCV's
// calibrateCamera with the true model family and with its default five coefficients (the aim
// is 1: no worse; with the same model both reach the same optimum).
constexpr double kVsOpenCvFactor = 1.02;
// And within this of the truth for this noise (the target's own LOO error is about 0.1 mm).
constexpr double kHeldOutRmsMm = 0.1;
constexpr int kHeldOutPoints = 500;
constexpr unsigned kOpenCvSeeds[] = {21, 22, 23, 24};

// The paper's rig with a decentred brown lens on both cameras: radial terms, and tangential ones
// that move the image corners by up to about 1.5 px (weaker ones, 0.5 px, are not always worth
// their terms in leave-one-out mm: docs/calibration.md).
StereoRig tangential_rig() {
  StereoRig rig = paper_rig();
  rig.left.model = rig.right.model = DistortionModel::kBrown;
  rig.left.dist = {-0.12, 0.08, 0.003, -0.002, 0.0};
  rig.right.dist = {-0.10, 0.06, 0.002, 0.003, 0.0};
  return rig;
}

// The paper's rig as ideal pinholes.
StereoRig pinhole_rig() {
  StereoRig rig = paper_rig();
  rig.left.model = rig.right.model = DistortionModel::kNone;
  rig.left.dist = rig.right.dist = {};
  return rig;
}

struct Data {
  Point3List world;
  std::vector<Point2List> image;  // left, right
};

Data noisy_target(const StereoRig& rig, unsigned seed) {
  Data d;
  d.world = paper_target().points();
  std::mt19937_64 rng(seed);
  const double per_coordinate = kNoiseRmsPx / std::sqrt(2.0);
  d.image = {testing::add_noise(testing::project_all(rig.left, d.world), per_coordinate, rng),
             testing::add_noise(testing::project_all(rig.right, d.world), per_coordinate, rng)};
  return d;
}

void print_table(const ModelSelection& s) {
  const char* unit = s.stereo ? "mm" : "px";
  for (size_t i = 0; i < s.candidates.size(); ++i) {
    const CandidateResult& c = s.candidates[i];
    std::printf("  %-22s reproj %.4f/%.4f px  LOO %.4f %s RMS %.4f max %s%s\n",
                to_string(c.candidate).c_str(), c.rms_px.empty() ? NAN : c.rms_px[0],
                c.rms_px.size() < 2 ? NAN : c.rms_px[1], c.score, unit, c.max_error,
                c.ok() ? "" : ("failed: " + c.failure).c_str(),
                static_cast<int>(i) == s.chosen ? "<- chosen" : "");
  }
}

bool has_term(const ModelCandidate& c, const std::string& term) {
  return std::find(c.terms.begin(), c.terms.end(), term) != c.terms.end();
}

// The rule's promise: the chosen score is within the tolerance of every eligible one.
void expect_within_tolerance_of_every_candidate(const ModelSelection& s) {
  ASSERT_GE(s.chosen, 0);
  const double chosen = s.chosen_result().score;
  for (const auto& c : s.candidates) {
    if (!c.ok()) continue;
    EXPECT_LE(chosen, c.score * (1.0 + kTolerance)) << to_string(c.candidate);
  }
}

TEST(ModelSelection, CandidatesAreValidOptionsSimplestFirst) {
  const auto candidates = model_candidates();
  ASSERT_EQ(candidates.size(), 6u);
  EXPECT_EQ(to_string(candidates.front()), "none");
  EXPECT_EQ(to_string(candidates.back()), "brown k1,k2,p1,p2,k3");
  for (size_t i = 0; i < candidates.size(); ++i) {
    EXPECT_NO_THROW(validate_options(candidate_options(RefineOptions{}, candidates[i])));
    if (i > 0) {
      EXPECT_LE(candidates[i - 1].terms.size(), candidates[i].terms.size());
    }
  }
  // The user's other options are kept.
  RefineOptions base;
  base.fix_skew = true;
  base.loss = LossKind::kHuber;
  const RefineOptions o = candidate_options(base, candidates[2]);
  EXPECT_TRUE(o.fix_skew);
  EXPECT_EQ(o.loss, LossKind::kHuber);
  EXPECT_EQ(o.model, DistortionModel::kPaper);
}

TEST(ModelSelection, RulePrefersTheSimplestWithinToleranceAndSkipsFailures) {
  auto result = [](double score, std::string failure = {}) {
    CandidateResult r;
    r.score = score;
    r.failure = std::move(failure);
    return r;
  };
  // 1.015 is within 2% of 1.0: the simpler wins; a failed candidate's score does not count.
  EXPECT_EQ(choose_candidate({result(1.10), result(1.015), result(1.0), result(0.5, "x")}, 0.02),
            1);
  EXPECT_EQ(choose_candidate({result(1.10), result(1.03), result(1.0)}, 0.02), 2);
  EXPECT_EQ(choose_candidate({result(1.0, "a"), result(2.0, "b")}, 0.02), -1);
  EXPECT_EQ(choose_candidate({}, 0.02), -1);
}

TEST(ModelSelection, TangentialDistortionChoosesTangentialTerms) {
  const StereoRig rig = tangential_rig();
  const Data d = noisy_target(rig, 7);
  const ModelSelection s = select_distortion_model(d.world, d.image, {1280, 1024}, {});
  std::printf("true brown k1,k2,p1,p2:\n");
  print_table(s);
  ASSERT_GE(s.chosen, 0);
  EXPECT_TRUE(s.stereo);
  EXPECT_EQ(s.criterion(), "loo_rms_mm");
  const ModelCandidate& chosen = s.chosen_result().candidate;
  EXPECT_EQ(chosen.model, DistortionModel::kBrown);
  EXPECT_TRUE(has_term(chosen, "p1") && has_term(chosen, "p2")) << to_string(chosen);
  expect_within_tolerance_of_every_candidate(s);
  EXPECT_LT(s.chosen_result().score, kHeldOutRmsMm);
}

TEST(ModelSelection, NoDistortionChoosesTheSimplest) {
  const StereoRig rig = pinhole_rig();
  for (unsigned seed : {3u, 11u}) {
    const Data d = noisy_target(rig, seed);
    const ModelSelection s = select_distortion_model(d.world, d.image, {1280, 1024}, {});
    std::printf("no distortion, seed %u:\n", seed);
    print_table(s);
    ASSERT_GE(s.chosen, 0);
    EXPECT_LE(s.chosen_result().candidate.terms.size(), kSimplestTerms)
        << to_string(s.chosen_result().candidate);
    expect_within_tolerance_of_every_candidate(s);
  }
}

TEST(ModelSelection, OneCameraIsScoredByReprojection) {
  const StereoRig rig = tangential_rig();
  const Data d = noisy_target(rig, 5);
  const ModelSelection s = select_distortion_model(d.world, {d.image[0]}, {1280, 1024}, {});
  print_table(s);
  ASSERT_GE(s.chosen, 0);
  EXPECT_FALSE(s.stereo);
  EXPECT_EQ(s.criterion(), "loo_rms_px");
  EXPECT_TRUE(has_term(s.chosen_result().candidate, "p1"));
  expect_within_tolerance_of_every_candidate(s);
  // The LOO reprojection error of the right model is about the noise.
  EXPECT_LT(s.chosen_result().score, 1.5 * kNoiseRmsPx);
}

TEST(ModelSelection, EveryCandidateFailingIsAnErrorNamingEach) {
  // Six points, three on each plane: every calibration without one has five, too few.
  const StereoRig rig = tangential_rig();
  const Data all = noisy_target(rig, 1);
  Data d;
  d.image.resize(2);
  for (int i : {0, 5, 27, 60, 66, 93}) {
    d.world.push_back(all.world[i]);
    d.image[0].push_back(all.image[0][i]);
    d.image[1].push_back(all.image[1][i]);
  }
  try {
    select_distortion_model(d.world, d.image, {1280, 1024}, {});
    FAIL() << "expected a CalibError";
  } catch (const CalibError& e) {
    const std::string m = e.what();
    std::printf("%s\n", m.c_str());
    EXPECT_THAT(m, HasSubstr("no distortion model candidate calibrates these points"));
    for (const auto& c : model_candidates()) EXPECT_THAT(m, HasSubstr(to_string(c) + ": "));
    EXPECT_THAT(m, HasSubstr("leave-one-out calibrations failed"));
    EXPECT_THAT(m, HasSubstr("--model and --terms"));
  }
}

// OpenCV's calibrateCamera of one non-planar view (it needs a start: our DLT, as in
// test_vs_opencv.cpp) with the given flags; camera matrix, distortion, rvec, tvec.
struct OpenCvCamera {
  cv::Matx33d K;
  cv::Mat dist;
  cv::Mat rvec, tvec;
};

OpenCvCamera opencv_calibrate(const Point3List& world, const Point2List& image, int flags) {
  std::vector<std::vector<cv::Point3f>> obj(1);
  std::vector<std::vector<cv::Point2f>> img(1);
  for (size_t i = 0; i < world.size(); ++i) {
    obj[0].emplace_back(world[i].x(), world[i].y(), world[i].z());
    img[0].emplace_back(image[i].x(), image[i].y());
  }
  const Decomposition start = decompose_projection(estimate_projection_dlt(world, image));
  OpenCvCamera c;
  c.K = cv::Matx33d(start.intrinsics.fx, 0, start.intrinsics.cx, 0, start.intrinsics.fy,
                    start.intrinsics.cy, 0, 0, 1);
  c.dist = cv::Mat::zeros(1, 5, CV_64F);
  std::vector<cv::Mat> rvecs, tvecs;
  cv::calibrateCamera(obj, img, cv::Size(1280, 1024), c.K, c.dist, rvecs, tvecs,
                      flags | cv::CALIB_USE_INTRINSIC_GUESS);
  c.rvec = rvecs[0];
  c.tvec = tvecs[0];
  return c;
}

// OpenCV's whole chain: undistortPoints to normalised coordinates, then triangulatePoints with
// the two normalised projection matrices [R | t]. World points.
Point3List opencv_triangulate(const OpenCvCamera& l, const OpenCvCamera& r, const Point2List& lp,
                              const Point2List& rp) {
  auto normalised = [](const OpenCvCamera& c, const Point2List& px) {
    std::vector<cv::Point2d> in, out;
    for (const auto& p : px) in.emplace_back(p.x(), p.y());
    cv::undistortPoints(
        in, out, c.K, c.dist, cv::noArray(), cv::noArray(),
        cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 100, 1e-14));
    return out;
  };
  auto projection = [](const OpenCvCamera& c) {
    cv::Mat R;
    cv::Rodrigues(c.rvec, R);
    cv::Mat P(3, 4, CV_64F);
    R.copyTo(P.colRange(0, 3));
    c.tvec.reshape(1, 3).copyTo(P.col(3));
    return P;
  };
  cv::Mat X;
  cv::triangulatePoints(projection(l), projection(r), normalised(l, lp), normalised(r, rp), X);
  X.convertTo(X, CV_64F);
  Point3List out;
  for (int i = 0; i < X.cols; ++i) {
    const double w = X.at<double>(3, i);
    out.emplace_back(X.at<double>(0, i) / w, X.at<double>(1, i) / w, X.at<double>(2, i) / w);
  }
  return out;
}

// Points spread through the target's bounding box that both true cameras see.
Point3List held_out_points(const StereoRig& rig, int n, unsigned seed) {
  const Point3List target = paper_target().points();
  Eigen::Vector3d lo = target.front(), hi = target.front();
  for (const auto& X : target) {
    lo = lo.cwiseMin(X);
    hi = hi.cwiseMax(X);
  }
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  auto inside = [](const std::optional<Eigen::Vector2d>& p) {
    return p && p->x() >= 0 && p->y() >= 0 && p->x() < 1280 && p->y() < 1024;
  };
  Point3List out;
  while (static_cast<int>(out.size()) < n) {
    const Eigen::Vector3d X = lo + (hi - lo).cwiseProduct(Eigen::Vector3d(u(rng), u(rng), u(rng)));
    if (inside(rig.left.project(X)) && inside(rig.right.project(X))) out.push_back(X);
  }
  return out;
}

double rms_error_mm(const Point3List& got, const Point3List& truth) {
  double s = 0.0;
  for (size_t i = 0; i < truth.size(); ++i) s += (got[i] - truth[i]).squaredNorm();
  return std::sqrt(s / static_cast<double>(truth.size()));
}

TEST(ModelSelection, HeldOutPointsNoWorseThanOpenCv) {
  StereoRig rig = tangential_rig();
  rig.left.intrinsics.skew = rig.right.intrinsics.skew = 0.0;  // OpenCV has no skew
  const Point3List truth = held_out_points(rig, kHeldOutPoints, 5);
  const Point2List lp = testing::project_all(rig.left, truth);
  const Point2List rp = testing::project_all(rig.right, truth);
  auto ours_error_mm = [&](const StereoCalibration& c) {
    Point3List points;
    for (size_t i = 0; i < truth.size(); ++i) {
      const Triangulated t = triangulate(c.left.camera, c.right.camera, lp[i], rp[i]);
      EXPECT_TRUE(t.valid);
      points.push_back(t.point);
    }
    return rms_error_mm(points, truth);
  };
  RefineOptions as_opencv;  // the same parameters as OpenCV's camera matrix: no skew
  as_opencv.fix_skew = true;
  // Mean squares over the noise draws: ours, ours with the default options (skew free), OpenCV
  // with the true family (k1 k2 p1 p2, k3 fixed) and with its default (k1 k2 p1 p2 k3).
  double ours2 = 0.0, free_skew2 = 0.0, opencv2 = 0.0, opencv5_2 = 0.0;
  for (unsigned seed : kOpenCvSeeds) {
    const Data d = noisy_target(rig, seed);
    const ModelSelection s = select_distortion_model(d.world, d.image, {1280, 1024}, as_opencv);
    ASSERT_GE(s.chosen, 0);
    const ModelCandidate& chosen = s.chosen_result().candidate;
    const double ours_mm =
        ours_error_mm(calibrate_stereo(d.world, d.image[0], d.image[1], {1280, 1024}, {1280, 1024},
                                       candidate_options(as_opencv, chosen)));
    const ModelSelection f = select_distortion_model(d.world, d.image, {1280, 1024}, {});
    const double free_skew_mm =
        ours_error_mm(calibrate_stereo(d.world, d.image[0], d.image[1], {1280, 1024}, {1280, 1024},
                                       candidate_options({}, f.chosen_result().candidate)));
    const double opencv_mm = rms_error_mm(
        opencv_triangulate(opencv_calibrate(d.world, d.image[0], cv::CALIB_FIX_K3),
                           opencv_calibrate(d.world, d.image[1], cv::CALIB_FIX_K3), lp, rp),
        truth);
    const double opencv5_mm =
        rms_error_mm(opencv_triangulate(opencv_calibrate(d.world, d.image[0], 0),
                                        opencv_calibrate(d.world, d.image[1], 0), lp, rp),
                     truth);
    std::printf(
        "seed %u: held-out RMS 3D error: ours (%s, skew fixed) %.4f mm, ours (%s, skew free) "
        "%.4f mm, OpenCV k1,k2,p1,p2 %.4f mm, OpenCV k1,k2,p1,p2,k3 %.4f mm\n",
        seed, to_string(chosen).c_str(), ours_mm, to_string(f.chosen_result().candidate).c_str(),
        free_skew_mm, opencv_mm, opencv5_mm);
    ours2 += ours_mm * ours_mm;
    free_skew2 += free_skew_mm * free_skew_mm;
    opencv2 += opencv_mm * opencv_mm;
    opencv5_2 += opencv5_mm * opencv5_mm;
  }
  const double n = static_cast<double>(std::size(kOpenCvSeeds));
  const double ours = std::sqrt(ours2 / n), opencv = std::sqrt(opencv2 / n);
  const double opencv5 = std::sqrt(opencv5_2 / n);
  std::printf(
      "held-out points (%d, noise-free pixels), RMS 3D error over %zu noise draws: ours %.4f mm "
      "(skew free: %.4f mm), OpenCV k1,k2,p1,p2 %.4f mm, OpenCV k1,k2,p1,p2,k3 %.4f mm\n",
      kHeldOutPoints, std::size(kOpenCvSeeds), ours, std::sqrt(free_skew2 / n), opencv, opencv5);
  EXPECT_LE(ours, kVsOpenCvFactor * opencv);
  EXPECT_LE(ours, kVsOpenCvFactor * opencv5);
  EXPECT_LT(ours, kHeldOutRmsMm);
}

}  // namespace
}  // namespace station::calib
