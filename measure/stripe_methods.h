// The stripe extraction methods by name: one table of names, summaries and extractor factories.
#pragma once

#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>

namespace station::measure {

struct StripeOptions;
class StripeExtractor;

// Adding a method: its enumerator here, its row in the table (stripe_methods.cpp), its extractor
// (a StripeExtractor in its own file) and its test.
enum class StripeMethod {
  kSteger,   // Steger's curvilinear-structure detector: any direction, linked polylines
  kColumns,  // one peak per image column: fast, for near-horizontal stripes
  kRows,     // one peak per image row: fast, for near-vertical stripes
};

// One row of the table: what names the method in options and messages, a line saying what it is
// for, and the extractor it makes (options.method is this method).
struct StripeMethodInfo {
  StripeMethod method;
  std::string_view name;
  std::string_view summary;
  std::unique_ptr<StripeExtractor> (*make)(const StripeOptions& options);
};

// Every method, in the order of the enumeration.
std::span<const StripeMethodInfo> stripe_methods();
// The row of `method`, or nullptr for a value outside the enumeration.
const StripeMethodInfo* find_stripe_method(StripeMethod method);

std::string_view to_string(StripeMethod method);  // "steger", "columns", "rows"
std::optional<StripeMethod> parse_stripe_method(std::string_view name);
// The names for a message that lists the choices: "steger, columns or rows".
std::string stripe_method_choices();

// The extractor of options.method, made with `options`. Throws MeasureError for invalid options
// (as the extractors' constructors do) or a method outside the table.
std::unique_ptr<StripeExtractor> make_stripe_extractor(const StripeOptions& options);

}  // namespace station::measure
