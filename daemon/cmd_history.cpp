// `stationctl history`: reads the result store read-only and prints a table, JSON or CSV.
#include "daemon/cmd_history.h"

#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "daemon/config.h"
#include "daemon/result_store.h"
#include "measure/result.h"

namespace station::daemon {

namespace {

// Where stationd keeps its results when nothing else is said (StateDirectory=stationd).
constexpr const char* kDefaultDatabase = "/var/lib/stationd/results.db";
constexpr int kMaxLimit = 1000000;

struct HistoryArgs {
  std::string database;
  std::string config;
  std::string since;
  std::string part;
  std::string limit = "100";  // parsed by parse_count
  bool json = false;
  bool csv = false;
  CLI::Option* since_option = nullptr;
  CLI::Option* part_option = nullptr;  // given, even as "", means "filter by part"
};

const std::string kTimeForms =
    "give ISO 8601 UTC (2026-12-16T10:00:00Z, 2026-12-16T10:00:00.5Z, or 2026-12-16 for "
    "midnight UTC) or a duration back from now (90s, 15m, 2h, 7d)";

bool all_digits(const std::string& s, size_t from, size_t n) {
  if (from + n > s.size()) return false;
  for (size_t i = from; i < from + n; ++i) {
    if (s[i] < '0' || s[i] > '9') return false;
  }
  return true;
}

int digits_at(const std::string& s, size_t from, size_t n) {
  int v = 0;
  for (size_t i = from; i < from + n; ++i) v = v * 10 + (s[i] - '0');
  return v;
}

std::chrono::system_clock::time_point parse_since(const std::string& text,
                                                  std::chrono::system_clock::time_point now) {
  using namespace std::chrono;
  const std::string bad = "--since: '" + text + "' is not a time; " + kTimeForms;

  // A duration: digits and one unit.
  if (!text.empty() && text.size() >= 2 && all_digits(text, 0, text.size() - 1)) {
    const char unit = text.back();
    long long unit_s = 0;
    if (unit == 's') unit_s = 1;
    if (unit == 'm') unit_s = 60;
    if (unit == 'h') unit_s = 3600;
    if (unit == 'd') unit_s = 86400;
    if (unit_s == 0) {
      throw UsageError("--since: '" + text + "' has an unknown unit '" + std::string(1, unit) +
                       "'; use s, m, h or d (90s, 15m, 2h, 7d)");
    }
    constexpr long long kMaxBackS = 100LL * 366 * 86400;  // also keeps the arithmetic in range
    const std::string number = text.substr(0, text.size() - 1);
    long long value = 0;
    const auto [end, ec] = std::from_chars(number.data(), number.data() + number.size(), value);
    if (ec != std::errc() || end != number.data() + number.size() || value > kMaxBackS / unit_s) {
      throw UsageError("--since: '" + text +
                       "' reaches back more than 100 years; give a date instead (2026-12-16)");
    }
    return now - seconds(value * unit_s);
  }

  // YYYY-MM-DD, optionally followed by THH:MM:SS[.fraction]Z.
  if (!(all_digits(text, 0, 4) && text.size() >= 10 && text[4] == '-' && all_digits(text, 5, 2) &&
        text[7] == '-' && all_digits(text, 8, 2))) {
    throw UsageError(bad);
  }
  const year_month_day date{year{digits_at(text, 0, 4)},
                            month{static_cast<unsigned>(digits_at(text, 5, 2))},
                            day{static_cast<unsigned>(digits_at(text, 8, 2))}};
  if (!date.ok()) {
    throw UsageError("--since: '" + text.substr(0, 10) + "' is not a day of the calendar; " +
                     kTimeForms);
  }
  system_clock::time_point t = sys_days(date);
  if (text.size() == 10) return t;

  if (!(text.size() >= 19 && text[10] == 'T' && all_digits(text, 11, 2) && text[13] == ':' &&
        all_digits(text, 14, 2) && text[16] == ':' && all_digits(text, 17, 2))) {
    throw UsageError(bad);
  }
  const int h = digits_at(text, 11, 2), m = digits_at(text, 14, 2), s = digits_at(text, 17, 2);
  if (h > 23 || m > 59 || s > 59) {
    throw UsageError("--since: '" + text + "' is not a time of day (00:00:00 to 23:59:59); " +
                     kTimeForms);
  }
  t += hours(h) + minutes(m) + seconds(s);
  size_t i = 19;
  if (i < text.size() && text[i] == '.') {
    ++i;
    long long fraction_ns = 0;
    int digits = 0;
    for (; i < text.size() && text[i] >= '0' && text[i] <= '9'; ++i, ++digits) {
      if (digits >= 9) throw UsageError("--since: '" + text + "' has more than 9 decimals");
      fraction_ns = fraction_ns * 10 + (text[i] - '0');
    }
    if (digits == 0) throw UsageError(bad);
    for (int k = digits; k < 9; ++k) fraction_ns *= 10;
    t += duration_cast<system_clock::duration>(nanoseconds(fraction_ns));
  }
  if (i + 1 != text.size() || text[i] != 'Z') {
    throw UsageError("--since: '" + text +
                     "' must end in Z: the times are UTC (2026-12-16T10:00:00Z)");
  }
  return t;
}

// Shortest text that reads back as the same double; "" for NaN (an empty CSV field).
std::string number_text(double v) {
  if (std::isnan(v)) return "";
  char buffer[64];
  const auto r = std::to_chars(buffer, buffer + sizeof buffer, v);
  return std::string(buffer, r.ptr);
}

// RFC 4180: a field with a comma, a quote, CR or LF goes in quotes, its quotes doubled. Leading
// or trailing spaces are quoted too, so that no reader trims them.
std::string csv_field(const std::string& value) {
  const bool quote = value.find_first_of(",\"\r\n") != std::string::npos ||
                     (!value.empty() && (value.front() == ' ' || value.back() == ' '));
  if (!quote) return value;
  std::string q = "\"";
  for (const char c : value) {
    if (c == '"') q += '"';
    q += c;
  }
  return q + "\"";
}

constexpr const char* kCsvHeader =
    "measurement_id,part_id,captured_at,completed_at,diameter_mm,uncertainty_mm,major_axis_mm,"
    "model,n_points,n_profiles,rms_fit_mm,arc_deg,decision,reason,cycle_time_ms,nominal_mm,"
    "tolerance_mm,stripe_left_ms,stripe_right_ms,pairing_ms,triangulation_ms,fit_ms,total_ms,"
    "calibration_created,cameras_used";

std::string csv_line(const StoredResult& stored) {
  const measure::Result& r = stored.result;
  const std::vector<std::string> fields = {
      std::to_string(r.measurement_id),
      csv_field(r.part_id),
      measure::format_timestamp(r.captured_at),
      measure::format_timestamp(r.completed_at),
      number_text(r.diameter_mm),
      number_text(r.uncertainty_mm),
      number_text(r.major_axis_mm),
      csv_field(r.model),
      std::to_string(r.n_points),
      std::to_string(r.n_profiles),
      number_text(r.rms_fit_mm),
      number_text(r.arc_deg),
      std::string(measure::to_string(r.decision)),
      csv_field(r.reason),
      number_text(r.cycle_time_ms),
      number_text(r.nominal_mm),
      number_text(r.tolerance_mm),
      number_text(r.timings.stripe_left_ms),
      number_text(r.timings.stripe_right_ms),
      number_text(r.timings.pairing_ms),
      number_text(r.timings.triangulation_ms),
      number_text(r.timings.fit_ms),
      number_text(r.timings.total_ms),
      csv_field(stored.calibration_created),
      std::to_string(r.cameras_used),
  };
  std::string line;
  for (const auto& f : fields) line += (line.empty() ? "" : ",") + f;
  return line;
}

// A part id or reason for the terminal: control characters (a PLC may send any byte) become
// \xNN so that they cannot break the table or drive the terminal.
std::string printable(const std::string& s) {
  std::string out;
  for (const char c : s) {
    const auto u = static_cast<unsigned char>(c);
    if (u < 0x20 || u == 0x7f) {
      char escaped[8];
      std::snprintf(escaped, sizeof escaped, "\\x%02x", u);
      out += escaped;
    } else {
      out += c;
    }
  }
  return out;
}

// Characters a terminal shows for UTF-8 text: bytes that do not continue a sequence.
size_t display_width(const std::string& s) {
  size_t n = 0;
  for (const char c : s) n += (static_cast<unsigned char>(c) & 0xc0) != 0x80;
  return n;
}

std::string fixed(double v, int decimals) {
  if (std::isnan(v)) return "-";
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "%.*f", decimals, v);
  return buffer;
}

struct TableRow {
  std::string id, part, captured_at, diameter, uncertainty, decision, cameras, cycle, reason;
};

void print_table(std::ostream& out, const std::vector<TableRow>& rows) {
  const TableRow header = {"id",       "part",    "captured_at", "diameter_mm", "uncertainty_mm",
                           "decision", "cameras", "cycle_ms",    "reason"};
  size_t id_w = header.id.size(), part_w = header.part.size();
  for (const auto& r : rows) {
    id_w = std::max(id_w, r.id.size());
    part_w = std::max(part_w, display_width(r.part));
  }
  auto pad_left = [](const std::string& s, size_t w) {
    const size_t n = display_width(s);
    return n >= w ? s : std::string(w - n, ' ') + s;
  };
  auto pad_right = [](const std::string& s, size_t w) {
    const size_t n = display_width(s);
    return n >= w ? s : s + std::string(w - n, ' ');
  };
  auto line = [&](const TableRow& r) {
    std::string l = pad_left(r.id, id_w) + "  " + pad_right(r.part, part_w) + "  " +
                    pad_right(r.captured_at, 27) + "  " + pad_left(r.diameter, 11) + "  " +
                    pad_left(r.uncertainty, 14) + "  " + pad_right(r.decision, 9) + "  " +
                    pad_left(r.cameras, 7) + "  " + pad_left(r.cycle, 8) + "  " + r.reason;
    while (!l.empty() && l.back() == ' ') l.pop_back();
    out << l << "\n";
  };
  line(header);
  for (const auto& r : rows) line(r);
}

// What the query asked for, for "no results" and the limit note.
std::string describe(const HistoryQuery& q) {
  std::string s;
  if (q.part_id) s += " for part '" + printable(*q.part_id) + "'";
  if (q.since) s += " since " + measure::format_timestamp(*q.since);
  return s;
}

int run_history(const HistoryArgs& a, std::ostream& out, std::ostream& err) {
  // Options first: a typo should not wait for a configuration or a database to be read.
  const int limit = static_cast<int>(parse_count("--limit", a.limit, 1, kMaxLimit));
  // Where the database is, and how to name that source in an error.
  std::string path = kDefaultDatabase;
  std::string source = "";
  if (!a.database.empty()) {
    path = a.database;
    source = "--database: ";
  } else if (!a.config.empty()) {
    try {
      path = load_config(a.config).results.database;
    } catch (const ConfigError& e) {
      throw UsageError("--config: " + std::string(e.what()));
    }
    source = "--config " + a.config + ": results.database: ";
  }

  HistoryQuery query;
  query.limit = limit;
  if (a.since_option->count() > 0) {
    query.since = parse_since(a.since, std::chrono::system_clock::now());
  }
  if (a.part_option->count() > 0) query.part_id = a.part;

  std::optional<ResultStore> store;
  try {
    store.emplace(path, ResultStore::Mode::kReadOnly);
  } catch (const StoreError& e) {
    std::string message = source + e.what();
    if (source.empty()) message += " (give --database PATH or --config FILE)";
    throw UsageError(message);
  }

  size_t shown = 0;
  std::vector<TableRow> rows;  // the table needs every width before its first line
  try {
    if (a.json) out << "[";
    if (a.csv) out << kCsvHeader << "\n";
    store->for_each(query, [&](const StoredResult& stored) {
      const measure::Result& r = stored.result;
      if (a.json) {
        nlohmann::json j = r;
        j["calibration_created"] = stored.calibration_created;
        // Replace, not throw, on bytes that are not UTF-8: a part id can hold any.
        out << (shown == 0 ? "\n" : ",\n")
            << j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
      } else if (a.csv) {
        out << csv_line(stored) << "\n";
      } else {
        rows.push_back(
            {std::to_string(r.measurement_id), r.part_id.empty() ? "-" : printable(r.part_id),
             measure::format_timestamp(r.captured_at), fixed(r.diameter_mm, 4),
             fixed(r.uncertainty_mm, 4), std::string(measure::to_string(r.decision)),
             std::to_string(r.cameras_used), fixed(r.cycle_time_ms, 1), printable(r.reason)});
      }
      ++shown;
    });
    if (a.json) out << (shown == 0 ? "]\n" : "\n]\n");
    if (!a.json && !a.csv && shown > 0) print_table(out, rows);
    out.flush();

    if (shown == 0) {
      const std::string none = "no results in " + path + describe(query);
      if (a.json || a.csv) {
        err << "stationctl: " << none << "\n";
      } else {
        out << none << "\n";
      }
    } else if (shown == static_cast<size_t>(query.limit)) {
      const std::uint64_t matching = store->count_matching(query);
      if (matching > shown) {
        err << "stationctl: note: showing the newest " << shown << " of " << matching << " results"
            << describe(query) << "; use --limit to see more\n";
      }
    }
  } catch (const StoreError& e) {
    throw UsageError(source + e.what());
  }
  return kExitOk;
}

}  // namespace

Command add_history_command(CLI::App& parent) {
  auto args = std::make_shared<HistoryArgs>();
  CLI::App* app = parent.add_subcommand(
      "history", "Show stored measurement results (works with stationd running or not)");
  app->footer(
      "TIME: ISO 8601 UTC (2026-12-16T10:00:00Z, 2026-12-16T10:00:00.5Z, 2026-12-16 = midnight "
      "UTC)\n      or a duration back from now (90s, 15m, 2h, 7d).\n"
      "The newest --limit matching results are shown, oldest first. Without --database or "
      "--config\nthe database is " +
      std::string(kDefaultDatabase) +
      ". --csv writes RFC 4180 quoting, one line per result.\n"
      "Exit status: 0 done (also when nothing matches), 2 bad options or database, 1 "
      "unexpected failure.");
  auto* database =
      app->add_option("--database", args->database, "result database (results.database)")
          ->type_name("PATH");
  app->add_option("--config", args->config, "stationd configuration to take results.database from")
      ->type_name("FILE")
      ->excludes(database);
  args->since_option =
      app->add_option("--since", args->since, "only results captured at or after TIME")
          ->type_name("TIME");
  args->part_option =
      app->add_option("--part", args->part, "only results of this part id (exact match)")
          ->type_name("ID");
  app->add_option("--limit", args->limit, "show at most the newest N results")
      ->capture_default_str()
      ->type_name("N");
  auto* json = app->add_flag("--json", args->json, "print a JSON array of result objects");
  app->add_flag("--csv", args->csv, "print CSV: a header line and one line per result")
      ->excludes(json);
  return {app,
          [args](std::ostream& out, std::ostream& err) { return run_history(*args, out, err); }};
}

}  // namespace station::daemon
