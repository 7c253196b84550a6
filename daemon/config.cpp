// stationd's configuration file: TOML read with toml++, checked key by key against one schema.
#include "daemon/config.h"

#include <arpa/inet.h>
#include <sys/un.h>

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <sstream>
#include <tuple>
#include <utility>

#include <toml++/toml.h>
#include <nlohmann/json.hpp>

namespace station::daemon {

std::string_view to_string(WordOrder order) { return order == WordOrder::kABCD ? "ABCD" : "CDAB"; }

std::string_view to_string(Parity parity) {
  switch (parity) {
    case Parity::kNone:
      return "none";
    case Parity::kEven:
      return "even";
    case Parity::kOdd:
      return "odd";
  }
  return "even";
}

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

constexpr std::size_t kMaxFileBytes = std::size_t{1} << 20;
// A file full of mistakes should still give a message that fits a terminal.
constexpr std::size_t kMaxProblemsShown = 20;
constexpr std::int64_t kInt64Max = std::numeric_limits<std::int64_t>::max();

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

// The value as the user would write it, cut short so that a message stays readable.
std::string render(const toml::node& node) {
  std::string s = render_value(node);
  constexpr std::size_t kMaxShown = 60;
  if (s.size() > kMaxShown) s = s.substr(0, kMaxShown) + "...";
  return s;
}

std::string quote_list(std::initializer_list<std::string_view> names) {
  std::string out;
  std::size_t i = 0;
  for (std::string_view n : names) {
    if (i > 0) out += (i + 1 == names.size()) ? " or " : ", ";
    out += "\"" + std::string(n) + "\"";
    ++i;
  }
  return out;
}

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

// Integers are taken where a float is expected (5 for 5.0).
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

void read_string(const Field& f, std::string& out, std::string_view if_empty = {}) {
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

template <typename T>
void read_choice(const Field& f, std::string_view noun,
                 std::initializer_list<std::pair<std::string_view, T>> choices, T& out) {
  std::string list;
  std::size_t i = 0;
  for (const auto& c : choices) {
    if (i > 0) list += (i + 1 == choices.size()) ? " or " : ", ";
    list += "\"" + std::string(c.first) + "\"";
    ++i;
  }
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
  const std::string choices = quote_list({"circle-axis", "cylinder", "ellipse"});
  if (!v) {
    f.wrong_type(choices);
    return;
  }
  const std::optional<measure::FitModel> model = measure::parse_fit_model(v->get());
  if (!model) {
    f.problem("is not a fit model: give " + choices);
    return;
  }
  out = *model;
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

using ReadFn = void (*)(const Field&, Config&);
struct KeyDef {
  std::string_view name;
  ReadFn read;
  // A --set value for a text key is taken as written unless it is a quoted TOML string, so that
  // `--set cameras.left=21345678` gives the serial number, not an integer.
  bool text = false;
};
struct SectionDef {
  std::string_view name;
  std::vector<KeyDef> keys;
  const KeyDef* find(std::string_view key) const {
    for (const KeyDef& k : keys) {
      if (k.name == key) return &k;
    }
    return nullptr;
  }
};

// The schema: every section and key, in the order the docs give them.
const std::vector<SectionDef>& schema() {
  static const std::vector<SectionDef> sections = {
      {"plc",
       {
           {"tcp_enabled", [](const Field& f, Config& c) { read_bool(f, c.plc.tcp_enabled); }},
           {"bind", [](const Field& f, Config& c) { read_bind(f, c.plc.bind); }, true},
           {"tcp_port", [](const Field& f, Config& c) { read_int(f, 1, 65535, c.plc.tcp_port); }},
           {"unit_id", [](const Field& f, Config& c) { read_int(f, 1, 247, c.plc.unit_id); }},
           {"word_order",
            [](const Field& f, Config& c) {
              read_choice<WordOrder>(f, "a word order",
                                     {{"ABCD", WordOrder::kABCD}, {"CDAB", WordOrder::kCDAB}},
                                     c.plc.word_order);
            },
            true},
           {"max_clients",
            [](const Field& f, Config& c) { read_int(f, 1, 64, c.plc.max_clients); }},
           {"idle_timeout_s",
            [](const Field& f, Config& c) {
              read_number(f, {1, 86400}, c.plc.idle_timeout_s);
            }},
           {"rtu_device", [](const Field& f, Config& c) { read_string(f, c.plc.rtu_device); },
            true},
           {"rtu_baud",
            [](const Field& f, Config& c) {
              read_int_of(f, {1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200}, c.plc.rtu_baud);
            }},
           {"rtu_parity",
            [](const Field& f, Config& c) {
              read_choice<Parity>(
                  f, "a parity",
                  {{"none", Parity::kNone}, {"even", Parity::kEven}, {"odd", Parity::kOdd}},
                  c.plc.rtu_parity);
            },
            true},
           {"rtu_data_bits",
            [](const Field& f, Config& c) {
              read_int_of(f, {7, 8}, c.plc.rtu_data_bits);
            }},
           {"rtu_stop_bits",
            [](const Field& f, Config& c) {
              read_int_of(f, {1, 2}, c.plc.rtu_stop_bits);
            }},
       }},
      {"control",
       {
           {"socket",
            [](const Field& f, Config& c) {
              read_string(f, c.control.socket, "the control socket's path, e.g. \"control.sock\"");
            },
            true},
       }},
      {"calibration",
       {
           {"file",
            [](const Field& f, Config& c) {
              read_string(f, c.calibration.file,
                          "the calibration file's path, e.g. \"calibration.yaml\"");
            },
            true},
           {"target_file",
            [](const Field& f, Config& c) { read_string(f, c.calibration.target_file); }, true},
           {"model",
            [](const Field& f, Config& c) {
              read_choice<std::string>(f, "a camera model",
                                       {{"paper", "paper"}, {"brown", "brown"}, {"none", "none"}},
                                       c.calibration.model);
            },
            true},
           {"max_rms_px",
            [](const Field& f, Config& c) {
              read_number(f, {0, 10, true}, c.calibration.max_rms_px);
            }},
           {"max_change_mm",
            [](const Field& f, Config& c) {
              read_number(f, {0, 100, true}, c.calibration.max_change_mm);
            }},
           {"report_dir",
            [](const Field& f, Config& c) {
              read_string(f, c.calibration.report_dir,
                          "the report directory, e.g. \"calibration-reports\"");
            },
            true},
       }},
      {"results",
       {
           {"database",
            [](const Field& f, Config& c) {
              read_string(f, c.results.database, "the result database's path, e.g. \"results.db\"");
            },
            true},
       }},
      {"cameras",
       {
           {"backend",
            [](const Field& f, Config& c) {
              read_string(f, c.cameras.backend,
                          "a camera backend's name, e.g. \"aravis\", \"v4l2\" or \"sim\"");
            },
            true},
           {"left",
            [](const Field& f, Config& c) {
              read_string(f, c.cameras.left, "the left camera's id for the backend");
            },
            true},
           {"right",
            [](const Field& f, Config& c) {
              read_string(f, c.cameras.right, "the right camera's id for the backend");
            },
            true},
           {"options", [](const Field& f, Config& c) { read_options(f, c.cameras.options); }},
           {"left_options",
            [](const Field& f, Config& c) { read_options(f, c.cameras.left_options); }},
           {"right_options",
            [](const Field& f, Config& c) { read_options(f, c.cameras.right_options); }},
           {"pixel_format",
            [](const Field& f, Config& c) {
              read_choice<std::string>(
                  f, "a pixel format",
                  {{"Mono8", "Mono8"}, {"Mono12", "Mono12"}, {"Mono16", "Mono16"}},
                  c.cameras.pixel_format);
            },
            true},
           {"exposure_us",
            [](const Field& f, Config& c) {
              read_number(f, {1, 1e7, true}, c.cameras.exposure_us);
            }},
           {"gain_db",
            [](const Field& f, Config& c) {
              read_number(f, {-20, 60}, c.cameras.gain_db);
            }},
           {"trigger",
            [](const Field& f, Config& c) {
              read_choice<std::string>(f, "a trigger mode",
                                       {{"software", "software"}, {"hardware", "hardware"}},
                                       c.cameras.trigger);
            },
            true},
           {"trigger_output",
            [](const Field& f, Config& c) { read_string(f, c.cameras.trigger_output); }, true},
           {"grab_timeout_ms",
            [](const Field& f, Config& c) { read_int(f, 1, 600000, c.cameras.grab_timeout_ms); }},
           {"max_skew_us",
            [](const Field& f, Config& c) { read_int(f, 1, 10000000, c.cameras.max_skew_us); }},
           {"reconnect_timeout_ms",
            [](const Field& f, Config& c) {
              read_int(f, 100, 600000, c.cameras.reconnect_timeout_ms);
            }},
           {"warmup_pairs",
            [](const Field& f, Config& c) { read_int(f, 0, 100, c.cameras.warmup_pairs); }},
       }},
      {"laser",
       {
           {"spec",
            [](const Field& f, Config& c) {
              read_spec(f, c.laser.spec, "\"gpiod:gpiochip0:17\" or \"sim\"");
            },
            true},
           {"settle_us",
            [](const Field& f, Config& c) { read_int(f, 0, 1000000, c.laser.settle_us); }},
       }},
      {"measure",
       {
           {"model", [](const Field& f, Config& c) { read_fit_model(f, c.measure.model); }, true},
           {"axis", [](const Field& f, Config& c) { read_axis(f, c.measure.axis); }},
           {"profiles", [](const Field& f, Config& c) { read_int(f, 1, 64, c.measure.profiles); }},
           {"nominal_mm",
            [](const Field& f, Config& c) {
              read_number(f, {0, 10000, true}, c.measure.nominal_mm);
            }},
           {"tolerance_mm",
            [](const Field& f, Config& c) {
              read_number(f, {0, 1000}, c.measure.tolerance_mm);
            }},
           {"free_run_interval_ms",
            [](const Field& f, Config& c) { read_free_run(f, c.measure.free_run_interval_ms); }},
           {"check_nominal_range",
            [](const Field& f, Config& c) { read_bool(f, c.measure.gates.check_nominal_range); }},
           {"nominal_range_fraction",
            [](const Field& f, Config& c) {
              read_number(f, {0, 1, true}, c.measure.gates.nominal_range_fraction);
            }},
           {"stripe_noise_px",
            [](const Field& f, Config& c) {
              read_number(f, {0, 5, true}, c.measure.gates.stripe_noise_px);
            }},
           {"max_rms_factor",
            [](const Field& f, Config& c) {
              read_number(f, {1, 1000}, c.measure.gates.max_rms_factor);
            }},
           {"max_plane_rms_factor",
            [](const Field& f, Config& c) {
              read_number(f, {1, 1000}, c.measure.gates.max_plane_rms_factor);
            }},
       }},
      {"sim",
       {
           {"diameter_mm",
            [](const Field& f, Config& c) {
              read_number(f, {1, 1000}, c.sim.diameter_mm);
            }},
           {"laser_tilt_deg",
            [](const Field& f, Config& c) {
              read_number(f, {-60, 60}, c.sim.laser_tilt_deg);
            }},
           {"speckle",
            [](const Field& f, Config& c) {
              read_number(f, {0, 1}, c.sim.speckle);
            }},
           {"seed", [](const Field& f, Config& c) { read_int(f, 0, kInt64Max, c.sim.seed); }},
           {"noise_scale",
            [](const Field& f, Config& c) {
              read_number(f, {0, 100}, c.sim.noise_scale);
            }},
           {"speckle_pool",
            [](const Field& f, Config& c) { read_int(f, 1, 64, c.sim.speckle_pool); }},
           {"rig", [](const Field& f, Config& c) { read_string(f, c.sim.rig); }, true},
       }},
  };
  return sections;
}

const SectionDef* find_section(std::string_view name) {
  for (const SectionDef& s : schema()) {
    if (s.name == name) return &s;
  }
  return nullptr;
}

bool is_option_table(std::string_view section, std::string_view key) {
  return section == "cameras" &&
         (key == "options" || key == "left_options" || key == "right_options");
}

std::string section_names() {
  std::string out;
  for (const SectionDef& s : schema()) out += (out.empty() ? "" : ", ") + std::string(s.name);
  return out;
}

bool is_bare_key(std::string_view key) {
  return !key.empty() && std::all_of(key.begin(), key.end(), [](char ch) {
    return (ch >= 'A' && ch <= 'Z') || (ch >= 'a' && ch <= 'z') || (ch >= '0' && ch <= '9') ||
           ch == '_' || ch == '-';
  });
}

std::string trim(std::string_view s) {
  const auto first = s.find_first_not_of(" \t");
  if (first == std::string_view::npos) return {};
  const auto last = s.find_last_not_of(" \t");
  return std::string(s.substr(first, last - first + 1));
}

// Puts one --set argument into the parsed file, before anything is checked.
void apply_override(toml::table& root, const std::string& argument, Checker& check) {
  const std::string shown = "--set " + argument;
  const std::string example = ": give --set section.key=value, e.g. --set plc.tcp_port=1502";
  const std::size_t eq = argument.find('=');
  if (eq == std::string::npos) {
    check.add_override(shown + ": there is no '='" + example);
    return;
  }
  const std::string key = trim(std::string_view(argument).substr(0, eq));
  const std::string value = argument.substr(eq + 1);
  std::vector<std::string> parts;
  for (std::size_t start = 0;;) {
    const std::size_t dot = key.find('.', start);
    parts.push_back(key.substr(start, dot == std::string::npos ? dot : dot - start));
    if (dot == std::string::npos) break;
    start = dot + 1;
  }
  if (parts.size() < 2 || !std::all_of(parts.begin(), parts.end(), is_bare_key)) {
    check.add_override(shown + ": '" + key + "' is not a section.key name" + example);
    return;
  }
  if (parts.size() > 3 || (parts.size() == 3 && !is_option_table(parts[0], parts[1]))) {
    check.add_override(
        shown + ": '" + key +
        "' has too many parts: only the option tables take a third "
        "(cameras.options.KEY, cameras.left_options.KEY, cameras.right_options.KEY)" +
        example);
    return;
  }

  const SectionDef* section = find_section(parts[0]);
  const KeyDef* def = section ? section->find(parts[1]) : nullptr;
  const bool text = parts.size() == 2 && def && def->text;
  toml::table parsed;
  bool parsed_ok = false;
  try {
    parsed = toml::parse("v = " + value, std::string_view("--set"));
    parsed_ok = parsed.size() == 1 && parsed.contains("v");
  } catch (const toml::parse_error&) {
    // Not a TOML value: it is taken as a string.
  }
  const toml::node* given = parsed_ok ? parsed.get("v") : nullptr;
  if (given && text && !given->is_string()) given = nullptr;
  const toml::value<std::string> as_string(value);
  const toml::node& node = given ? *given : static_cast<const toml::node&>(as_string);

  toml::node* top = root.get(parts[0]);
  if (!top) {
    root.insert(parts[0], toml::table{});
    check.set_origin(parts[0], shown);
    top = root.get(parts[0]);
  }
  // A section or table that the file gives as something else is reported by the file's check.
  toml::table* table = top->as_table();
  if (!table) return;
  std::string full = parts[0];
  for (std::size_t i = 1; i + 1 < parts.size(); ++i) {
    full += "." + parts[i];
    toml::node* inner = table->get(parts[i]);
    if (!inner) {
      table->insert(parts[i], toml::table{});
      check.set_origin(full, shown);
      inner = table->get(parts[i]);
    }
    table = inner->as_table();
    if (!table) return;
  }
  table->insert_or_assign(parts.back(), node);
  check.set_origin(key, shown);
}

// The first entry of a systemd directory variable (it may list several, separated by ':').
std::string directory_from_env(const char* name) {
  const char* v = std::getenv(name);
  if (!v || !*v) return {};
  std::string dir(v);
  if (const auto colon = dir.find(':'); colon != std::string::npos) dir.resize(colon);
  return dir;
}

std::string resolve(const std::string& path, const fs::path& base) {
  if (path.empty() || fs::path(path).is_absolute()) return path;
  return (base / path).lexically_normal().string();
}

// "" is the current directory; a failing getcwd leaves the path as given.
fs::path absolute_path(const std::string& path) {
  std::error_code ec;
  fs::path p = fs::absolute(path.empty() ? fs::path(".") : fs::path(path), ec);
  if (ec) p = path;
  return p.lexically_normal();
}

void check_relations(const Config& c, Checker& check) {
  const MeasureConfig& m = c.measure;
  if (std::isnan(m.nominal_mm) != std::isnan(m.tolerance_mm)) {
    const bool nominal = !std::isnan(m.nominal_mm);
    const std::string given = nominal ? "measure.nominal_mm" : "measure.tolerance_mm";
    const std::string missing = nominal ? "measure.tolerance_mm" : "measure.nominal_mm";
    check.add(given, given + " is given without " + missing +
                         ": give both (a pass/fail decision needs the nominal diameter and its "
                         "tolerance) or neither (results are not judged)");
  }
  const bool ellipse = m.model == measure::FitModel::kEllipse;
  if (!ellipse && !m.axis) {
    check.add("measure.model", "measure.axis is missing: measure.model = \"" +
                                   std::string(measure::to_string(m.model)) +
                                   "\" needs the direction of the part's axis in world "
                                   "coordinates, e.g. axis = [0, 1, 0] in [measure]");
  }
  if (ellipse && m.profiles > 1) {
    check.add("measure.profiles",
              "measure.profiles = " + std::to_string(m.profiles) +
                  " does not go with measure.model = \"ellipse\", which fits one profile: give "
                  "profiles = 1, or model = \"circle-axis\" or \"cylinder\" to fit several "
                  "profiles together");
  }
  if (c.cameras.trigger == "hardware" && c.cameras.trigger_output.empty()) {
    check.add("cameras.trigger",
              "cameras.trigger = \"hardware\" needs cameras.trigger_output, the line wired to "
              "both cameras' trigger inputs, e.g. trigger_output = \"gpiod:gpiochip0:18\"");
  }
  if (c.cameras.left == c.cameras.right) {
    check.add("cameras.right", "cameras.left and cameras.right are both \"" + c.cameras.left +
                                   "\": give each camera its own id");
  }
}

void resolve_paths(Config& c, const fs::path& config_dir, Checker& check) {
  const std::string state = directory_from_env("STATE_DIRECTORY");
  const std::string runtime = directory_from_env("RUNTIME_DIRECTORY");
  const fs::path state_dir = state.empty() ? config_dir : absolute_path(state);
  const fs::path runtime_dir = runtime.empty() ? config_dir : absolute_path(runtime);
  c.calibration.file = resolve(c.calibration.file, state_dir);
  c.calibration.report_dir = resolve(c.calibration.report_dir, state_dir);
  c.calibration.target_file = resolve(c.calibration.target_file, state_dir);
  c.results.database = resolve(c.results.database, state_dir);
  c.control.socket = resolve(c.control.socket, runtime_dir);
  // The rig file is an input shipped beside the config, like the config itself.
  c.sim.rig = resolve(c.sim.rig, config_dir);

  constexpr std::size_t kMaxSocketPath = sizeof(sockaddr_un::sun_path) - 1;
  if (c.control.socket.size() > kMaxSocketPath) {
    check.add("control.socket", "control.socket resolves to \"" + c.control.socket + "\" (" +
                                    std::to_string(c.control.socket.size()) +
                                    " bytes), longer than a Unix socket path can be (" +
                                    std::to_string(kMaxSocketPath) + "): give a shorter path");
  }
}

json optional_json(const std::optional<double>& v) { return v ? json(*v) : json(nullptr); }
json nan_json(double v) { return std::isnan(v) ? json(nullptr) : json(v); }

}  // namespace

Config parse_config(std::string_view toml_text, const std::string& source_name,
                    const std::string& base_dir, const std::vector<std::string>& overrides) {
  const std::string name = source_name.empty() ? "<config>" : source_name;
  toml::table root;
  try {
    root = toml::parse(toml_text, std::string_view(name));
  } catch (const toml::parse_error& e) {
    throw ConfigError(name + ":" + std::to_string(e.source().begin.line) + ":" +
                      std::to_string(e.source().begin.column) + ": TOML syntax error: " +
                      std::string(e.description()) + ": correct the TOML syntax (https://toml.io)");
  }

  Checker check(name);
  for (const std::string& o : overrides) apply_override(root, o, check);

  Config config;
  for (auto&& [k, node] : root) {
    const std::string section_name(k.str());
    check.record(section_name, node.is_table() ? node.source() : k.source());
    const SectionDef* section = find_section(section_name);
    if (!section) {
      std::vector<std::string_view> names;
      for (const SectionDef& s : schema()) names.push_back(s.name);
      check.add(section_name, (node.is_table() ? "unknown section [" + section_name + "]"
                                               : "unknown top-level key " + section_name) +
                                  ": the sections are " + section_names() +
                                  suggestion(section_name, names));
      continue;
    }
    const toml::table* table = node.as_table();
    if (!table) {
      Field{check, section_name, node}.wrong_type("a table, the section [" + section_name + "]");
      continue;
    }
    for (auto&& [kk, value] : *table) {
      const std::string key = section_name + "." + std::string(kk.str());
      check.record(key, kk.source());
      const KeyDef* def = section->find(kk.str());
      if (!def) {
        std::string known;
        std::vector<std::string_view> names;
        for (const KeyDef& d : section->keys) {
          known += (known.empty() ? "" : ", ") + std::string(d.name);
          names.push_back(d.name);
        }
        std::string hint = suggestion(kk.str(), names);
        // A key put in the wrong section is named where it belongs.
        for (const SectionDef& other : schema()) {
          if (hint.empty() && &other != section && other.find(kk.str())) {
            hint = " (" + std::string(kk.str()) + " is a key of [" + std::string(other.name) + "])";
          }
        }
        check.add(key, "unknown key " + key + ": [" + section_name + "] has " + known + hint);
        continue;
      }
      def->read(Field{check, key, value}, config);
    }
  }
  if (check.ok()) check_relations(config, check);
  if (check.ok()) resolve_paths(config, absolute_path(base_dir), check);
  if (!check.ok()) check.raise();
  return config;
}

Config load_config(const std::string& path, const std::vector<std::string>& overrides) {
  const std::string what = ": check the path given to --config";
  if (path.empty()) throw ConfigError("no config file given: give --config FILE");
  std::error_code ec;
  const fs::file_status status = fs::status(path, ec);
  if (status.type() == fs::file_type::not_found) {
    throw ConfigError("config file " + path + " does not exist" + what);
  }
  if (ec) throw ConfigError("cannot read config file " + path + ": " + ec.message() + what);
  if (fs::is_directory(status)) {
    throw ConfigError("config file " + path + " is a directory: give the TOML file itself, e.g. " +
                      (fs::path(path) / "stationd.toml").string());
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    const int error = errno;
    throw ConfigError("cannot open config file " + path + ": " + std::strerror(error) +
                      ": check the path and that stationd's user may read it");
  }
  // Read one byte past the limit so that a larger file (or an endless device) is noticed.
  std::string text(kMaxFileBytes + 1, '\0');
  in.read(text.data(), static_cast<std::streamsize>(text.size()));
  if (in.bad()) {
    const int error = errno;
    throw ConfigError("cannot read config file " + path + ": " + std::strerror(error) + what);
  }
  text.resize(static_cast<std::size_t>(in.gcount()));
  if (text.size() > kMaxFileBytes) {
    throw ConfigError("config file " + path +
                      " is larger than 1 MiB, so it is not a stationd config" + what);
  }
  const fs::path file = absolute_path(path);
  Config config = parse_config(text, path, file.parent_path().string(), overrides);
  config.source = file.string();
  return config;
}

json to_json(const Config& c) {
  json j;
  j["plc"] = {
      {"tcp_enabled", c.plc.tcp_enabled},
      {"bind", c.plc.bind},
      {"tcp_port", c.plc.tcp_port},
      {"unit_id", c.plc.unit_id},
      {"word_order", to_string(c.plc.word_order)},
      {"max_clients", c.plc.max_clients},
      {"idle_timeout_s", c.plc.idle_timeout_s},
      {"rtu_device", c.plc.rtu_device},
      {"rtu_baud", c.plc.rtu_baud},
      {"rtu_parity", to_string(c.plc.rtu_parity)},
      {"rtu_data_bits", c.plc.rtu_data_bits},
      {"rtu_stop_bits", c.plc.rtu_stop_bits},
  };
  j["control"] = {{"socket", c.control.socket}};
  j["calibration"] = {
      {"file", c.calibration.file},
      {"target_file", c.calibration.target_file},
      {"model", c.calibration.model},
      {"max_rms_px", c.calibration.max_rms_px},
      {"max_change_mm", c.calibration.max_change_mm},
      {"report_dir", c.calibration.report_dir},
  };
  j["results"] = {{"database", c.results.database}};
  j["cameras"] = {
      {"backend", c.cameras.backend},
      {"left", c.cameras.left},
      {"right", c.cameras.right},
      {"options", c.cameras.options},
      {"left_options", c.cameras.left_options},
      {"right_options", c.cameras.right_options},
      {"pixel_format", c.cameras.pixel_format},
      {"exposure_us", optional_json(c.cameras.exposure_us)},
      {"gain_db", optional_json(c.cameras.gain_db)},
      {"trigger", c.cameras.trigger},
      {"trigger_output", c.cameras.trigger_output},
      {"grab_timeout_ms", c.cameras.grab_timeout_ms},
      {"max_skew_us", c.cameras.max_skew_us},
      {"reconnect_timeout_ms", c.cameras.reconnect_timeout_ms},
      {"warmup_pairs", c.cameras.warmup_pairs},
  };
  j["laser"] = {{"spec", c.laser.spec}, {"settle_us", c.laser.settle_us}};
  j["measure"] = {
      {"model", measure::to_string(c.measure.model)},
      {"axis", c.measure.axis ? json(*c.measure.axis) : json(nullptr)},
      {"profiles", c.measure.profiles},
      {"nominal_mm", nan_json(c.measure.nominal_mm)},
      {"tolerance_mm", nan_json(c.measure.tolerance_mm)},
      {"free_run_interval_ms", c.measure.free_run_interval_ms},
      {"check_nominal_range", c.measure.gates.check_nominal_range},
      {"nominal_range_fraction", c.measure.gates.nominal_range_fraction},
      {"stripe_noise_px", c.measure.gates.stripe_noise_px},
      {"max_rms_factor", c.measure.gates.max_rms_factor},
      {"max_plane_rms_factor", c.measure.gates.max_plane_rms_factor},
  };
  j["sim"] = {
      {"diameter_mm", c.sim.diameter_mm},
      {"laser_tilt_deg", c.sim.laser_tilt_deg},
      {"speckle", optional_json(c.sim.speckle)},
      {"seed", c.sim.seed},
      {"noise_scale", c.sim.noise_scale},
      {"speckle_pool", c.sim.speckle_pool},
      {"rig", c.sim.rig},
  };
  j["source"] = c.source;
  return j;
}

std::vector<std::string> changed_keys(const Config& a, const Config& b) {
  // Compared through the JSON form, so that every key to_json shows is compared, and no other.
  const json ja = to_json(a);
  const json jb = to_json(b);
  std::vector<std::string> changed;
  for (const SectionDef& section : schema()) {
    const std::string s(section.name);
    for (const KeyDef& key : section.keys) {
      const std::string k(key.name);
      if (ja.at(s).at(k) != jb.at(s).at(k)) changed.push_back(s + "." + k);
    }
  }
  return changed;
}

}  // namespace station::daemon
