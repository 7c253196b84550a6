// The candidates of --model auto, their leave-one-out scores and the choice among them.
#include "calib/model_selection.h"

#include <cmath>
#include <cstdio>
#include <limits>

#include "calib/error.h"
#include "calib/stereo.h"

namespace station::calib {

std::string to_string(const ModelCandidate& candidate) {
  std::string s(to_string(candidate.model));
  for (size_t i = 0; i < candidate.terms.size(); ++i)
    s += (i == 0 ? " " : ",") + candidate.terms[i];
  return s;
}

std::vector<ModelCandidate> model_candidates() {
  using M = DistortionModel;
  return {
      {M::kNone, {}},
      {M::kBrown, {"k1"}},
      {M::kPaper, {"k1", "k2"}},
      {M::kBrown, {"k1", "k2"}},
      {M::kBrown, {"k1", "k2", "p1", "p2"}},
      {M::kBrown, {"k1", "k2", "p1", "p2", "k3"}},
  };
}

RefineOptions candidate_options(const RefineOptions& base, const ModelCandidate& candidate) {
  RefineOptions o = base;
  o.model = candidate.model;
  o.terms = candidate.terms;
  return o;
}

std::string ModelSelection::criterion() const { return stereo ? "loo_rms_mm" : "loo_rms_px"; }

std::string ModelSelection::rule() const {
  char tolerance_text[32];
  std::snprintf(tolerance_text, sizeof tolerance_text, "%g%%", 100.0 * tolerance);
  return std::string("the smallest leave-one-out RMS ") +
         (stereo ? "triangulation error (mm)" : "reprojection error (px)") +
         ", except that the simplest candidate (fewest terms, listed first) within " +
         tolerance_text +
         " of it is preferred; a candidate whose calibration or any leave-one-out calibration "
         "failed is not chosen";
}

int choose_candidate(const std::vector<CandidateResult>& candidates, double tolerance) {
  double best = std::numeric_limits<double>::infinity();
  for (const auto& c : candidates) {
    if (c.ok() && c.score < best) best = c.score;
  }
  for (size_t i = 0; i < candidates.size(); ++i) {
    if (candidates[i].ok() && candidates[i].score <= best * (1.0 + tolerance)) {
      return static_cast<int>(i);
    }
  }
  return -1;
}

namespace {

// Calibrates with one candidate from every point and leave-one-out; `failure` says why the
// candidate is not eligible.
CandidateResult score_candidate(const Point3List& world, const std::vector<Point2List>& image,
                                ImageSize size, const RefineOptions& options,
                                const ModelCandidate& candidate) {
  CandidateResult r;
  r.candidate = candidate;
  r.score = std::numeric_limits<double>::quiet_NaN();
  const bool stereo = image.size() == 2;
  std::vector<CameraCalibration> fitted;
  try {
    if (stereo) {
      const StereoCalibration s = calibrate_stereo(world, image[0], image[1], size, size, options);
      fitted = {s.left, s.right};
    } else {
      fitted = {calibrate_camera_blaming(world, image[0], size, options, "camera")};
    }
  } catch (const CalibError& e) {
    r.failure = e.what();
    return r;
  }
  for (const auto& c : fitted) {
    r.rms_px.push_back(c.rms_px);
    if (!c.converged) {
      r.failure = c.camera.name + ": the refinement did not converge in " +
                  std::to_string(c.iterations) + " iterations";
      return r;
    }
  }
  r.loo = leave_one_out(world, image, size, options);
  if (r.loo.failed > 0) {
    r.failure = std::to_string(r.loo.failed) + " of " + std::to_string(world.size()) +
                " leave-one-out calibrations failed";
    return r;
  }
  // A point the calibrations without it cannot predict at all (outside the model's range) is a
  // failure too, not a point to leave out of the score.
  const std::vector<double>& errors = stereo ? r.loo.error_mm : r.loo.error_px.front();
  int unpredicted = 0;
  double worst = 0.0;
  for (double e : errors) {
    if (!std::isfinite(e)) {
      ++unpredicted;
    } else {
      worst = std::max(worst, e);
    }
  }
  if (unpredicted > 0) {
    r.failure = std::to_string(unpredicted) + " of " + std::to_string(world.size()) +
                " points could not be predicted by the calibration without them";
    return r;
  }
  r.score = stereo ? r.loo.rms_mm : r.loo.rms_px.front();
  r.max_error = worst;
  return r;
}

}  // namespace

ModelSelection select_distortion_model(const Point3List& world,
                                       const std::vector<Point2List>& image, ImageSize image_size,
                                       const RefineOptions& base) {
  ModelSelection s;
  s.stereo = image.size() == 2;
  for (const auto& candidate : model_candidates()) {
    s.candidates.push_back(
        score_candidate(world, image, image_size, candidate_options(base, candidate), candidate));
  }
  s.chosen = choose_candidate(s.candidates, s.tolerance);
  if (s.chosen < 0) {
    std::string why;
    for (const auto& c : s.candidates) why += "; " + to_string(c.candidate) + ": " + c.failure;
    throw CalibError("no distortion model candidate calibrates these points" + why +
                     ". Check the points (too few, or a wrong row: see the outliers of a "
                     "calibration with one --model), or give --model and --terms yourself");
  }
  return s;
}

}  // namespace station::calib
