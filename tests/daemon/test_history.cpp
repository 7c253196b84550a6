// `stationctl history`, run as a program on result databases this test fills.
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "daemon/result_store.h"
#include "measure/result.h"
#include "tests/support/run_command.h"

namespace station::daemon {
namespace {

namespace fs = std::filesystem;
using measure::Decision;
using measure::Result;
using nlohmann::json;
using std::chrono::system_clock;
using test_support::CommandResult;
using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;
using ::testing::Not;

const std::string kBinary = STATION_BINARY_DIR "/daemon/stationctl";

// Part ids that a table, a CSV file or an SQL statement could get wrong.
const std::string kCommaQuotes = "B,2 \"quoted\"";
const std::string kNewline = "line\nbreak";
const std::string kSql = "'; DROP TABLE results; --";

Result result(std::uint64_t id, const std::string& part, const std::string& captured_at,
              Decision decision, double diameter_mm) {
  Result r;
  r.measurement_id = id;
  r.part_id = part;
  r.captured_at = measure::parse_timestamp(captured_at);
  r.completed_at = r.captured_at + std::chrono::milliseconds(250);
  r.decision = decision;
  r.diameter_mm = diameter_mm;
  r.uncertainty_mm = std::isnan(diameter_mm) ? diameter_mm : 0.0021;
  r.major_axis_mm = std::isnan(diameter_mm) ? diameter_mm : diameter_mm + 0.5;
  r.model = "circle-axis";
  r.n_points = std::isnan(diameter_mm) ? 0 : 1500;
  r.n_profiles = 1;
  r.rms_fit_mm = std::isnan(diameter_mm) ? diameter_mm : 0.012;
  r.arc_deg = std::isnan(diameter_mm) ? diameter_mm : 131.25;
  r.cycle_time_ms = 250.5;
  r.nominal_mm = 20.0;
  r.tolerance_mm = 0.05;
  r.timings = {11.0, 12.0, 3.0, 4.0, 20.0, 250.5};
  if (decision == Decision::kInvalid) r.reason = "no laser stripe in the left image";
  return r;
}

// Runs the file-based cases in JSON, so that ids are read back exactly.
std::vector<std::uint64_t> json_ids(const CommandResult& run) {
  std::vector<std::uint64_t> ids;
  const json j = json::parse(run.out, nullptr, false);
  if (!j.is_array()) {
    ADD_FAILURE() << "not a JSON array: " << run.out << run.err;
    return ids;
  }
  for (const auto& r : j) ids.push_back(r.at("measurement_id").get<std::uint64_t>());
  return ids;
}

std::vector<std::string> lines(const std::string& text) {
  std::vector<std::string> v;
  size_t start = 0;
  while (start < text.size()) {
    const size_t end = text.find('\n', start);
    v.push_back(text.substr(start, end - start));
    if (end == std::string::npos) break;
    start = end + 1;
  }
  return v;
}

// An RFC 4180 reader, independent of the writer: quoted fields may hold commas, "" and newlines.
std::vector<std::vector<std::string>> parse_csv(const std::string& text) {
  std::vector<std::vector<std::string>> rows(1, std::vector<std::string>(1));
  bool quoted = false;
  for (size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    std::string& field = rows.back().back();
    if (quoted) {
      if (c == '"' && i + 1 < text.size() && text[i + 1] == '"') {
        field += '"';
        ++i;
      } else if (c == '"') {
        quoted = false;
      } else {
        field += c;
      }
    } else if (c == '"') {
      quoted = true;
    } else if (c == ',') {
      rows.back().emplace_back();
    } else if (c == '\n') {
      rows.emplace_back(1);
    } else {
      field += c;
    }
  }
  if (rows.back().size() == 1 && rows.back()[0].empty()) rows.pop_back();  // the last newline
  return rows;
}

class History : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    scratch_ = std::make_unique<test_support::TempDir>("history_test");
    dir_ = scratch_->path().string();
    ResultStore store(fixed_db());
    store.append(result(1, "A-1", "2026-12-16T09:59:59.999999Z", Decision::kPass, 20.0012),
                 "2026-12-01T08:00:00.000000Z");
    store.append(
        result(2, kCommaQuotes, "2026-12-16T10:00:00.000000Z", Decision::kFailHigh, 20.0613),
        "2026-12-01T08:00:00.000000Z");
    store.append(result(3, "A-1", "2026-12-16T10:00:00.500000Z", Decision::kInvalid, NAN), "");
    store.append(result(4, kNewline, "2026-12-17T00:00:00.000000Z", Decision::kPass, 19.9987),
                 "2026-12-01T08:00:00.000000Z");
    Result one_camera = result(5, kSql, "2026-12-17T12:00:00.000000Z", Decision::kFailLow, 19.9);
    one_camera.cameras_used = 1;  // degraded: one camera through the laser plane
    store.append(one_camera, "2026-12-01T08:00:00.000000Z");
  }
  static void TearDownTestSuite() { scratch_.reset(); }

  static std::string fixed_db() { return dir_ + "/fixed.db"; }

  static CommandResult history(const std::string& args) {
    return test_support::run_command(test_support::shell_quote(kBinary) + " history " + args);
  }
  static CommandResult history_of(const std::string& db, const std::string& args) {
    return history("--database " + test_support::shell_quote(db) + " " + args);
  }

  static std::unique_ptr<test_support::TempDir> scratch_;
  static std::string dir_;
};

std::unique_ptr<test_support::TempDir> History::scratch_;
std::string History::dir_;

TEST_F(History, PrintsATableOldestFirst) {
  const CommandResult run = history_of(fixed_db(), "");
  ASSERT_EQ(run.status, 0) << run.err;
  const auto l = lines(run.out);
  ASSERT_EQ(l.size(), 6u) << run.out;  // the newline inside a part id does not make a line
  for (const char* column : {"id", "part", "captured_at", "diameter_mm", "uncertainty_mm",
                             "decision", "cameras", "cycle_ms", "reason"}) {
    EXPECT_THAT(l[0], HasSubstr(column));
  }
  EXPECT_THAT(l[1], HasSubstr("A-1"));
  EXPECT_THAT(l[1], HasSubstr("2026-12-16T09:59:59.999999Z"));
  EXPECT_THAT(l[1], HasSubstr("20.0012"));
  EXPECT_THAT(l[1], HasSubstr("0.0021"));
  EXPECT_THAT(l[1], HasSubstr("pass"));
  EXPECT_THAT(l[1], HasSubstr("250.5"));
  EXPECT_THAT(l[2], HasSubstr(kCommaQuotes));
  EXPECT_THAT(l[2], HasSubstr("fail-high"));
  EXPECT_THAT(l[3], HasSubstr("invalid"));
  EXPECT_THAT(l[3], HasSubstr("no laser stripe in the left image"));
  EXPECT_THAT(l[3], Not(HasSubstr("nan")));
  EXPECT_THAT(l[4], HasSubstr("line\\x0abreak"));
  EXPECT_THAT(l[5], HasSubstr(kSql));
  EXPECT_THAT(l[5], HasSubstr("fail-low"));
  // Columns line up: every row has its decision where the header has it.
  const size_t decision_column = l[0].find("decision");
  EXPECT_EQ(l[1].find("pass"), decision_column);
  EXPECT_EQ(l[5].find("fail-low"), decision_column);
  // The cameras column, right-aligned: 2 for stereo, 1 for a degraded (one-camera) result.
  const size_t cameras_end = l[0].find("cameras") + std::string("cameras").size();
  EXPECT_EQ(l[1].substr(cameras_end - 1, 1), "2") << l[1];
  EXPECT_EQ(l[5].substr(cameras_end - 1, 1), "1") << l[5];
}

TEST_F(History, JsonIsAnArrayOfResultObjectsThatReadBack) {
  const CommandResult run = history_of(fixed_db(), "--json");
  ASSERT_EQ(run.status, 0) << run.err;
  const json j = json::parse(run.out);
  ASSERT_TRUE(j.is_array());
  ASSERT_EQ(j.size(), 5u);
  EXPECT_EQ(j[0]["part_id"], "A-1");
  EXPECT_EQ(j[0]["diameter_mm"].get<double>(), 20.0012);
  EXPECT_EQ(j[0]["calibration_created"], "2026-12-01T08:00:00.000000Z");
  EXPECT_EQ(j[0]["captured_at"], "2026-12-16T09:59:59.999999Z");
  EXPECT_EQ(j[1]["part_id"], kCommaQuotes);
  EXPECT_TRUE(j[2]["diameter_mm"].is_null());
  EXPECT_EQ(j[2]["decision"], "invalid");
  EXPECT_EQ(j[2]["reason"], "no laser stripe in the left image");
  EXPECT_EQ(j[2]["calibration_created"], "");
  EXPECT_EQ(j[3]["part_id"], kNewline);
  EXPECT_EQ(j[4]["part_id"], kSql);
  EXPECT_EQ(j[0]["cameras_used"], 2);
  EXPECT_EQ(j[4]["cameras_used"], 1);
  // Each object is measure::Result's JSON form: it reads back into one.
  const Result back = j[1].get<Result>();
  EXPECT_EQ(back.measurement_id, 2u);
  EXPECT_EQ(back.decision, Decision::kFailHigh);
  EXPECT_EQ(back.diameter_mm, 20.0613);
  EXPECT_EQ(back.timings.fit_ms, 20.0);
  EXPECT_EQ(back.completed_at, measure::parse_timestamp("2026-12-16T10:00:00.250000Z"));
}

TEST_F(History, CsvQuotesCommasQuotesAndNewlines) {
  const CommandResult run = history_of(fixed_db(), "--csv");
  ASSERT_EQ(run.status, 0) << run.err;
  EXPECT_THAT(run.out, HasSubstr(",\"B,2 \"\"quoted\"\"\","));
  EXPECT_THAT(run.out, HasSubstr(",\"line\nbreak\","));
  const auto rows = parse_csv(run.out);
  ASSERT_EQ(rows.size(), 6u) << run.out;
  const auto& header = rows[0];
  ASSERT_EQ(header.size(), 25u);
  EXPECT_EQ(header[0], "measurement_id");
  EXPECT_EQ(header[1], "part_id");
  EXPECT_EQ(header[4], "diameter_mm");
  EXPECT_EQ(header[12], "decision");
  EXPECT_EQ(header[23], "calibration_created");
  EXPECT_EQ(header[24], "cameras_used");
  for (size_t i = 1; i < rows.size(); ++i) ASSERT_EQ(rows[i].size(), header.size()) << i;
  EXPECT_EQ(rows[1][1], "A-1");
  EXPECT_EQ(rows[1][4], "20.0012");
  EXPECT_EQ(rows[2][1], kCommaQuotes);
  EXPECT_EQ(rows[3][4], "");  // NaN: an empty field
  EXPECT_EQ(rows[3][12], "invalid");
  EXPECT_EQ(rows[3][13], "no laser stripe in the left image");
  EXPECT_EQ(rows[4][1], kNewline);
  EXPECT_EQ(rows[5][1], kSql);
  EXPECT_EQ(rows[5][0], "5");
  EXPECT_EQ(rows[1][24], "2");
  EXPECT_EQ(rows[5][24], "1");
}

TEST_F(History, SinceTakesIsoTimesAndDays) {
  EXPECT_THAT(json_ids(history_of(fixed_db(), "--json --since 2026-12-16T10:00:00Z")),
              ElementsAre(2, 3, 4, 5));
  EXPECT_THAT(json_ids(history_of(fixed_db(), "--json --since 2026-12-16T10:00:00.000001Z")),
              ElementsAre(3, 4, 5));
  EXPECT_THAT(json_ids(history_of(fixed_db(), "--json --since 2026-12-16T10:00:00.5Z")),
              ElementsAre(3, 4, 5));
  EXPECT_THAT(json_ids(history_of(fixed_db(), "--json --since 2026-12-17")), ElementsAre(4, 5));
  EXPECT_THAT(json_ids(history_of(fixed_db(), "--json --since 2026-12-16")),
              ElementsAre(1, 2, 3, 4, 5));
  const CommandResult later = history_of(fixed_db(), "--since 2027-01-01");
  EXPECT_EQ(later.status, 0) << later.err;
  EXPECT_THAT(later.out,
              HasSubstr("no results in " + fixed_db() + " since 2027-01-01T00:00:00.000000Z"));
}

TEST_F(History, SinceTakesDurationsBackFromNow) {
  // Minutes between the results and the boundaries: no timing is tight.
  const std::string db = dir_ + "/recent.db";
  {
    ResultStore store(db);
    const auto now = system_clock::now();
    const std::pair<int, std::chrono::minutes> ages[] = {{1, std::chrono::hours(50)},
                                                         {2, std::chrono::hours(3)},
                                                         {3, std::chrono::minutes(30)},
                                                         {4, std::chrono::minutes(5)}};
    for (const auto& [id, age] : ages) {
      Result r = result(id, "R", "2026-01-01T00:00:00Z", Decision::kPass, 20.0);
      r.captured_at = now - age;
      store.append(r, "");
    }
  }
  EXPECT_THAT(json_ids(history_of(db, "--json --since 1h")), ElementsAre(3, 4));
  EXPECT_THAT(json_ids(history_of(db, "--json --since 10m")), ElementsAre(4));
  EXPECT_THAT(json_ids(history_of(db, "--json --since 14400s")), ElementsAre(2, 3, 4));
  EXPECT_THAT(json_ids(history_of(db, "--json --since 2d")), ElementsAre(2, 3, 4));
  EXPECT_THAT(json_ids(history_of(db, "--json --since 3d")), ElementsAre(1, 2, 3, 4));
  EXPECT_THAT(json_ids(history_of(db, "--json --since 1m")), IsEmpty());
}

TEST_F(History, PartSelectsExactlyThatPartEvenWhenItLooksLikeSql) {
  EXPECT_THAT(json_ids(history_of(fixed_db(), "--json --part A-1")), ElementsAre(1, 3));
  EXPECT_THAT(json_ids(history_of(fixed_db(), "--json --part " + test_support::shell_quote(kSql))),
              ElementsAre(5));
  EXPECT_THAT(
      json_ids(history_of(fixed_db(), "--json --part " + test_support::shell_quote(kCommaQuotes))),
      ElementsAre(2));
  EXPECT_THAT(json_ids(history_of(fixed_db(), "--json --part A-1 --since 2026-12-16T10:00:00Z")),
              ElementsAre(3));
  const CommandResult none = history_of(fixed_db(), "--part nobody");
  EXPECT_EQ(none.status, 0);
  EXPECT_THAT(none.out, HasSubstr("no results in " + fixed_db() + " for part 'nobody'"));
  EXPECT_EQ(ResultStore(fixed_db(), ResultStore::Mode::kReadOnly).count(), 5u);
}

TEST_F(History, LimitKeepsTheNewestAndSaysWhatItLeftOut) {
  const CommandResult two = history_of(fixed_db(), "--json --limit 2");
  EXPECT_THAT(json_ids(two), ElementsAre(4, 5));
  EXPECT_THAT(two.err, HasSubstr("showing the newest 2 of 5 results"));
  EXPECT_THAT(json_ids(history_of(fixed_db(), "--json --limit 1 --part A-1")), ElementsAre(3));
  const CommandResult all = history_of(fixed_db(), "--json --limit 5");
  EXPECT_THAT(json_ids(all), ElementsAre(1, 2, 3, 4, 5));
  EXPECT_THAT(all.err, IsEmpty());
  const CommandResult table = history_of(fixed_db(), "--limit 3");
  EXPECT_EQ(lines(table.out).size(), 4u);
}

TEST_F(History, EmptyHistoryIsNotAnError) {
  const std::string db = dir_ + "/empty.db";
  { ResultStore store(db); }
  const CommandResult text = history_of(db, "");
  EXPECT_EQ(text.status, 0) << text.err;
  EXPECT_EQ(text.out, "no results in " + db + "\n");
  const CommandResult j = history_of(db, "--json");
  EXPECT_EQ(j.status, 0) << j.err;
  EXPECT_EQ(json::parse(j.out), json::array());
  const CommandResult csv = history_of(db, "--csv");
  EXPECT_EQ(csv.status, 0) << csv.err;
  EXPECT_EQ(lines(csv.out).size(), 1u);  // the header alone
  EXPECT_THAT(csv.err, HasSubstr("no results in " + db));
}

TEST_F(History, ReadsWhileTheWriterHasTheDatabaseOpen) {
  const std::string db = dir_ + "/live.db";
  ResultStore writer(db);
  writer.append(result(41, "LIVE", "2026-12-16T10:00:00Z", Decision::kPass, 20.0), "");
  EXPECT_THAT(json_ids(history_of(db, "--json")), ElementsAre(41));
  writer.append(result(42, "LIVE", "2026-12-16T10:00:01Z", Decision::kPass, 20.0), "");
  EXPECT_THAT(json_ids(history_of(db, "--json")), ElementsAre(41, 42));
  writer.append(result(43, "LIVE", "2026-12-16T10:00:02Z", Decision::kPass, 20.0), "");
  EXPECT_EQ(writer.count(), 3u);  // the reader never got in the writer's way
}

TEST_F(History, TakesTheDatabaseFromTheConfig) {
  const std::string config_dir = dir_ + "/etc";
  fs::create_directories(config_dir);
  fs::copy_file(fixed_db(), config_dir + "/results.db", fs::copy_options::overwrite_existing);
  std::ofstream(config_dir + "/stationd.toml")
      << "[measure]\naxis = [0, 1, 0]\n\n[results]\ndatabase = \"results.db\"\n";
  // A relative results.database resolves against the config's directory outside systemd.
  const CommandResult run = test_support::run_command(
      "env -u STATE_DIRECTORY -u RUNTIME_DIRECTORY " + test_support::shell_quote(kBinary) +
      " history --json --config " + test_support::shell_quote(config_dir + "/stationd.toml"));
  EXPECT_EQ(run.status, 0) << run.err;
  EXPECT_THAT(json_ids(run), ElementsAre(1, 2, 3, 4, 5));

  std::ofstream(config_dir + "/broken.toml") << "[results\ndatabase = 3\n";
  const CommandResult broken =
      history("--config " + test_support::shell_quote(config_dir + "/broken.toml"));
  EXPECT_EQ(broken.status, 2);
  EXPECT_THAT(broken.err, HasSubstr("--config"));
  EXPECT_THAT(broken.err, HasSubstr("broken.toml"));
}

TEST_F(History, ErrorsExitTwoAndNameTheOption) {
  struct Case {
    std::string args, expected;
  };
  const std::string missing = dir_ + "/nowhere/results.db";
  const std::string text_file = dir_ + "/notes.txt";
  std::ofstream(text_file) << "this is not a database, it is a list of parts\n";
  const std::vector<Case> cases = {
      {"--database " + test_support::shell_quote(missing),
       "--database: no result database at " + missing +
           ": is results.database right? stationd creates it on its first measurement"},
      {"--database " + test_support::shell_quote(text_file),
       text_file + " is not a result database: "},
      {"--database " + test_support::shell_quote(fixed_db()) + " --since yesterday",
       "--since: 'yesterday'"},
      {"--database " + test_support::shell_quote(fixed_db()) + " --since 2026-13-01",
       "--since: '2026-13-01'"},
      {"--database " + test_support::shell_quote(fixed_db()) + " --since 2026-12-16T25:00:00Z",
       "--since"},
      {"--database " + test_support::shell_quote(fixed_db()) + " --since 2026-12-16T10:00:00",
       "must end in Z"},
      {"--database " + test_support::shell_quote(fixed_db()) + " --since 3w", "unknown unit 'w'"},
      {"--database " + test_support::shell_quote(fixed_db()) + " --limit 0", "--limit"},
      {"--database " + test_support::shell_quote(fixed_db()) + " --limit 1000001", "--limit"},
      {"--database " + test_support::shell_quote(fixed_db()) + " --limit many", "--limit"},
      {"--database " + test_support::shell_quote(fixed_db()) + " --json --csv", "--json"},
      {"--database " + test_support::shell_quote(fixed_db()) + " --config x.toml", "--config"},
  };
  for (const auto& c : cases) {
    const CommandResult run = history(c.args);
    EXPECT_EQ(run.status, 2) << c.args << "\n" << run.err;
    EXPECT_THAT(run.err, HasSubstr(c.expected)) << c.args;
    EXPECT_THAT(run.out, IsEmpty()) << c.args;
  }
  EXPECT_FALSE(fs::exists(dir_ + "/nowhere"));  // read-only: nothing created
}

}  // namespace
}  // namespace station::daemon
