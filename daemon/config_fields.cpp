// The readers of stationd's configuration values and the texts of their messages.
#include "daemon/config_fields.h"

#include <arpa/inet.h>

#include <charconv>
#include <cmath>
#include <cstdio>
#include <sstream>
#include <vector>

#include "calib/distortion.h"
#include "measure/fit_models.h"

namespace station::daemon::config_detail {

std::string format_number(double v) {
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, r.ptr);
}

std::string_view type_name(toml::node_type type) {
  switch (type) {
    case toml::node_type::table:
      return "a table";
    case toml::node_type::array:
      return "an array";
    case toml::node_type::string:
      return "a string";
    case toml::node_type::integer:
      return "an integer";
    case toml::node_type::floating_point:
      return "a float";
    case toml::node_type::boolean:
      return "a boolean";
    case toml::node_type::date:
      return "a date";
    case toml::node_type::time:
      return "a time";
    case toml::node_type::date_time:
      return "a date-time";
    case toml::node_type::none:
      break;
  }
  return "nothing";
}

namespace {

std::string render_value(const toml::node& node) {
  if (const auto* v = node.as_string()) {
    std::string out = "\"";
    for (const char ch : v->get()) {
      const auto u = static_cast<unsigned char>(ch);
      if (ch == '"' || ch == '\\') {
        out += '\\';
        out += ch;
      } else if (ch == '\n') {
        out += "\\n";
      } else if (ch == '\t') {
        out += "\\t";
      } else if (u < 0x20 || u == 0x7f) {
        char buf[8];
        std::snprintf(buf, sizeof buf, "\\u%04x", u);
        out += buf;
      } else {
        out += ch;
      }
    }
    return out + "\"";
  }
  if (const auto* v = node.as_integer()) return std::to_string(v->get());
  if (const auto* v = node.as_floating_point()) {
    const double d = v->get();
    if (std::isnan(d)) return "nan";
    if (std::isinf(d)) return d > 0 ? "inf" : "-inf";
    std::string s = format_number(d);
    // A float that looks like an integer keeps its ".0", so "wrong type (a float)" reads right.
    if (s.find_first_of(".e") == std::string::npos) s += ".0";
    return s;
  }
  if (const auto* v = node.as_boolean()) return v->get() ? "true" : "false";
  if (const auto* a = node.as_array()) {
    std::string out = "[";
    for (std::size_t i = 0; i < a->size(); ++i) {
      if (i > 0) out += ", ";
      out += render_value(*a->get(i));
      if (out.size() > 80) break;
    }
    return out + "]";
  }
  if (node.is_table()) return "{...}";
  std::ostringstream os;  // dates and times, as TOML writes them
  node.visit([&os](const auto& v) { os << v; });
  return os.str();
}

}  // namespace

std::string render(const toml::node& node) {
  std::string s = render_value(node);
  constexpr std::size_t kMaxShown = 60;
  if (s.size() > kMaxShown) s = s.substr(0, kMaxShown) + "...";
  return s;
}

std::string quote_list(std::span<const std::string_view> names) {
  return choice_list(names, std::identity{}, "\"");
}

namespace {

// Levenshtein distance, to point at the key a typo was meant to be.
std::size_t edit_distance(std::string_view a, std::string_view b) {
  std::vector<std::size_t> row(b.size() + 1);
  for (std::size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (std::size_t i = 1; i <= a.size(); ++i) {
    std::size_t diagonal = row[0];
    row[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      const std::size_t up = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diagonal + (a[i - 1] == b[j - 1] ? 0 : 1)});
      diagonal = up;
    }
  }
  return row[b.size()];
}

}  // namespace

std::string suggestion(std::string_view typo, const std::vector<std::string_view>& names) {
  std::string_view best;
  std::size_t best_distance = 3;  // further than two edits is not a typo
  for (std::string_view n : names) {
    const std::size_t d = edit_distance(typo, n);
    if (d < best_distance) {
      best_distance = d;
      best = n;
    }
  }
  return best.empty() ? std::string() : " (did you mean " + std::string(best) + "?)";
}

void read_bool(const Field& f, bool& out) {
  if (const auto* v = f.node.as_boolean()) {
    out = v->get();
    return;
  }
  f.wrong_type("true or false");
}

std::string describe_int_range(std::int64_t lo, std::int64_t hi) {
  if (hi == kInt64Max) return std::to_string(lo) + " or more";
  return std::to_string(lo) + ".." + std::to_string(hi);
}

void read_int_of(const Field& f, std::initializer_list<int> allowed, int& out) {
  std::string list;
  for (int a : allowed) list += (list.empty() ? "" : ", ") + std::to_string(a);
  const auto* v = f.node.as_integer();
  if (!v) {
    f.wrong_type("an integer, one of " + list);
    return;
  }
  if (std::find(allowed.begin(), allowed.end(), v->get()) == allowed.end()) {
    f.problem("is not allowed: give one of " + list);
    return;
  }
  out = static_cast<int>(v->get());
}

std::optional<double> number_of(const toml::node& node) {
  if (const auto* i = node.as_integer()) return static_cast<double>(i->get());
  if (const auto* d = node.as_floating_point()) return d->get();
  return std::nullopt;
}

void read_number(const Field& f, const Range& range, double& out) {
  const std::optional<double> v = number_of(f.node);
  if (!v) {
    f.wrong_type("a number, " + range.describe());
    return;
  }
  if (!std::isfinite(*v) || !range.contains(*v)) {
    f.problem("is out of range: give " + range.describe());
    return;
  }
  out = *v;
}

void read_number(const Field& f, const Range& range, std::optional<double>& out) {
  // read_number stores only a value that passed, and NaN never passes.
  double v = std::numeric_limits<double>::quiet_NaN();
  read_number(f, range, v);
  if (!std::isnan(v)) out = v;
}

void read_string(const Field& f, std::string& out, std::string_view if_empty) {
  const auto* v = f.node.as_string();
  if (!v) {
    f.wrong_type(if_empty.empty() ? "a string" : if_empty);
    return;
  }
  if (!if_empty.empty() && v->get().empty()) {
    f.problem("is empty: give " + std::string(if_empty));
    return;
  }
  out = v->get();
}

void read_options(const Field& f, std::map<std::string, std::string, std::less<>>& out) {
  const toml::table* table = f.node.as_table();
  if (!table) {
    f.wrong_type("a table of backend options, e.g. " + f.key.substr(f.key.find('.') + 1) +
                 " = { packet_size = 8192 }");
    return;
  }
  std::map<std::string, std::string, std::less<>> options;
  for (auto&& [k, v] : *table) {
    const std::string key = f.key + "." + std::string(k.str());
    f.check.record(key, k.source());
    const Field item{f.check, key, v};
    if (const auto* s = v.as_string()) {
      options[std::string(k.str())] = s->get();
    } else if (const auto* i = v.as_integer()) {
      options[std::string(k.str())] = std::to_string(i->get());
    } else if (const auto* d = v.as_floating_point()) {
      if (!std::isfinite(d->get())) {
        item.problem("is not a finite number: give a number, a string or a boolean");
        continue;
      }
      options[std::string(k.str())] = format_number(d->get());
    } else if (const auto* b = v.as_boolean()) {
      options[std::string(k.str())] = b->get() ? "true" : "false";
    } else {
      item.wrong_type("a string, an integer, a float or a boolean");
    }
  }
  out = std::move(options);
}

void read_axis(const Field& f, std::optional<std::array<double, 3>>& out) {
  const toml::array* a = f.node.as_array();
  if (!a) {
    f.wrong_type("three numbers, the direction of the part's axis, e.g. [0, 1, 0]");
    return;
  }
  if (a->size() != 3) {
    f.problem("has " + std::to_string(a->size()) +
              " elements: give three numbers, the direction of the part's axis, e.g. [0, 1, 0]");
    return;
  }
  std::array<double, 3> axis{};
  for (std::size_t i = 0; i < 3; ++i) {
    const std::optional<double> v = number_of(*a->get(i));
    if (!v) {
      f.problem("has " + std::string(type_name(a->get(i)->type())) + " at index " +
                std::to_string(i) + ": give three numbers, e.g. [0, 1, 0]");
      return;
    }
    if (!std::isfinite(*v)) {
      f.problem("is not finite: give three finite numbers, e.g. [0, 1, 0]");
      return;
    }
    axis[i] = *v;
  }
  if (axis[0] == 0.0 && axis[1] == 0.0 && axis[2] == 0.0) {
    f.problem(
        "is all zeros: give the direction of the part's axis in world coordinates, "
        "e.g. [0, 1, 0]");
    return;
  }
  out = axis;
}

void read_bind(const Field& f, std::string& out) {
  const auto* v = f.node.as_string();
  if (!v) {
    f.wrong_type("an IPv4 address as a string, e.g. \"0.0.0.0\"");
    return;
  }
  in_addr parsed{};
  if (inet_pton(AF_INET, v->get().c_str(), &parsed) != 1) {
    f.problem(
        "is not an IPv4 address: give a dotted quad, \"0.0.0.0\" for every interface or "
        "\"127.0.0.1\" for this host only");
    return;
  }
  out = v->get();
}

void read_spec(const Field& f, std::string& out, std::string_view example) {
  std::string spec;
  read_string(f, spec, "\"<backend>[:<args>]\", e.g. " + std::string(example));
  if (spec.empty()) return;
  if (spec.front() == ':') {
    f.problem("has no backend name before ':': give \"<backend>[:<args>]\", e.g. " +
              std::string(example));
    return;
  }
  out = spec;
}

void read_fit_model(const Field& f, measure::FitModel& out) {
  const auto* v = f.node.as_string();
  const std::string choices = measure::fit_model_choices("\"", measure::NameOrder::kAlphabetical);
  if (!v) {
    f.wrong_type(choices);
    return;
  }
  const measure::FitModelInfo* model = measure::find_fit_model(v->get());
  if (!model) {
    f.problem("is not a fit model: give " + choices);
    return;
  }
  out = model->model;
}

void read_distortion_model(const Field& f, std::string& out) {
  std::vector<std::string_view> names;
  for (const calib::DistortionModelInfo& m : calib::distortion_models()) names.push_back(m.name);
  const std::string choices = quote_list(names);
  const auto* v = f.node.as_string();
  if (!v) {
    f.wrong_type(choices);
    return;
  }
  if (!calib::parse_distortion_model(v->get())) {
    f.problem("is not a camera model: give " + choices);
    return;
  }
  out = v->get();
}

void read_free_run(const Field& f, double& out) {
  const std::string allowed = "0 (off) or 10..3600000";
  const std::optional<double> v = number_of(f.node);
  if (!v) {
    f.wrong_type("a number, " + allowed);
    return;
  }
  if (!(*v == 0.0 || (*v >= 10.0 && *v <= 3600000.0))) {
    f.problem("is out of range: give " + allowed);
    return;
  }
  out = *v;
}

}  // namespace station::daemon::config_detail
