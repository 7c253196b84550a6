// The fit models' table, and the names, choice lists and checks built from it.
#include "measure/fit_models.h"

#include <algorithm>
#include <array>
#include <vector>

#include "core/text.h"
#include "measure/fit.h"
#include "measure/fit_circle_axis.h"
#include "measure/fit_cylinder.h"
#include "measure/fit_ellipse.h"

namespace station::measure {

namespace {

// docs/measurement.md compares the models.
//  - ellipse: the seed paper's method (sec. 4.2): the laser plane cuts the cylinder in an ellipse,
//    whose minor axis is the diameter. Needs nothing but the points of one section, and is the
//    least precise on a partial arc: all five ellipse parameters come from the same arc.
//  - circle-axis: the axis direction is known (the fixture holds the part): the points are
//    projected along it onto a plane normal to it, where they lie on a circle of the part's
//    radius. Three parameters instead of five, and about five times tighter on a partial arc
//    (docs/measurement.md, "Fits").
//  - cylinder: axis and radius fitted jointly to one or more profiles, for when the axis is not
//    known (a given one is a start); with several profiles along the part it also measures the
//    axis.
constexpr std::array<FitModelInfo, 3> kModels = {{
    {FitModel::kEllipse, "ellipse",
     "the seed paper's: the section's ellipse, its minor axis the diameter (one profile)",
     AxisUse::kUnused, 1, 1, &fit_ellipse_profiles},
    {FitModel::kCircleAxis, "circle-axis",
     "a circle across the known axis direction: the tightest on a partial arc", AxisUse::kRequired,
     1, kAnyProfileCount, &fit_circle_axis_profiles},
    {FitModel::kCylinder, "cylinder",
     "the axis and the radius fitted together, for an axis that is not known", AxisUse::kStart, 1,
     kAnyProfileCount, &fit_cylinder},
}};

}  // namespace

std::span<const FitModelInfo> fit_models() { return kModels; }

const FitModelInfo& fit_model_info(FitModel model) {
  for (const auto& m : kModels) {
    if (m.model == model) return m;
  }
  return kModels.front();
}

const FitModelInfo* find_fit_model(std::string_view name) {
  for (const auto& m : kModels) {
    if (m.name == name) return &m;
  }
  return nullptr;
}

std::string_view to_string(FitModel model) { return fit_model_info(model).name; }

std::optional<FitModel> parse_fit_model(std::string_view name) {
  if (const FitModelInfo* m = find_fit_model(name)) return m->model;
  return std::nullopt;
}

std::string fit_model_names(const std::function<bool(const FitModelInfo&)>& keep,
                            std::string_view quote, NameOrder order) {
  std::vector<std::string_view> names;
  for (const auto& m : kModels) {
    if (!keep || keep(m)) names.push_back(m.name);
  }
  if (order == NameOrder::kAlphabetical) std::sort(names.begin(), names.end());
  return choice_list(names, std::identity{}, quote);
}

std::string fit_model_choices(std::string_view quote, NameOrder order) {
  return fit_model_names({}, quote, order);
}

std::string check_fit_needs(const FitModelInfo& model, std::optional<int> profiles, bool has_axis,
                            const FitNeedMessages& messages, AxisRule rule) {
  const bool needs_axis = model.axis == AxisUse::kRequired ||
                          (rule == AxisRule::kWhereUsed && model.axis != AxisUse::kUnused);
  if (needs_axis && !has_axis) return messages.missing_axis(model);
  if (profiles && !model.takes(*profiles)) return messages.wrong_profile_count(model, *profiles);
  return {};
}

}  // namespace station::measure
