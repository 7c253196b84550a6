// Choosing the distortion model and its terms by leave-one-out error (stationctl calibrate
// --model auto, docs/calibration.md "Choosing the distortion model").
#pragma once

#include <string>
#include <vector>

#include "calib/cross_validation.h"
#include "calib/distortion.h"
#include "calib/refine.h"

namespace station::calib {

// One distortion model with the terms it estimates.
struct ModelCandidate {
  DistortionModel model = DistortionModel::kNone;
  std::vector<std::string> terms;
};

// "none", "brown k1,k2,p1,p2".
std::string to_string(const ModelCandidate& candidate);

// The candidates of --model auto, simplest (fewest estimated terms) first: none; brown k1; paper
// k1,k2; brown k1,k2; brown k1,k2,p1,p2; brown k1,k2,p1,p2,k3. The paper model's k1 and k2 are
// one radial coefficient per image axis, not two orders of one radius: its k1 alone would bend
// only u, so it is offered whole, and brown k1 is the one-term radial candidate.
std::vector<ModelCandidate> model_candidates();

// `base` (skew, focal, loss and the rest as the user gave them) with the candidate's model and
// terms.
RefineOptions candidate_options(const RefineOptions& base, const ModelCandidate& candidate);

// A candidate within this fraction of the smallest error is as good: the simplest such wins.
inline constexpr double kModelSelectionTolerance = 0.02;

// What each candidate scored.
struct CandidateResult {
  ModelCandidate candidate;
  std::string failure;         // why it was not eligible; empty if it was
  std::vector<double> rms_px;  // reprojection RMS of the calibration from every point, per camera
  LeaveOneOut loo;
  // The criterion: LOO RMS triangulation error (mm) for a pair, LOO RMS reprojection error (px)
  // for one camera. NaN for a failed candidate.
  double score = 0.0;
  double max_error = 0.0;  // the worst point's error in the same unit

  bool ok() const { return failure.empty(); }
};

struct ModelSelection {
  std::vector<CandidateResult> candidates;  // in model_candidates() order
  int chosen = -1;                          // index into candidates
  double tolerance = kModelSelectionTolerance;
  bool stereo = false;  // the score is in mm (a pair) or in px (one camera)

  const CandidateResult& chosen_result() const { return candidates.at(chosen); }
  // "loo_rms_mm" or "loo_rms_px": the name of the score in the reports.
  std::string criterion() const;
  // The rule in words, for the reports.
  std::string rule() const;
};

// The index of the candidate the rule chooses among `candidates` (ordered simplest first): of the
// eligible ones, the first whose score is within `tolerance` (a fraction) of the smallest score.
// So the chosen score is at most every eligible score times (1 + tolerance). -1 if none is
// eligible.
int choose_candidate(const std::vector<CandidateResult>& candidates, double tolerance);

// Calibrates the camera (one image list) or the pair (two, the same points) with every candidate
// of model_candidates(), each from every point and leave-one-out (leave_one_out: one calibration
// per point and camera), and chooses by choose_candidate. A candidate whose calibration throws,
// does not converge, or has any leave-one-out calibration fail is listed as failed and not
// chosen. Throws CalibError, naming each candidate's failure, when every candidate fails.
ModelSelection select_distortion_model(const Point3List& world,
                                       const std::vector<Point2List>& image, ImageSize image_size,
                                       const RefineOptions& base);

}  // namespace station::calib
