// The fit models' table: one entry per model, names, choice lists and the needs' check.
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "measure/fit.h"
#include "measure/fit_models.h"

namespace station::measure {
namespace {

TEST(FitModels, OneEntryPerModelInTheEnumsOrder) {
  const auto models = fit_models();
  ASSERT_EQ(models.size(), 3u);
  for (size_t i = 0; i < models.size(); ++i) {
    EXPECT_EQ(static_cast<size_t>(models[i].model), i);
    EXPECT_EQ(&fit_model_info(models[i].model), &models[i]);
    EXPECT_EQ(find_fit_model(models[i].name), &models[i]);
    EXPECT_EQ(parse_fit_model(to_string(models[i].model)), models[i].model);
    EXPECT_FALSE(models[i].summary.empty());
    EXPECT_NE(models[i].fit, nullptr);
    EXPECT_GE(models[i].min_profiles, 1);
    EXPECT_GE(models[i].max_profiles, models[i].min_profiles);
  }
  EXPECT_EQ(find_fit_model("circle"), nullptr);
  EXPECT_EQ(parse_fit_model("Ellipse"), std::nullopt);
}

TEST(FitModels, NeedsAsTheModelsHaveThem) {
  const FitModelInfo& ellipse = fit_model_info(FitModel::kEllipse);
  const FitModelInfo& circle = fit_model_info(FitModel::kCircleAxis);
  const FitModelInfo& cylinder = fit_model_info(FitModel::kCylinder);
  EXPECT_EQ(ellipse.name, "ellipse");
  EXPECT_EQ(circle.name, "circle-axis");
  EXPECT_EQ(cylinder.name, "cylinder");
  EXPECT_EQ(ellipse.axis, AxisUse::kUnused);
  EXPECT_EQ(circle.axis, AxisUse::kRequired);
  EXPECT_EQ(cylinder.axis, AxisUse::kStart);
  EXPECT_TRUE(ellipse.takes(1));
  EXPECT_FALSE(ellipse.takes(2));
  EXPECT_FALSE(ellipse.takes(0));
  EXPECT_TRUE(circle.takes(7));
  EXPECT_TRUE(cylinder.takes(7));
}

TEST(FitModels, ChoiceLists) {
  EXPECT_EQ(fit_model_choices(), "ellipse, circle-axis or cylinder");
  EXPECT_EQ(fit_model_choices("\"", NameOrder::kAlphabetical),
            "\"circle-axis\", \"cylinder\" or \"ellipse\"");
  EXPECT_EQ(fit_model_names([](const FitModelInfo& m) { return m.max_profiles > 1; }),
            "circle-axis or cylinder");
  EXPECT_EQ(fit_model_names([](const FitModelInfo& m) { return m.axis == AxisUse::kUnused; }),
            "ellipse");
  EXPECT_EQ(fit_model_names([](const FitModelInfo&) { return false; }), "");
}

TEST(FitModels, TheCheckFindsTheFirstUnmetNeed) {
  const FitNeedMessages words{
      [](const FitModelInfo& m) { return "axis for " + std::string(m.name); },
      [](const FitModelInfo& m, int n) {
        return std::to_string(n) + " profiles for " + std::string(m.name);
      }};
  const FitModelInfo& ellipse = fit_model_info(FitModel::kEllipse);
  const FitModelInfo& circle = fit_model_info(FitModel::kCircleAxis);
  const FitModelInfo& cylinder = fit_model_info(FitModel::kCylinder);
  EXPECT_EQ(check_fit_needs(ellipse, 1, false, words), "");
  EXPECT_EQ(check_fit_needs(ellipse, 3, true, words), "3 profiles for ellipse");
  EXPECT_EQ(check_fit_needs(ellipse, std::nullopt, false, words), "");
  EXPECT_EQ(check_fit_needs(circle, 3, false, words), "axis for circle-axis");
  EXPECT_EQ(check_fit_needs(circle, 3, true, words), "");
  EXPECT_EQ(check_fit_needs(circle, 0, true, words), "0 profiles for circle-axis");
  EXPECT_EQ(check_fit_needs(cylinder, 3, false, words), "");
  // A station gives every model that uses the axis its axis.
  EXPECT_EQ(check_fit_needs(cylinder, 3, false, words, AxisRule::kWhereUsed), "axis for cylinder");
  EXPECT_EQ(check_fit_needs(ellipse, 1, false, words, AxisRule::kWhereUsed), "");
}

TEST(FitModels, FitProfilesWordsTheUnmetNeeds) {
  const std::vector<calib::Point3List> two(2);
  FitOptions o;
  const FitResult no_axis = fit_profiles(FitModel::kCircleAxis, two, o);
  EXPECT_FALSE(no_axis.valid);
  EXPECT_EQ(no_axis.reason,
            "the circle-axis model needs the axis direction; configure it or use ellipse");
  const FitResult several = fit_profiles(FitModel::kEllipse, two, o);
  EXPECT_FALSE(several.valid);
  EXPECT_EQ(several.reason,
            "the ellipse model fits exactly one profile (one laser plane); use cylinder for "
            "several");
  EXPECT_EQ(fit_profiles(FitModel::kCylinder, {}, o).reason,
            "no profiles to fit: give at least one");
  try {
    fit_by_name("circle", two, o);
    ADD_FAILURE() << "no error for an unknown model";
  } catch (const std::exception& e) {
    EXPECT_EQ(std::string(e.what()),
              "unknown fit model 'circle'; choose ellipse, circle-axis or cylinder");
  }
}

}  // namespace
}  // namespace station::measure
