// The reading of stationd's configuration file key by key (private to daemon/config*.cpp): the
// collected problems with where each came from, one key's value, and the readers of each kind of
// value, which record a problem instead of throwing so that every problem is reported at once.
#pragma once

#include <algorithm>
#include <array>
#include <cstdint>
#include <initializer_list>
#include <limits>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <tuple>
#include <utility>
#include <vector>

#include <toml++/toml.h>

#include "core/text.h"
#include "daemon/config.h"

namespace station::daemon::config_detail {

// A file full of mistakes should still give a message that fits a terminal.
inline constexpr std::size_t kMaxProblemsShown = 20;
inline constexpr std::int64_t kInt64Max = std::numeric_limits<std::int64_t>::max();

std::string format_number(double v);
std::string_view type_name(toml::node_type type);
// The value as the user would write it, cut short so that a message stays readable.
std::string render(const toml::node& node);
std::string quote_list(std::span<const std::string_view> names);
// " (did you mean <name>?)" for a name within two edits of the typo, else "".
std::string suggestion(std::string_view typo, const std::vector<std::string_view>& names);

// Collects the problems of one config with where each came from, so that all of them are
// reported at once, in file order.
class Checker {
 public:
  explicit Checker(std::string source_name) : source_(std::move(source_name)) {}

  // A value given by --set: its messages name the argument instead of a file line.
  void set_origin(const std::string& key, const std::string& set_argument) {
    origins_[key] = set_argument;
  }
  void record(const std::string& key, const toml::source_region& region) {
    positions_[key] = {region.begin.line, region.begin.column};
  }

  // Adds "<where>: <text>" for a key; a key never seen gets its section's place, or the file's.
  void add(const std::string& key, std::string text) {
    for (std::string k = key;;) {
      if (auto o = origins_.find(k); o != origins_.end()) {
        problems_.push_back({true, 0, 0, o->second + ": " + text});
        return;
      }
      if (auto p = positions_.find(k); p != positions_.end() && p->second.first > 0) {
        problems_.push_back({false, p->second.first, p->second.second,
                             source_ + ":" + std::to_string(p->second.first) + ":" +
                                 std::to_string(p->second.second) + ": " + text});
        return;
      }
      const std::size_t dot = k.rfind('.');
      if (dot == std::string::npos) break;
      k.resize(dot);
    }
    problems_.push_back({false, 0, 0, source_ + ": " + text});
  }
  // A problem of a --set argument itself.
  void add_override(std::string text) { problems_.push_back({true, 0, 0, std::move(text)}); }

  bool ok() const { return problems_.empty(); }

  [[noreturn]] void raise() {
    std::stable_sort(problems_.begin(), problems_.end(), [](const Problem& a, const Problem& b) {
      return std::tie(a.from_override, a.line, a.column) <
             std::tie(b.from_override, b.line, b.column);
    });
    std::string message;
    for (std::size_t i = 0; i < problems_.size() && i < kMaxProblemsShown; ++i) {
      if (i > 0) message += '\n';
      message += problems_[i].text;
    }
    if (problems_.size() > kMaxProblemsShown) {
      message += "\n... and " + std::to_string(problems_.size() - kMaxProblemsShown) +
                 " more problems in " + source_;
    }
    throw ConfigError(message);
  }

 private:
  struct Problem {
    bool from_override;
    toml::source_index line, column;
    std::string text;
  };
  std::string source_;
  std::map<std::string, std::string, std::less<>> origins_;
  std::map<std::string, std::pair<toml::source_index, toml::source_index>, std::less<>> positions_;
  std::vector<Problem> problems_;
};

// One key's value on its way into the Config.
struct Field {
  Checker& check;
  std::string key;  // the full key, "plc.tcp_port"
  const toml::node& node;

  void wrong_type(std::string_view expected) const {
    check.add(key, key + " = " + render(node) + " has the wrong type (" +
                       std::string(type_name(node.type())) + "): give " + std::string(expected));
  }
  void problem(std::string_view what) const {
    check.add(key, key + " = " + render(node) + " " + std::string(what));
  }
};

// A closed or half-open interval of allowed numbers.
struct Range {
  double lo, hi;
  bool lo_open = false;

  bool contains(double v) const { return (lo_open ? v > lo : v >= lo) && v <= hi; }
  std::string describe() const {
    if (lo_open) return "more than " + format_number(lo) + ", up to " + format_number(hi);
    return format_number(lo) + ".." + format_number(hi);
  }
};

void read_bool(const Field& f, bool& out);
std::string describe_int_range(std::int64_t lo, std::int64_t hi);

template <typename Int>
void read_int(const Field& f, std::int64_t lo, std::int64_t hi, Int& out) {
  const auto* v = f.node.as_integer();
  if (!v) {
    f.wrong_type("an integer, " + describe_int_range(lo, hi));
    return;
  }
  if (v->get() < lo || v->get() > hi) {
    f.problem("is out of range: give " + describe_int_range(lo, hi));
    return;
  }
  out = static_cast<Int>(v->get());
}

void read_int_of(const Field& f, std::initializer_list<int> allowed, int& out);
// Integers are taken where a float is expected (5 for 5.0).
std::optional<double> number_of(const toml::node& node);
void read_number(const Field& f, const Range& range, double& out);
void read_number(const Field& f, const Range& range, std::optional<double>& out);
void read_string(const Field& f, std::string& out, std::string_view if_empty = {});

template <typename T>
void read_choice(const Field& f, std::string_view noun,
                 std::initializer_list<std::pair<std::string_view, T>> choices, T& out) {
  const std::string list =
      choice_list(choices, [](const auto& c) { return c.first; }, "\"");
  const auto* v = f.node.as_string();
  if (!v) {
    f.wrong_type(list);
    return;
  }
  for (const auto& c : choices) {
    if (v->get() == c.first) {
      out = c.second;
      return;
    }
  }
  f.problem("is not " + std::string(noun) + ": give " + list);
}

void read_options(const Field& f, std::map<std::string, std::string, std::less<>>& out);
void read_axis(const Field& f, std::optional<std::array<double, 3>>& out);
void read_bind(const Field& f, std::string& out);
void read_spec(const Field& f, std::string& out, std::string_view example);
void read_fit_model(const Field& f, measure::FitModel& out);
// A distortion model's name (calib/distortion.h), kept as the name.
void read_distortion_model(const Field& f, std::string& out);
void read_free_run(const Field& f, double& out);

}  // namespace station::daemon::config_detail
