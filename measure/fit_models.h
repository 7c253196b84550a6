// The fit models as one table: each model's name, summary, needs and function, and the checks and
// choice lists that callers build from it.
#pragma once

#include <functional>
#include <limits>
#include <optional>
#include <span>
#include <string>
#include <string_view>

#include "calib/dlt.h"

namespace station::measure {

// The models (docs/measurement.md compares them; fit_models.cpp says what each needs). The table
// of fit_models() holds one entry per value, in this order.
enum class FitModel { kEllipse, kCircleAxis, kCylinder };

struct FitOptions;
struct FitResult;

// How a model uses FitOptions::axis_direction.
enum class AxisUse {
  kUnused,    // ignored
  kStart,     // optional: a start, the fit measures the axis itself
  kRequired,  // the fit is across a known axis: no result without it
};

// A model's fit: called with valid options, a profile count the model takes and the axis it needs.
using FitFunction = FitResult (*)(std::span<const calib::Point3List> profiles,
                                  const FitOptions& options);

constexpr int kAnyProfileCount = std::numeric_limits<int>::max();

struct FitModelInfo {
  FitModel model;
  std::string_view name;     // as configured and on the command line
  std::string_view summary;  // one line, for help texts
  AxisUse axis;
  int min_profiles;
  int max_profiles;  // kAnyProfileCount: no limit
  FitFunction fit;

  bool takes(int profiles) const { return profiles >= min_profiles && profiles <= max_profiles; }
};

// The table, one entry per FitModel in its order.
std::span<const FitModelInfo> fit_models();
const FitModelInfo& fit_model_info(FitModel model);
// nullptr for a name no model has.
const FitModelInfo* find_fit_model(std::string_view name);

std::string_view to_string(FitModel model);  // the model's name
std::optional<FitModel> parse_fit_model(std::string_view name);

// The order of the names in a choice list.
enum class NameOrder { kTable, kAlphabetical };

// The names of the models that `keep` accepts (all without it), each between `quote`s, joined
// for a message: "ellipse, circle-axis or cylinder".
std::string fit_model_names(const std::function<bool(const FitModelInfo&)>& keep = {},
                            std::string_view quote = "", NameOrder order = NameOrder::kTable);

// All the names, for the message about a name no model has.
std::string fit_model_choices(std::string_view quote = "", NameOrder order = NameOrder::kTable);

// How a caller words a model's unmet needs, in the names of its own inputs (options, command-line
// flags, config keys).
struct FitNeedMessages {
  std::function<std::string(const FitModelInfo& model)> missing_axis;
  std::function<std::string(const FitModelInfo& model, int profiles)> wrong_profile_count;
};

// Which models must be given the axis: those that require it, or every one that uses it (a
// station's configuration gives the cylinder its start).
enum class AxisRule { kWhereRequired, kWhereUsed };

// The rules of the table, written once: the first of `model`'s needs that the inputs do not meet,
// worded by `messages`, or empty. `profiles`: the number of profiles, nullopt where it is not known
// yet (only the axis is checked).
std::string check_fit_needs(const FitModelInfo& model, std::optional<int> profiles, bool has_axis,
                            const FitNeedMessages& messages,
                            AxisRule rule = AxisRule::kWhereRequired);

}  // namespace station::measure
