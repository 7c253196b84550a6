// The measurement pipeline: two frames (and their laser-off frames) to a diameter and a decision.
#pragma once

#include <limits>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "calib/camera.h"
#include "calib/camera_covariance.h"
#include "calib/dlt.h"
#include "calib/laser_plane.h"
#include "measure/fit.h"
#include "measure/grazing_gate.h"
#include "measure/pairing.h"
#include "measure/result.h"
#include "measure/sheet_outliers.h"
#include "measure/stripe.h"
#include "measure/tilt_bias.h"
#include "measure/triangulate_pairs.h"

namespace station::measure {

// Plausibility gates: checks after the fit that turn a doubtful measurement into `invalid` with a
// reason, never into pass or fail (docs/measurement.md, "Plausibility gates", has the figures
// behind the defaults). Several gates compare with the scatter that the stripe noise alone leaves
// on the points: stripe_noise_px times the cameras' scale at the points, the mean of depth over
// focal length (mm per px) over both cameras.
struct PlausibilityOptions {
  // The RMS error of a stripe centre, px: the goal's 0.05 px (speckle leaves 0.035 to 0.04 px on
  // the simulator's renders). Raise it for a rougher surface or a more speckled laser.
  double stripe_noise_px = 0.05;
  // Residual gate: invalid when the fit's RMS residual exceeds max_rms_factor times the stripe
  // noise's scatter and also min_rms_limit_mm. Normal measurements reach 2.3 times it; 0 is off.
  double max_rms_factor = 10.0;
  double min_rms_limit_mm = 0.05;
  // Laser-sheet gate: each profile's points lie in the laser's plane; invalid when one profile's
  // RMS distance from its own plane exceeds this many times the stripe noise's scatter (and also
  // min_rms_limit_mm): the two cameras do not see the same stripe (images or calibrations
  // swapped, another rig's calibration). Normal measurements reach 1.0 times it; 0 is off.
  double max_plane_rms_factor = 4.0;
  // Triangulation gate: invalid when more than this share of the pairs do not triangulate or
  // reproject worse than triangulation.max_reprojection_px (1 is off).
  double max_rejected_fraction = 0.5;
  // Nominal gate, with a nominal configured: invalid when the diameter is further from it than
  // max(nominal_range_fraction x nominal, nominal_range_tolerances x tolerance); such a figure is
  // a failed measurement or another part type, not a part to reject as undersize or oversize.
  bool check_nominal_range = true;
  double nominal_range_fraction = 0.10;
  double nominal_range_tolerances = 10.0;
};

// Throws MeasureError naming the field (gates.<name>) for an option out of range.
void validate(const PlausibilityOptions& options);

// The interval of diameters the nominal gate lets through, or nullopt without a nominal (or with
// the gate off).
struct DiameterRange {
  double min_mm = 0.0;
  double max_mm = 0.0;
};
std::optional<DiameterRange> plausible_range(const Tolerance& tolerance,
                                             const PlausibilityOptions& options);

// Mean over the points and both cameras of depth / focal length: the mm that one pixel of
// stripe error is worth at the points, to first order.
double mean_mm_per_px(const calib::Camera& left, const calib::Camera& right,
                      std::span<const Eigen::Vector3d> points);

struct PipelineOptions {
  StripeOptions stripe;
  PairingOptions pairing;
  TriangulationOptions triangulation;
  FitModel model = FitModel::kEllipse;
  // fit.min_points is also the least number of stereo pairs; fit.axis_direction is required for
  // circle-axis.
  FitOptions fit;
  Tolerance tolerance;
  PlausibilityOptions gates;
  // 1: both cameras' stripes on the calling thread, left then right. 2: the right camera's on a
  // thread the Pipeline owns (with an extractor of its own) while the caller extracts the left;
  // the results are the same bit for bit, and with a core free for the worker the stripe stage
  // takes about one camera's time instead of two.
  int stripe_threads = 1;
  // Several profiles of a part moving under the fixed sheet lie in the sheet, all of them: the
  // cylinder fit then finds the axis from the section's shape alone. With the direction of the
  // part's travel (world frame; any length, made a unit vector) each profile's points are moved
  // back along it by the profile's StereoFrames::travel_mm, into the part's own frame, so that
  // the profiles stand along the part as they were taken from it. Unset: the points stay where
  // they were seen.
  std::optional<Eigen::Vector3d> travel_direction;
  // The laser sheet's calibrated plane (calib::CalibrationData::laser_plane, world frame). With it
  // stereo points off the plane are dropped before the fit (sheet_outliers), and a profile mostly
  // off it is invalid.
  std::optional<calib::LaserPlane> laser_plane;
  // With laser_plane: a profile whose stripe one camera does not see (a part half hidden from it,
  // a camera's view blocked) is measured from the other camera alone, each stripe point its ray's
  // crossing with the plane. The result says so (Result::cameras_used 1) and its uncertainty
  // holds the plane's share. Off, or without the plane: such a profile is invalid.
  bool one_camera = false;
  // The outlier gate against laser_plane (measure/sheet_outliers.h); off without laser_plane.
  SheetOutlierOptions sheet_outliers;
  // The laser's shading shift of the stripe centres (measure/tilt_bias.h), predicted at each
  // stereo point from a first fit's surface and taken off before the fit is made again; off
  // without laser_plane, and for one-camera profiles (their points are on the plane already).
  TiltBiasOptions tilt_bias;
  // The stereo points a camera sees nearly edge-on, dropped after a first fit
  // (measure/grazing_gate.h); stereo profiles only. Off by default.
  GrazingGateOptions grazing;
  // Each camera's calibration covariance (calib::CameraRecord::covariance). With one, a valid
  // result's budget holds that camera's share (measure/calibration_share.h); without, the share is
  // left out and Result::uncertainty_note says so.
  std::optional<calib::CameraCovariance> left_covariance;
  std::optional<calib::CameraCovariance> right_covariance;
};

// Throws MeasureError naming the field for an option out of range, and for a model without the
// axis direction it requires (check_fit_needs: circle-axis).
void validate(const PipelineOptions& options);

// A stereo pair of laser-on frames and their laser-off frames (which may be empty).
struct StereoFrames {
  cv::Mat left, right, left_off, right_off;
  // Where the part was along its travel when the frames were taken (an encoder's count times its
  // mm a count, or the conveyor's speed times the time since the first profile), mm; used with
  // PipelineOptions::travel_direction.
  double travel_mm = 0.0;
};

// Per-stage counts of one profile of the last measurement, for diagnosis.
struct PipelineStats {
  StripeStats left_stripe;
  StripeStats right_stripe;
  PairingStats pairing;
  TriangulationStats triangulation;
  double mm_per_px = std::numeric_limits<double>::quiet_NaN();     // mean_mm_per_px of its points
  double plane_rms_mm = std::numeric_limits<double>::quiet_NaN();  // RMS off their robust plane
  int cameras_used = 0;  // 2: stereo; 1: one camera's rays through the laser plane
  // Stereo points dropped off the calibrated laser plane (PipelineOptions::sheet_outliers), and
  // the gate's figures; off_sheet 0 and the figures NaN without the plane.
  int off_sheet = 0;
  SheetOutlierStats sheet;
  TiltBiasStats tilt_bias;   // what PipelineOptions::tilt_bias moved
  GrazingGateStats grazing;  // what PipelineOptions::grazing dropped
};

// What the gates compared in the last measurement (NaN where a gate was not reached), for
// diagnosis and for setting their options from a station's normal figures.
struct GateFigures {
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  double mm_per_px = kNaN;          // over all profiles' points
  double scatter_mm = kNaN;         // stripe_noise_px x mm_per_px
  double rms_mm = kNaN;             // the fit's RMS residual
  double rms_limit_mm = kNaN;       // the residual gate's limit
  double plane_rms_mm = kNaN;       // the worst profile's RMS off its plane
  double plane_limit_mm = kNaN;     // the sheet gate's limit
  double rejected_fraction = kNaN;  // the worst profile's share of pairs lost at triangulation
  double rms_ratio() const { return rms_mm / scatter_mm; }  // in units of the scatter
  double plane_ratio() const { return plane_rms_mm / scatter_mm; }
};

// One measurement: stripe centres in both images (after subtracting the laser-off frames),
// epipolar pairs, triangulation, the section fit and the decision. The object owns every buffer
// of the chain and reuses it, so that measurements in a loop do not grow the heap; keep one per
// station (it is not thread-safe; use one per thread). With options.stripe_threads = 2 it also
// owns one worker thread, started by the constructor and joined by the destructor, that extracts
// the right camera's stripes while the calling thread extracts the left.
//
// The result is `invalid` with a reason, and no diameter, when: an image does not match its
// calibration, no stripe is found, a stripe is found in one image only, a stage's work cap is hit
// (the reason names the cap, and the camera for the stripe stage), fewer than
// options.fit.min_points points survive pairing and triangulation, the fit is degenerate (an arc
// under options.fit.min_arc_deg, collinear points) or does not converge, or a plausibility gate
// (PlausibilityOptions) doubts the figure.
class Pipeline {
 public:
  explicit Pipeline(const PipelineOptions& options = {});
  ~Pipeline();
  Pipeline(const Pipeline&) = delete;
  Pipeline& operator=(const Pipeline&) = delete;

  // Images: one channel, 8U, 16U or 32F; the laser-off frames may be empty. measurement_id
  // counts from 1 per Pipeline; captured_at is the time of the call (set it, and cycle_time_ms,
  // from the trigger when that is known) and part_id is left empty for the caller.
  Result measure_pair(const calib::Camera& left, const calib::Camera& right,
                      const cv::Mat& left_image, const cv::Mat& right_image,
                      const cv::Mat& left_off = cv::Mat(), const cv::Mat& right_off = cv::Mat());

  // Several profiles of one part, fitted together: each pair of frames gives its points as in
  // measure_pair, and circle-axis or cylinder fits all of them at once. Frames of a part moving
  // along its axis (or turning) see fresh laser speckle each, so the scatter falls as 1 / sqrt of
  // the number of profiles; a static part shows the same speckle in every frame, and only the
  // sensor's share averages out. The ellipse fits one section: it takes one pair. If any pair
  // fails (no stripe, too few points), the result is invalid and its reason names the pair.
  // n_points and the timings are totals over the pairs.
  Result measure_profiles(const calib::Camera& left, const calib::Camera& right,
                          std::span<const StereoFrames> frames);

  // Allocates and touches the buffers for frames of this size and type (CV_8U, CV_16U or
  // CV_32F) ahead of the first measurement, which is otherwise slower by the page faults of a few
  // tens of megabytes (Steger's derivative images). Call once at start-up.
  void prepare(cv::Size image_size, int type = CV_8U);

  const PipelineOptions& options() const { return options_; }

  // Intermediate results of the last measurement (overlays, snapshots, tests), per profile (pair
  // of frames, 0 for measure_pair); a profile after the one that failed is empty.
  int profiles() const { return profile_count_; }
  const Polylines& left_stripes(int profile = 0) const { return left_lines_.at(profile); }
  const Polylines& right_stripes(int profile = 0) const { return right_lines_.at(profile); }
  const std::vector<StripePair>& pairs(int profile = 0) const { return pairs_.at(profile); }
  const calib::Point3List& points(int profile = 0) const { return points_.at(profile); }
  // Each point's expected error along the section's normal, mm (expected_sigmas), parallel to
  // points(profile), with options.fit.weights kExpected; empty otherwise and for a profile from one
  // camera.
  const std::vector<double>& point_sigmas(int profile = 0) const { return sigmas_.at(profile); }
  // Parallel to points(profile): the index in pairs(profile) of each point's stereo pair, after
  // the gates that dropped points (triangulation, the laser sheet); empty for a profile measured
  // by one camera.
  const std::vector<int>& point_pairs(int profile = 0) const { return kept_.at(profile); }
  const PipelineStats& stats(int profile = 0) const { return stats_.at(profile); }
  const FitResult& fit() const { return fit_; }
  const GateFigures& gates() const { return gates_; }
  const StageTimings& timings() const { return timings_; }

 private:
  void extract(const cv::Mat& image, const cv::Mat& off, Polylines* out, StripeStats* stats);
  void ensure_profiles(int n);
  Result run(const calib::Camera& left, const calib::Camera& right,
             std::span<const StereoFrames> frames);
  // The points of profile i; an invalid result's reason if it has none to fit.
  std::string profile(const calib::Camera& left, const calib::Camera& right,
                      const StereoFrames& frames, int i);

  // The right camera's stripe extraction and half the triangulation on a thread of its own
  // (stripe_threads = 2).
  class Worker;

  PipelineOptions options_;
  // Of options_.stripe.method: for both cameras, or for the left one with a worker.
  std::unique_ptr<StripeExtractor> extractor_;
  std::unique_ptr<Worker> worker_;                 // null with stripe_threads = 1
  std::vector<calib::Triangulated> triangulated_;  // the pairs' triangulation, before the gate
  // With the worker: the first half of the left points' pairs and their triangulation, which
  // the worker makes while this thread makes the second half in pairs_ and triangulated_.
  std::vector<StripePair> worker_pairs_;
  std::vector<calib::Triangulated> worker_triangulated_;
  std::unique_ptr<StereoPairer> pairer_;
  calib::Camera pairer_left_, pairer_right_;  // the cameras pairer_ was made for
  // One entry per profile, grown to the most profiles measured and reused.
  std::vector<Polylines> left_lines_;
  std::vector<Polylines> right_lines_;
  std::vector<std::vector<StripePair>> pairs_;
  std::vector<calib::Point3List> points_;
  // Parallel to points_: the index of each point's pair in pairs_, and its expected sigma.
  std::vector<std::vector<int>> kept_;
  std::vector<std::vector<double>> sigmas_;
  std::vector<PipelineStats> stats_;
  int profile_count_ = 0;
  // options_.fit with the n profiles' expected sigmas (the fits use them where every profile
  // has one per point).
  FitOptions fit_options(int n) const;
  // The plausibility gates after a valid fit: the reason of the first that fails, or empty.
  std::string judge(int n, double diameter_mm);
  // Profile i from one camera's stripe and the laser plane (PipelineOptions::laser_plane), the
  // plane moved by `offset_mm` along its normal and turned by `tilt` (rad, about its in-plane
  // axes) for the uncertainty's share of the plane; "" or why it failed.
  // The laser plane's share of the diameter's standard uncertainty when profiles were measured
  // by one camera.
  double laser_plane_share(const calib::Camera& left, const calib::Camera& right,
                           std::span<const StereoFrames> frames);
  // The outlier gate against the calibrated laser plane on profile i's stereo points: "" or why
  // the profile is invalid.
  std::string drop_off_sheet_points(int i);
  // Whether the tilt-bias correction runs: on, and a laser plane to predict the shift from.
  bool corrects_tilt_bias() const {
    return options_.tilt_bias.enabled && options_.laser_plane.has_value();
  }
  // From the first fit's surface: the stereo profiles' grazing points dropped and the tilt-bias
  // correction of the others, and the fit again (run() calls it when the grazing gate or
  // corrects_tilt_bias() is on). A reason when a profile is left with too few points, else empty.
  std::string refine_from_first_fit(const calib::Camera& left, const calib::Camera& right,
                                    std::span<const StereoFrames> frames);
  // What moves a profile taken travel_mm along the travel back into the part's frame: minus
  // travel_mm along PipelineOptions::travel_direction (zero without one).
  Eigen::Vector3d travel_shift(double travel_mm) const;
  // Moves profile i's points back along PipelineOptions::travel_direction by travel_mm.
  void move_along_travel(int i, double travel_mm);
  std::string one_camera(const calib::Camera& camera, const Polylines& lines, int i,
                         double offset_mm = 0.0, const Eigen::Vector2d& tilt = {0, 0});

  FitResult fit_;
  GateFigures gates_;
  StageTimings timings_;
  std::uint64_t next_id_ = 1;
};

// One-shot convenience (a fresh Pipeline per call).
Result measure_pair(const calib::Camera& left, const calib::Camera& right,
                    const cv::Mat& left_image, const cv::Mat& right_image,
                    const cv::Mat& left_off = cv::Mat(), const cv::Mat& right_off = cv::Mat(),
                    const PipelineOptions& options = {});

}  // namespace station::measure
