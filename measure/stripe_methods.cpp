// The table of stripe methods, from which their names, the list of choices and the pipeline's
// extractor come.
#include "measure/stripe_methods.h"

#include <array>

#include "core/text.h"
#include "measure/error.h"
#include "measure/stripe_columns.h"
#include "measure/stripe_options.h"
#include "measure/stripe_steger.h"

namespace station::measure {

namespace {

template <typename Extractor>
std::unique_ptr<StripeExtractor> make(const StripeOptions& options) {
  return std::make_unique<Extractor>(options);
}

// One row per method, in the order of the enumeration.
constexpr std::array kMethods = {
    StripeMethodInfo{StripeMethod::kSteger, "steger",
                     "Steger's line detector: stripes of any direction and shape, linked",
                     &make<StegerExtractor>},
    StripeMethodInfo{StripeMethod::kColumns, "columns",
                     "one Gaussian peak per image column: fast, for near-horizontal stripes",
                     &make<ColumnExtractor>},
    StripeMethodInfo{StripeMethod::kRows, "rows",
                     "one Gaussian peak per image row: fast, for near-vertical stripes",
                     &make<ColumnExtractor>},
};

static_assert(
    [] {
      for (size_t i = 0; i < kMethods.size(); ++i) {
        if (static_cast<size_t>(kMethods[i].method) != i) return false;
      }
      return true;
    }(),
    "the rows of kMethods follow the enumeration StripeMethod");

}  // namespace

std::span<const StripeMethodInfo> stripe_methods() { return kMethods; }

const StripeMethodInfo* find_stripe_method(StripeMethod method) {
  const auto i = static_cast<size_t>(method);
  return i < kMethods.size() ? &kMethods[i] : nullptr;
}

std::string_view to_string(StripeMethod method) {
  const StripeMethodInfo* m = find_stripe_method(method);
  return m != nullptr ? m->name : kMethods.front().name;
}

std::optional<StripeMethod> parse_stripe_method(std::string_view name) {
  for (const StripeMethodInfo& m : kMethods) {
    if (m.name == name) return m.method;
  }
  return std::nullopt;
}

std::string stripe_method_choices() { return choice_list(kMethods, &StripeMethodInfo::name); }

std::unique_ptr<StripeExtractor> make_stripe_extractor(const StripeOptions& options) {
  const StripeMethodInfo* m = find_stripe_method(options.method);
  if (m == nullptr) {
    throw MeasureError("stripe option method " + std::to_string(static_cast<int>(options.method)) +
                       " is not a stripe method; choose " + stripe_method_choices());
  }
  return m->make(options);
}

}  // namespace station::measure
