// The measurement result: diameter, uncertainty, decision, and its JSON form.
#pragma once

#include <chrono>
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json_fwd.hpp>

namespace station::measure {

enum class Decision { kPass, kFailLow, kFailHigh, kInvalid };
std::string_view to_string(Decision decision);  // "pass", "fail-low", "fail-high", "invalid"
std::optional<Decision> parse_decision(std::string_view name);

// The part's specification: it passes when |diameter - nominal| <= tolerance.
struct Tolerance {
  double nominal_mm = std::numeric_limits<double>::quiet_NaN();
  double tolerance_mm = std::numeric_limits<double>::quiet_NaN();
  // Without a nominal and a tolerance every valid measurement passes.
  bool configured() const;
};

// Throws MeasureError for a negative or non-finite tolerance, or a tolerance without a nominal.
void validate(const Tolerance& tolerance);

// pass, fail-low (below nominal - tolerance) or fail-high (above nominal + tolerance); invalid
// for a non-finite diameter.
Decision decide(double diameter_mm, const Tolerance& tolerance);

// Wall-clock time of each stage of one measurement, milliseconds.
struct StageTimings {
  double stripe_left_ms = 0.0;   // the left camera's stripe extraction
  double stripe_right_ms = 0.0;  // the right camera's
  double pairing_ms = 0.0;
  double triangulation_ms = 0.0;
  double fit_ms = 0.0;
  double total_ms = 0.0;
  // The stripe stage's wall time, both cameras: their sum on one thread, about the larger of the
  // two with PipelineOptions::stripe_threads = 2 (the cameras at once).
  double stripe_ms = 0.0;
};

// One component of the uncertainty budget: a source and the diameter's standard uncertainty from
// it alone, mm. The names (docs/measurement.md, "Uncertainty budget"):
// - "stripe noise": the fit's own uncertainty from the scatter of the points (the stripe
//   centres' noise through triangulation);
// - "left camera", "right camera": that camera's calibration covariance, propagated
//   (measure/calibration_share.h);
// - "laser plane": the calibrated laser plane's offset and tilt, in one-camera profiles only.
struct UncertaintyComponent {
  std::string name;
  double mm = std::numeric_limits<double>::quiet_NaN();
  bool operator==(const UncertaintyComponent&) const = default;
};
inline constexpr const char* kStripeNoiseComponent = "stripe noise";
inline constexpr const char* kLeftCameraComponent = "left camera";
inline constexpr const char* kRightCameraComponent = "right camera";
inline constexpr const char* kLaserPlaneComponent = "laser plane";
// The coverage factor of the expanded uncertainty: k = 2, about 95% for a normal distribution
// (GUM, JCGM 100:2008, 6.3.3).
inline constexpr double kCoverageFactor = 2.0;

struct Result {
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  double diameter_mm = kNaN;
  // Standard uncertainty (1 sigma) of the diameter: the quadrature sum of uncertainty_budget.
  double uncertainty_mm = kNaN;
  // Its components, in the order above; a source without figures is left out and named in
  // uncertainty_note (e.g. cameras whose calibration file has no covariance).
  std::vector<UncertaintyComponent> uncertainty_budget;
  std::string uncertainty_note;
  double coverage_factor = kCoverageFactor;
  double expanded_uncertainty_mm = kNaN;  // coverage_factor x uncertainty_mm
  double major_axis_mm = kNaN;            // of the section ellipse in the laser plane
  std::string model;                      // "ellipse", "circle-axis" or "cylinder"
  int n_points = 0;                       // 3D points in the fit
  int n_profiles = 0;                     // profiles (stereo pairs of frames) fitted together
  // 2: every profile seen by both cameras; 1 (degraded): a profile seen by one camera only,
  // measured from its rays through the calibrated laser plane (PipelineOptions::laser_plane).
  int cameras_used = 2;
  double rms_fit_mm = kNaN;  // RMS orthogonal residual of the fit
  double arc_deg = kNaN;     // lit arc around the axis
  Decision decision = Decision::kInvalid;
  std::string reason;  // why invalid; empty otherwise
  std::uint64_t measurement_id = 0;
  std::string part_id;
  std::chrono::system_clock::time_point captured_at{};   // the frames' time (the trigger)
  std::chrono::system_clock::time_point completed_at{};  // when the result was ready
  double cycle_time_ms = 0.0;                            // captured_at to completed_at
  double nominal_mm = kNaN;
  double tolerance_mm = kNaN;
  StageTimings timings;

  bool valid() const { return decision != Decision::kInvalid; }
};

// Sets uncertainty_budget, uncertainty_mm (their quadrature sum) and expanded_uncertainty_mm
// (coverage_factor times it).
void set_uncertainty(Result& result, std::vector<UncertaintyComponent> budget);

// An invalid result: the reason set, every measured number NaN (never one that looks valid).
Result invalid_result(std::string reason);

// JSON with the keys diameter_mm, uncertainty_mm, major_axis_mm, model, n_points, n_profiles,
// cameras_used (optional on reading: 2), uncertainty_budget (an object, component name -> mm),
// uncertainty_note, coverage_factor and expanded_uncertainty_mm (all four optional on reading:
// results written before them had none),
// rms_fit_mm, arc_deg, decision, reason, measurement_id, part_id, captured_at, completed_at (ISO
// 8601 UTC with microseconds), cycle_time_ms, nominal_mm, tolerance_mm and timings_ms. NaN is null.
// nlohmann's ADL hooks: `nlohmann::json j = result;`, `j.get<Result>()`.
void to_json(nlohmann::json& j, const Result& result);
// Throws MeasureError naming the key for a missing or mistyped field; timings are optional.
void from_json(const nlohmann::json& j, Result& result);

// "2024-05-01T12:00:00.123456Z" and back; parse throws MeasureError on a malformed string.
std::string format_timestamp(std::chrono::system_clock::time_point t);
std::chrono::system_clock::time_point parse_timestamp(std::string_view text);

}  // namespace station::measure
