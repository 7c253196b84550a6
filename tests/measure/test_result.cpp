// The measurement result: decision against the tolerance, JSON form, timestamps.
#include <chrono>
#include <cmath>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "measure/error.h"
#include "measure/result.h"

namespace station::measure {
namespace {

TEST(Decision, StandardMeaningOfTheTolerance) {
  const Tolerance t{101.417, 0.020};
  EXPECT_EQ(decide(101.417, t), Decision::kPass);
  EXPECT_EQ(decide(101.437, t), Decision::kPass);  // |d - nominal| <= tolerance passes
  EXPECT_EQ(decide(101.397, t), Decision::kPass);
  EXPECT_EQ(decide(101.4371, t), Decision::kFailHigh);
  EXPECT_EQ(decide(101.3969, t), Decision::kFailLow);
  EXPECT_EQ(decide(std::nan(""), t), Decision::kInvalid);
  EXPECT_EQ(decide(INFINITY, t), Decision::kInvalid);
  // Without a specification every valid measurement passes.
  EXPECT_EQ(decide(12.0, Tolerance{}), Decision::kPass);
  EXPECT_FALSE(Tolerance{}.configured());
}

TEST(Decision, NamesAndBadTolerances) {
  for (Decision d :
       {Decision::kPass, Decision::kFailLow, Decision::kFailHigh, Decision::kInvalid}) {
    EXPECT_EQ(parse_decision(to_string(d)), d);
  }
  EXPECT_EQ(to_string(Decision::kFailLow), "fail-low");
  EXPECT_FALSE(parse_decision("ok").has_value());
  EXPECT_THROW(validate(Tolerance{101.0, -0.1}), MeasureError);
  EXPECT_THROW(validate(Tolerance{101.0, std::nan("")}), MeasureError);
  EXPECT_THROW(validate(Tolerance{-1.0, 0.1}), MeasureError);
  EXPECT_NO_THROW(validate(Tolerance{}));
  EXPECT_NO_THROW(validate(Tolerance{101.0, 0.0}));
}

Result sample() {
  Result r;
  r.diameter_mm = 101.4185;
  r.uncertainty_mm = 0.0047;
  r.major_axis_mm = 102.98;
  r.model = "circle-axis";
  r.n_points = 307;
  r.rms_fit_mm = 0.0116;
  r.arc_deg = 137.4;
  r.decision = Decision::kPass;
  r.measurement_id = 42;
  r.part_id = "P-2024-0001";
  r.captured_at =
      std::chrono::system_clock::time_point(std::chrono::microseconds(1714564800123456));
  r.completed_at = r.captured_at + std::chrono::microseconds(2500);
  r.cycle_time_ms = 2.5;
  r.nominal_mm = 101.4;
  r.tolerance_mm = 0.05;
  r.timings.stripe_left_ms = 0.7;
  r.timings.stripe_ms = 0.9;
  r.timings.total_ms = 2.4;
  return r;
}

TEST(Json, KeysAndRoundTrip) {
  const Result r = sample();
  const nlohmann::json j = r;
  for (const char* key :
       {"diameter_mm", "uncertainty_mm", "major_axis_mm", "model", "n_points", "cameras_used",
        "rms_fit_mm", "arc_deg", "decision", "reason", "measurement_id", "part_id", "captured_at",
        "completed_at", "cycle_time_ms", "nominal_mm", "tolerance_mm", "timings_ms"}) {
    EXPECT_TRUE(j.contains(key)) << key;
  }
  EXPECT_EQ(j.at("decision"), "pass");
  EXPECT_EQ(j.at("captured_at"), "2024-05-01T12:00:00.123456Z");
  const Result back = nlohmann::json::parse(j.dump()).get<Result>();
  EXPECT_EQ(back.diameter_mm, r.diameter_mm);
  EXPECT_EQ(back.uncertainty_mm, r.uncertainty_mm);
  EXPECT_EQ(back.model, r.model);
  EXPECT_EQ(back.n_points, r.n_points);
  EXPECT_EQ(back.decision, r.decision);
  EXPECT_EQ(back.measurement_id, r.measurement_id);
  EXPECT_EQ(back.part_id, r.part_id);
  EXPECT_EQ(back.captured_at, r.captured_at);
  EXPECT_EQ(back.completed_at, r.completed_at);
  EXPECT_EQ(back.timings.stripe_left_ms, r.timings.stripe_left_ms);
  EXPECT_EQ(back.timings.stripe_ms, r.timings.stripe_ms);
  EXPECT_EQ(back.cameras_used, 2);
  Result degraded = r;
  degraded.cameras_used = 1;
  EXPECT_EQ(nlohmann::json(degraded).get<Result>().cameras_used, 1);
  // Results written before cameras_used existed were stereo.
  nlohmann::json old = j;
  old.erase("cameras_used");
  EXPECT_EQ(old.get<Result>().cameras_used, 2);
}

TEST(Json, InvalidResultsCarryNullsAndTheReason) {
  const Result r = invalid_result("laser stripe found in the left image only");
  const nlohmann::json j = r;
  EXPECT_TRUE(j.at("diameter_mm").is_null());
  EXPECT_TRUE(j.at("uncertainty_mm").is_null());
  EXPECT_EQ(j.at("decision"), "invalid");
  EXPECT_EQ(j.at("reason"), "laser stripe found in the left image only");
  const Result back = j.get<Result>();
  EXPECT_TRUE(std::isnan(back.diameter_mm));
  EXPECT_FALSE(back.valid());
}

TEST(Json, MalformedInputNamesTheKey) {
  nlohmann::json j = sample();
  j.erase("decision");
  try {
    j.get<Result>();
    FAIL() << "no exception";
  } catch (const MeasureError& e) {
    EXPECT_NE(std::string(e.what()).find("'decision'"), std::string::npos) << e.what();
  }
  j = sample();
  j["decision"] = "maybe";
  EXPECT_THROW(j.get<Result>(), MeasureError);
  j = sample();
  j["diameter_mm"] = "101.4";
  EXPECT_THROW(j.get<Result>(), MeasureError);
  j = sample();
  j["captured_at"] = "yesterday";
  EXPECT_THROW(j.get<Result>(), MeasureError);
  for (const nlohmann::json& bad : {nlohmann::json(0), nlohmann::json(3), nlohmann::json("2")}) {
    j = sample();
    j["cameras_used"] = bad;
    try {
      j.get<Result>();
      ADD_FAILURE() << "cameras_used " << bad.dump() << " accepted";
    } catch (const MeasureError& e) {
      EXPECT_NE(std::string(e.what()).find("'cameras_used' must be 1 or 2"), std::string::npos)
          << e.what();
    }
  }
  EXPECT_THROW(nlohmann::json::array().get<Result>(), MeasureError);
}

TEST(Json, UncertaintyBudgetRoundTripsAndIsOptional) {
  Result r = sample();
  // A one-camera profile's budget: every component, in the documented order.
  set_uncertainty(r, {{kStripeNoiseComponent, 0.0030},
                      {kLeftCameraComponent, 0.0040},
                      {kRightCameraComponent, 0.0012},
                      {kLaserPlaneComponent, 0.0090}});
  const double sum =
      std::sqrt(0.0030 * 0.0030 + 0.0040 * 0.0040 + 0.0012 * 0.0012 + 0.0090 * 0.0090);
  EXPECT_NEAR(r.uncertainty_mm, sum, 1e-15);
  EXPECT_EQ(r.coverage_factor, 2.0);
  EXPECT_NEAR(r.expanded_uncertainty_mm, 2.0 * sum, 1e-15);
  r.uncertainty_note = "no covariance in the calibration file";
  const nlohmann::json j = r;
  ASSERT_TRUE(j.at("uncertainty_budget").is_object());
  EXPECT_EQ(j.at("uncertainty_budget").at("left camera"), 0.0040);
  EXPECT_EQ(j.at("uncertainty_budget").at("laser plane"), 0.0090);
  EXPECT_EQ(j.at("coverage_factor"), 2.0);
  EXPECT_EQ(j.at("expanded_uncertainty_mm"), r.expanded_uncertainty_mm);
  const Result back = nlohmann::json::parse(j.dump()).get<Result>();
  // JSON objects have no order: the reader puts the components back in the documented one.
  EXPECT_EQ(back.uncertainty_budget, r.uncertainty_budget);
  EXPECT_EQ(back.expanded_uncertainty_mm, r.expanded_uncertainty_mm);
  EXPECT_EQ(back.coverage_factor, r.coverage_factor);
  EXPECT_EQ(back.uncertainty_note, r.uncertainty_note);
  // Results written before the budget load without one.
  nlohmann::json old = j;
  for (const char* key :
       {"uncertainty_budget", "uncertainty_note", "coverage_factor", "expanded_uncertainty_mm"}) {
    old.erase(key);
  }
  const Result before = old.get<Result>();
  EXPECT_TRUE(before.uncertainty_budget.empty());
  EXPECT_TRUE(std::isnan(before.expanded_uncertainty_mm));
  EXPECT_EQ(before.uncertainty_mm, r.uncertainty_mm);
  // A budget that is not an object, or a component that is not a number, is named.
  nlohmann::json bad = j;
  bad["uncertainty_budget"] = nlohmann::json::array();
  EXPECT_THROW(bad.get<Result>(), MeasureError);
  bad = j;
  bad["uncertainty_budget"]["left camera"] = "small";
  try {
    bad.get<Result>();
    ADD_FAILURE() << "a string component accepted";
  } catch (const MeasureError& e) {
    EXPECT_NE(std::string(e.what()).find("uncertainty_budget 'left camera'"), std::string::npos)
        << e.what();
  }
  // An invalid result has no budget and a null expanded uncertainty.
  const nlohmann::json invalid = invalid_result("no stripe");
  EXPECT_TRUE(invalid.at("uncertainty_budget").empty());
  EXPECT_TRUE(invalid.at("expanded_uncertainty_mm").is_null());
}

TEST(Timestamps, FormatAndParse) {
  using namespace std::chrono;
  const auto t = system_clock::time_point(microseconds(1714564800000001));
  EXPECT_EQ(format_timestamp(t), "2024-05-01T12:00:00.000001Z");
  EXPECT_EQ(parse_timestamp("2024-05-01T12:00:00.000001Z"), t);
  EXPECT_EQ(parse_timestamp("2024-05-01T12:00:00Z"), t - microseconds(1));
  EXPECT_EQ(parse_timestamp("2024-05-01T12:00:00.5Z"), t + microseconds(499999));
  EXPECT_THROW(parse_timestamp("2024-05-01 12:00:00"), MeasureError);
  EXPECT_THROW(parse_timestamp("2024-05-01T12:00:00+02:00"), MeasureError);
  EXPECT_EQ(format_timestamp(system_clock::time_point{}), "1970-01-01T00:00:00.000000Z");
}

}  // namespace
}  // namespace station::measure
