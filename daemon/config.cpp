// stationd's configuration file: TOML read with toml++, the --set overrides put in, every key
// checked against one schema (config_schema.cpp, config_fields.cpp), then the checks across keys
// and the paths resolved.
#include "daemon/config.h"

#include <sys/un.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <toml++/toml.h>

#include "daemon/config_schema.h"
#include "measure/fit_models.h"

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
using config_detail::Checker;
using config_detail::Field;
using config_detail::find_section;
using config_detail::is_option_table;
using config_detail::KeyDef;
using config_detail::schema;
using config_detail::section_names;
using config_detail::SectionDef;
using config_detail::suggestion;

constexpr std::size_t kMaxFileBytes = std::size_t{1} << 20;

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
  const measure::FitModelInfo& model = measure::fit_model_info(m.model);
  const measure::FitNeedMessages needs{
      [](const measure::FitModelInfo& f) {
        return "measure.axis is missing: measure.model = \"" + std::string(f.name) +
               "\" needs the direction of the part's axis in world coordinates, e.g. axis = "
               "[0, 1, 0] in [measure]";
      },
      [](const measure::FitModelInfo& f, int profiles) {
        return "measure.profiles = " + std::to_string(profiles) +
               " does not go with measure.model = \"" + std::string(f.name) +
               "\", which fits one profile: give profiles = 1, or model = " +
               measure::fit_model_names(
                   [&](const measure::FitModelInfo& o) { return o.takes(profiles); }, "\"") +
               " to fit several profiles together";
      }};
  // A station gives the axis to every model that uses it (the cylinder's start, too).
  if (std::string why = measure::check_fit_needs(model, std::nullopt, m.axis.has_value(), needs,
                                                 measure::AxisRule::kWhereUsed);
      !why.empty()) {
    check.add("measure.model", why);
  }
  if (std::string why = measure::check_fit_needs(model, m.profiles, true, needs); !why.empty()) {
    check.add("measure.profiles", why);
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

}  // namespace station::daemon
