// Measurement decision and the result's JSON form.
#include "measure/result.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <iterator>
#include <utility>

#include <nlohmann/json.hpp>

#include "measure/error.h"

namespace station::measure {

std::string_view to_string(Decision decision) {
  switch (decision) {
    case Decision::kPass:
      return "pass";
    case Decision::kFailLow:
      return "fail-low";
    case Decision::kFailHigh:
      return "fail-high";
    case Decision::kInvalid:
      return "invalid";
  }
  return "invalid";
}

std::optional<Decision> parse_decision(std::string_view name) {
  if (name == "pass") return Decision::kPass;
  if (name == "fail-low") return Decision::kFailLow;
  if (name == "fail-high") return Decision::kFailHigh;
  if (name == "invalid") return Decision::kInvalid;
  return std::nullopt;
}

bool Tolerance::configured() const {
  return std::isfinite(nominal_mm) && std::isfinite(tolerance_mm);
}

void validate(const Tolerance& t) {
  const bool has_nominal = !std::isnan(t.nominal_mm);
  const bool has_tolerance = !std::isnan(t.tolerance_mm);
  if (has_nominal != has_tolerance) {
    throw MeasureError("give both the nominal diameter and its tolerance, or neither");
  }
  if (has_nominal && !(std::isfinite(t.nominal_mm) && t.nominal_mm > 0.0)) {
    throw MeasureError("the nominal diameter must be a positive number of mm");
  }
  if (has_tolerance && !(std::isfinite(t.tolerance_mm) && t.tolerance_mm >= 0.0)) {
    throw MeasureError("the diameter tolerance must be a non-negative number of mm");
  }
}

Decision decide(double diameter_mm, const Tolerance& t) {
  if (!std::isfinite(diameter_mm)) return Decision::kInvalid;
  if (!t.configured()) return Decision::kPass;
  if (std::abs(diameter_mm - t.nominal_mm) <= t.tolerance_mm) return Decision::kPass;
  return diameter_mm < t.nominal_mm ? Decision::kFailLow : Decision::kFailHigh;
}

void set_uncertainty(Result& r, std::vector<UncertaintyComponent> budget) {
  double sum = 0.0;
  for (const UncertaintyComponent& c : budget) sum += c.mm * c.mm;
  r.uncertainty_budget = std::move(budget);
  r.uncertainty_mm = std::sqrt(sum);
  r.expanded_uncertainty_mm = r.coverage_factor * r.uncertainty_mm;
}

Result invalid_result(std::string reason) {
  Result r;
  r.decision = Decision::kInvalid;
  r.reason = std::move(reason);
  return r;
}

std::string format_timestamp(std::chrono::system_clock::time_point t) {
  using namespace std::chrono;
  const auto us = duration_cast<microseconds>(t.time_since_epoch()).count();
  std::time_t seconds = static_cast<std::time_t>(us / 1000000);
  long long micros = us % 1000000;
  if (micros < 0) {
    micros += 1000000;
    --seconds;
  }
  std::tm tm{};
  gmtime_r(&seconds, &tm);
  char buf[96];
  std::snprintf(buf, sizeof(buf), "%04d-%02d-%02dT%02d:%02d:%02d.%06lldZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec, micros);
  return buf;
}

std::chrono::system_clock::time_point parse_timestamp(std::string_view text) {
  const std::string s(text);
  std::tm tm{};
  int consumed = 0;
  if (std::sscanf(s.c_str(), "%4d-%2d-%2dT%2d:%2d:%2d%n", &tm.tm_year, &tm.tm_mon, &tm.tm_mday,
                  &tm.tm_hour, &tm.tm_min, &tm.tm_sec, &consumed) != 6) {
    throw MeasureError("timestamp '" + s + "' is not ISO 8601 (YYYY-MM-DDTHH:MM:SS[.ffffff]Z)");
  }
  long long micros = 0;
  size_t i = static_cast<size_t>(consumed);
  if (i < s.size() && s[i] == '.') {
    ++i;
    int digits = 0;
    while (i < s.size() && std::isdigit(static_cast<unsigned char>(s[i]))) {
      if (digits < 6) micros = micros * 10 + (s[i] - '0');
      ++digits;
      ++i;
    }
    if (digits == 0) throw MeasureError("timestamp '" + s + "' has an empty fraction");
    for (; digits < 6; ++digits) micros *= 10;
  }
  if (i + 1 != s.size() || s[i] != 'Z') {
    throw MeasureError("timestamp '" + s + "' must end in Z (UTC)");
  }
  tm.tm_year -= 1900;
  tm.tm_mon -= 1;
  const std::time_t seconds = timegm(&tm);
  return std::chrono::system_clock::time_point(std::chrono::seconds(seconds) +
                                               std::chrono::microseconds(micros));
}

namespace {

nlohmann::json number(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }

const nlohmann::json& field(const nlohmann::json& j, const char* key) {
  if (!j.contains(key))
    throw MeasureError(std::string("measurement result: missing key '") + key + "'");
  return j.at(key);
}

double get_number(const nlohmann::json& j, const char* key) {
  const auto& v = field(j, key);
  if (v.is_null()) return std::numeric_limits<double>::quiet_NaN();
  if (!v.is_number()) {
    throw MeasureError(std::string("measurement result: '") + key + "' must be a number or null");
  }
  return v.get<double>();
}

std::string get_string(const nlohmann::json& j, const char* key) {
  const auto& v = field(j, key);
  if (!v.is_string()) {
    throw MeasureError(std::string("measurement result: '") + key + "' must be a string");
  }
  return v.get<std::string>();
}

// Where a component's name stands in the budget: the documented ones in their order, others after.
int budget_rank(const std::string& name) {
  const char* known[] = {kStripeNoiseComponent, kLeftCameraComponent, kRightCameraComponent,
                         kLaserPlaneComponent};
  const auto it = std::find(std::begin(known), std::end(known), name);
  return static_cast<int>(it - std::begin(known));
}

}  // namespace

void to_json(nlohmann::json& j, const Result& r) {
  j = nlohmann::json{
      {"diameter_mm", number(r.diameter_mm)},
      {"uncertainty_mm", number(r.uncertainty_mm)},
      {"major_axis_mm", number(r.major_axis_mm)},
      {"model", r.model},
      {"n_points", r.n_points},
      {"n_profiles", r.n_profiles},
      {"cameras_used", r.cameras_used},
      {"uncertainty_budget", nlohmann::json::object()},
      {"uncertainty_note", r.uncertainty_note},
      {"coverage_factor", number(r.coverage_factor)},
      {"expanded_uncertainty_mm", number(r.expanded_uncertainty_mm)},
      {"rms_fit_mm", number(r.rms_fit_mm)},
      {"arc_deg", number(r.arc_deg)},
      {"decision", std::string(to_string(r.decision))},
      {"reason", r.reason},
      {"measurement_id", r.measurement_id},
      {"part_id", r.part_id},
      {"captured_at", format_timestamp(r.captured_at)},
      {"completed_at", format_timestamp(r.completed_at)},
      {"cycle_time_ms", r.cycle_time_ms},
      {"nominal_mm", number(r.nominal_mm)},
      {"tolerance_mm", number(r.tolerance_mm)},
      {"timings_ms",
       {{"stripe_left", r.timings.stripe_left_ms},
        {"stripe_right", r.timings.stripe_right_ms},
        {"stripes", r.timings.stripe_ms},
        {"pairing", r.timings.pairing_ms},
        {"triangulation", r.timings.triangulation_ms},
        {"fit", r.timings.fit_ms},
        {"total", r.timings.total_ms}}},
  };
  for (const UncertaintyComponent& c : r.uncertainty_budget) {
    j["uncertainty_budget"][c.name] = number(c.mm);
  }
}

void from_json(const nlohmann::json& j, Result& r) {
  if (!j.is_object()) throw MeasureError("measurement result: expected a JSON object");
  r.diameter_mm = get_number(j, "diameter_mm");
  r.uncertainty_mm = get_number(j, "uncertainty_mm");
  r.major_axis_mm = get_number(j, "major_axis_mm");
  r.model = get_string(j, "model");
  const auto& n = field(j, "n_points");
  if (!n.is_number_integer())
    throw MeasureError("measurement result: 'n_points' must be an integer");
  r.n_points = n.get<int>();
  if (j.contains("n_profiles")) {  // optional: results written before it existed had one
    const auto& np = j.at("n_profiles");
    if (!np.is_number_integer() || np.get<long long>() < 0) {
      throw MeasureError("measurement result: 'n_profiles' must be a non-negative integer");
    }
    r.n_profiles = np.get<int>();
  } else {
    r.n_profiles = r.n_points > 0 ? 1 : 0;
  }
  r.cameras_used = 2;  // optional: results written before it existed were stereo
  if (j.contains("cameras_used")) {
    const auto& c = j.at("cameras_used");
    if (!c.is_number_integer() || c.get<long long>() < 1 || c.get<long long>() > 2) {
      throw MeasureError("measurement result: 'cameras_used' must be 1 or 2");
    }
    r.cameras_used = c.get<int>();
  }
  // Optional: results written before the budget had none.
  r.uncertainty_budget.clear();
  if (j.contains("uncertainty_budget")) {
    const auto& b = j.at("uncertainty_budget");
    if (!b.is_object()) {
      throw MeasureError(
          "measurement result: 'uncertainty_budget' must be an object (component name -> mm)");
    }
    for (const auto& [name, value] : b.items()) {
      if (!value.is_null() && !value.is_number()) {
        throw MeasureError("measurement result: uncertainty_budget '" + name +
                           "' must be a number (mm) or null");
      }
      r.uncertainty_budget.push_back({name, value.is_null() ? Result::kNaN : value.get<double>()});
    }
    std::stable_sort(r.uncertainty_budget.begin(), r.uncertainty_budget.end(),
                     [](const UncertaintyComponent& a, const UncertaintyComponent& b) {
                       return budget_rank(a.name) < budget_rank(b.name);
                     });
  }
  r.uncertainty_note = j.contains("uncertainty_note") ? get_string(j, "uncertainty_note") : "";
  r.coverage_factor =
      j.contains("coverage_factor") ? get_number(j, "coverage_factor") : kCoverageFactor;
  r.expanded_uncertainty_mm = j.contains("expanded_uncertainty_mm")
                                  ? get_number(j, "expanded_uncertainty_mm")
                                  : Result::kNaN;
  r.rms_fit_mm = get_number(j, "rms_fit_mm");
  r.arc_deg = get_number(j, "arc_deg");
  const std::string decision = get_string(j, "decision");
  const auto d = parse_decision(decision);
  if (!d) {
    throw MeasureError("measurement result: decision '" + decision +
                       "' is not one of pass, fail-low, fail-high, invalid");
  }
  r.decision = *d;
  r.reason = get_string(j, "reason");
  if (j.contains("measurement_id")) {
    const auto& id = j.at("measurement_id");
    if (!id.is_number_unsigned() && !(id.is_number_integer() && id.get<long long>() >= 0)) {
      throw MeasureError("measurement result: 'measurement_id' must be a non-negative integer");
    }
    r.measurement_id = id.get<std::uint64_t>();
  }
  if (j.contains("part_id")) r.part_id = get_string(j, "part_id");
  if (j.contains("captured_at")) r.captured_at = parse_timestamp(get_string(j, "captured_at"));
  if (j.contains("completed_at")) r.completed_at = parse_timestamp(get_string(j, "completed_at"));
  if (j.contains("cycle_time_ms")) r.cycle_time_ms = get_number(j, "cycle_time_ms");
  if (j.contains("nominal_mm")) r.nominal_mm = get_number(j, "nominal_mm");
  if (j.contains("tolerance_mm")) r.tolerance_mm = get_number(j, "tolerance_mm");
  if (j.contains("timings_ms")) {
    const auto& t = j.at("timings_ms");
    if (!t.is_object()) throw MeasureError("measurement result: 'timings_ms' must be an object");
    r.timings.stripe_left_ms = t.value("stripe_left", 0.0);
    r.timings.stripe_right_ms = t.value("stripe_right", 0.0);
    r.timings.stripe_ms = t.value("stripes", 0.0);
    r.timings.pairing_ms = t.value("pairing", 0.0);
    r.timings.triangulation_ms = t.value("triangulation", 0.0);
    r.timings.fit_ms = t.value("fit", 0.0);
    r.timings.total_ms = t.value("total", 0.0);
  }
}

}  // namespace station::measure
