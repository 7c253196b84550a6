// The result store: round trip, id rules, WAL, queries, a concurrent reader, bad files, SIGKILL.
#include "daemon/result_store.h"

#include <signal.h>
#include <sqlite3.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/support/files.h"

namespace station::daemon {
namespace {

namespace fs = std::filesystem;
using measure::Decision;
using measure::Result;
using std::chrono::microseconds;
using std::chrono::seconds;
using ::testing::HasSubstr;
using Clock = std::chrono::system_clock;

constexpr int kConcurrentResults = 200;  // appended while another connection reads
constexpr int kKilledChildResults = 25;  // appended by a child that is then SIGKILLed

const Clock::time_point kBase = measure::parse_timestamp("2026-12-16T10:00:00Z");

// A result with a different value in every field, derived from its id, so that any column mixed
// up with another or any row torn between two appends shows.
Result sample(std::uint64_t id, const std::string& part = "") {
  Result r;
  const double k = static_cast<double>(id);
  r.measurement_id = id;
  r.diameter_mm = 20.0 + 0.001 * k;
  r.uncertainty_mm = 0.002 + 1e-6 * k;
  r.major_axis_mm = 20.5 + 0.001 * k;
  r.model = id % 2 ? "circle-axis" : "cylinder";
  r.n_points = 1000 + static_cast<int>(id);
  r.n_profiles = 1 + static_cast<int>(id % 4);
  r.rms_fit_mm = 0.01 + 1e-5 * k;
  r.arc_deg = 120.0 + 0.1 * k;
  r.decision = id % 3 == 0 ? Decision::kFailHigh : Decision::kPass;
  r.reason = "";
  r.part_id = part.empty() ? "P" + std::to_string(id) : part;
  r.captured_at = kBase + seconds(id) + microseconds(123456);
  r.completed_at = r.captured_at + microseconds(250000 + id);
  r.cycle_time_ms = 250.0 + 0.001 * k;
  r.nominal_mm = 20.0;
  r.tolerance_mm = 0.05;
  r.timings = {10.0 + k, 11.0 + k, 12.0 + k, 13.0 + k, 14.0 + k, 60.0 + k, 21.0 + k};
  r.cameras_used = id % 5 == 0 ? 1 : 2;
  measure::set_uncertainty(r,
                           {{measure::kStripeNoiseComponent, 0.002 + 1e-6 * k},
                            {measure::kLeftCameraComponent, 0.0003 + 1e-7 * k},
                            {measure::kRightCameraComponent, id % 7 == 0 ? Result::kNaN : 0.0004}});
  r.uncertainty_note = id % 2 ? "" : "note " + std::to_string(id);
  return r;
}

// Equal, or both NaN.
void expect_same_number(double a, double b, const char* what) {
  if (std::isnan(a)) {
    EXPECT_TRUE(std::isnan(b)) << what << ": expected NaN, got " << b;
  } else {
    EXPECT_EQ(a, b) << what;
  }
}

void expect_same(const Result& want, const Result& got) {
  expect_same_number(want.diameter_mm, got.diameter_mm, "diameter_mm");
  expect_same_number(want.uncertainty_mm, got.uncertainty_mm, "uncertainty_mm");
  expect_same_number(want.major_axis_mm, got.major_axis_mm, "major_axis_mm");
  EXPECT_EQ(want.model, got.model);
  EXPECT_EQ(want.n_points, got.n_points);
  EXPECT_EQ(want.n_profiles, got.n_profiles);
  expect_same_number(want.rms_fit_mm, got.rms_fit_mm, "rms_fit_mm");
  expect_same_number(want.arc_deg, got.arc_deg, "arc_deg");
  EXPECT_EQ(want.decision, got.decision);
  EXPECT_EQ(want.reason, got.reason);
  EXPECT_EQ(want.measurement_id, got.measurement_id);
  EXPECT_EQ(want.part_id, got.part_id);
  EXPECT_EQ(want.captured_at, got.captured_at);
  EXPECT_EQ(want.completed_at, got.completed_at);
  expect_same_number(want.cycle_time_ms, got.cycle_time_ms, "cycle_time_ms");
  expect_same_number(want.nominal_mm, got.nominal_mm, "nominal_mm");
  expect_same_number(want.tolerance_mm, got.tolerance_mm, "tolerance_mm");
  expect_same_number(want.timings.stripe_left_ms, got.timings.stripe_left_ms, "stripe_left_ms");
  expect_same_number(want.timings.stripe_right_ms, got.timings.stripe_right_ms, "stripe_right_ms");
  expect_same_number(want.timings.stripe_ms, got.timings.stripe_ms, "stripe_ms");
  expect_same_number(want.timings.pairing_ms, got.timings.pairing_ms, "pairing_ms");
  expect_same_number(want.timings.triangulation_ms, got.timings.triangulation_ms,
                     "triangulation_ms");
  expect_same_number(want.timings.fit_ms, got.timings.fit_ms, "fit_ms");
  expect_same_number(want.timings.total_ms, got.timings.total_ms, "total_ms");
  EXPECT_EQ(want.cameras_used, got.cameras_used);
  ASSERT_EQ(want.uncertainty_budget.size(), got.uncertainty_budget.size());
  for (size_t i = 0; i < want.uncertainty_budget.size(); ++i) {
    EXPECT_EQ(want.uncertainty_budget[i].name, got.uncertainty_budget[i].name);
    expect_same_number(want.uncertainty_budget[i].mm, got.uncertainty_budget[i].mm, "budget");
  }
  EXPECT_EQ(want.uncertainty_note, got.uncertainty_note);
  EXPECT_EQ(want.coverage_factor, got.coverage_factor);
  expect_same_number(want.expanded_uncertainty_mm, got.expanded_uncertainty_mm, "expanded");
}

std::vector<std::uint64_t> ids(const std::vector<StoredResult>& results) {
  std::vector<std::uint64_t> v;
  for (const auto& r : results) v.push_back(r.result.measurement_id);
  return v;
}

// A separate SQLite connection: the file as any other program sees it.
class RawDb {
 public:
  explicit RawDb(const std::string& path) {
    if (sqlite3_open_v2(path.c_str(), &db_, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE, nullptr) !=
        SQLITE_OK) {
      ADD_FAILURE() << "cannot open " << path;
    }
  }
  ~RawDb() { sqlite3_close(db_); }
  void exec(const std::string& sql) {
    char* error = nullptr;
    ASSERT_EQ(sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &error), SQLITE_OK)
        << sql << ": " << (error ? error : "");
  }
  // The first column of the first row, as text ("NULL" for NULL).
  std::string value(const std::string& sql) {
    sqlite3_stmt* stmt = nullptr;
    std::string v = "(error)";
    if (sqlite3_prepare_v2(db_, sql.c_str(), -1, &stmt, nullptr) == SQLITE_OK &&
        sqlite3_step(stmt) == SQLITE_ROW) {
      const auto* text = reinterpret_cast<const char*>(sqlite3_column_text(stmt, 0));
      v = text ? std::string(text, sqlite3_column_bytes(stmt, 0)) : "NULL";
    }
    sqlite3_finalize(stmt);
    return v;
  }

 private:
  sqlite3* db_ = nullptr;
};

using test_support::read_text;

class ResultStoreTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    scratch_ = std::make_unique<test_support::TempDir>("result_store_test");
    dir_ = scratch_->path().string();
  }
  static void TearDownTestSuite() { scratch_.reset(); }

  // A database file of this test alone.
  static std::string db(const std::string& name = "") {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    return dir_ + "/" + info->name() + name + ".db";
  }

  static std::unique_ptr<test_support::TempDir> scratch_;
  static std::string dir_;
};

std::unique_ptr<test_support::TempDir> ResultStoreTest::scratch_;
std::string ResultStoreTest::dir_;

TEST_F(ResultStoreTest, RoundTripsEveryFieldIncludingNaNAndInvalidResults) {
  const Result full = sample(7, "SN-0007");
  Result invalid = measure::invalid_result("no laser stripe in the left image");
  invalid.measurement_id = 8;
  invalid.part_id = "SN-0008";
  invalid.model = "circle-axis";
  invalid.captured_at = kBase + microseconds(999999);
  invalid.completed_at = kBase + seconds(2) + microseconds(1);
  invalid.cycle_time_ms = 1000.001;
  invalid.timings.fit_ms = std::numeric_limits<double>::quiet_NaN();  // NaN in the JSON column
  Result infinite = sample(9);
  infinite.diameter_mm = std::numeric_limits<double>::infinity();
  infinite.nominal_mm = Result::kNaN;
  infinite.tolerance_mm = Result::kNaN;
  infinite.captured_at = measure::parse_timestamp("1969-12-31T23:59:59.500000Z");  // before 1970

  {
    ResultStore store(db());
    store.append(full, "2026-12-01T08:00:00.000000Z");
    store.append(invalid, "");
    store.append(infinite, "2026-12-01T08:00:00.000000Z");
  }
  ResultStore store(db(), ResultStore::Mode::kReadOnly);
  const auto got = store.query({});
  ASSERT_EQ(got.size(), 3u);
  expect_same(full, got[0].result);
  EXPECT_EQ(got[0].calibration_created, "2026-12-01T08:00:00.000000Z");
  expect_same(invalid, got[1].result);
  EXPECT_FALSE(got[1].result.valid());
  EXPECT_EQ(got[1].calibration_created, "");
  expect_same(infinite, got[2].result);

  // NaN is stored as NULL, so that other tools see "no value", not a number.
  RawDb raw(db());
  EXPECT_EQ(raw.value("SELECT diameter_mm FROM results WHERE measurement_id = 8"), "NULL");
  EXPECT_EQ(raw.value("SELECT decision FROM results WHERE measurement_id = 8"), "invalid");
  EXPECT_EQ(raw.value("SELECT captured_at FROM results WHERE measurement_id = 7"),
            "2026-12-16T10:00:07.123456Z");
  EXPECT_EQ(raw.value("SELECT captured_at_us FROM results WHERE measurement_id = 7"),
            std::to_string((1797415200LL + 7) * 1000000 + 123456));
  EXPECT_EQ(raw.value("SELECT captured_at_us FROM results WHERE measurement_id = 9"), "-500000");
}

TEST_F(ResultStoreTest, RefusesIdsThatAreNotAboveTheLastOne) {
  ResultStore store(db());
  EXPECT_EQ(store.last_measurement_id(), 0u);
  EXPECT_THROW(store.append(sample(0), ""), StoreError);  // 0 is not above an empty store's 0
  store.append(sample(5), "");
  try {
    store.append(sample(5), "");
    FAIL() << "an equal id was stored";
  } catch (const StoreError& e) {
    EXPECT_THAT(e.what(), HasSubstr(db()));
    EXPECT_THAT(e.what(), HasSubstr("never reused"));
    EXPECT_THAT(e.what(), HasSubstr("up to 5"));
  }
  EXPECT_THROW(store.append(sample(3), ""), StoreError);
  EXPECT_EQ(store.count(), 1u);
  EXPECT_EQ(store.last_measurement_id(), 5u);
  store.append(sample(6), "");
  store.append(sample(100), "");  // gaps are fine: only reuse is not
  EXPECT_EQ(store.count(), 3u);
  EXPECT_EQ(store.last_measurement_id(), 100u);
}

TEST_F(ResultStoreTest, ReopenContinuesFromTheLastStoredId) {
  {
    ResultStore store(db());
    for (std::uint64_t id = 1; id <= 3; ++id) store.append(sample(id), "");
  }
  ResultStore store(db());
  EXPECT_EQ(store.last_measurement_id(), 3u);
  EXPECT_EQ(store.count(), 3u);
  EXPECT_THROW(store.append(sample(3), ""), StoreError);
  store.append(sample(4), "");
  EXPECT_EQ(store.last_measurement_id(), 4u);
}

TEST_F(ResultStoreTest, UsesWalAndSchemaVersionTwoWithIndexes) {
  {
    ResultStore store(db());
    store.append(sample(1), "");
    EXPECT_TRUE(fs::exists(db() + "-wal"));
  }
  // The -wal and -shm files stay after stationd stops, for readers without write access.
  EXPECT_TRUE(fs::exists(db() + "-wal"));
  EXPECT_TRUE(fs::exists(db() + "-shm"));
  // Bytes 18 and 19 of the header are 2 in WAL mode (sqlite.org/fileformat.html).
  const std::string header = read_text(db()).substr(0, 100);
  ASSERT_EQ(header.size(), 100u);
  EXPECT_EQ(header[18], 2);
  EXPECT_EQ(header[19], 2);
  RawDb raw(db());
  EXPECT_EQ(raw.value("PRAGMA journal_mode"), "wal");
  EXPECT_EQ(raw.value("PRAGMA user_version"), "2");
  EXPECT_EQ(raw.value("SELECT count(*) FROM sqlite_master WHERE type = 'index' AND tbl_name = "
                      "'results' AND (sql LIKE '%(captured_at_us)%' OR sql LIKE '%(part_id)%')"),
            "2");
}

TEST_F(ResultStoreTest, QueriesBySincePartAndLimitNewestFirstReturnedOldestFirst) {
  ResultStore store(db());
  for (std::uint64_t id = 1; id <= 10; ++id) store.append(sample(id, id % 2 ? "A" : "B"), "");

  EXPECT_EQ(ids(store.query({})), (std::vector<std::uint64_t>{1, 2, 3, 4, 5, 6, 7, 8, 9, 10}));

  // captured_at of id k is kBase + k s + 123456 us.
  HistoryQuery since;
  since.since = kBase + seconds(5) + microseconds(123456);  // exactly id 5's time: included
  EXPECT_EQ(ids(store.query(since)), (std::vector<std::uint64_t>{5, 6, 7, 8, 9, 10}));
  since.since = kBase + seconds(5) + microseconds(123457);  // one microsecond later
  EXPECT_EQ(ids(store.query(since)), (std::vector<std::uint64_t>{6, 7, 8, 9, 10}));
  since.since = *since.since - std::chrono::nanoseconds(500);  // between two microseconds
  EXPECT_EQ(ids(store.query(since)), (std::vector<std::uint64_t>{6, 7, 8, 9, 10}));
  EXPECT_EQ(store.count_matching(since), 5u);

  HistoryQuery part;
  part.part_id = "A";
  EXPECT_EQ(ids(store.query(part)), (std::vector<std::uint64_t>{1, 3, 5, 7, 9}));
  part.part_id = "a";  // exact, case included
  EXPECT_TRUE(store.query(part).empty());

  HistoryQuery limit;
  limit.limit = 3;
  EXPECT_EQ(ids(store.query(limit)), (std::vector<std::uint64_t>{8, 9, 10}));

  HistoryQuery all;
  all.part_id = "B";
  all.since = kBase + seconds(3);
  all.limit = 2;
  EXPECT_EQ(ids(store.query(all)), (std::vector<std::uint64_t>{8, 10}));
  EXPECT_EQ(store.count_matching(all), 4u);  // 4, 6, 8, 10

  HistoryQuery none;
  none.limit = 0;
  EXPECT_THROW(store.query(none), StoreError);
}

TEST_F(ResultStoreTest, ReaderInAnotherThreadSeesOnlyWholeRowsWhileTheWriterAppends) {
  ResultStore writer(db());
  ResultStore reader(db(), ResultStore::Mode::kReadOnly);
  std::atomic<bool> done{false};
  std::thread writing([&] {
    for (int id = 1; id <= kConcurrentResults; ++id) writer.append(sample(id), "calib");
    done = true;
  });

  int reads = 0;
  size_t last_seen = 0;
  bool finished = false;
  while (!finished) {
    finished = done;  // one more read after the writer finished
    HistoryQuery q;
    q.limit = 1000;
    const auto got = reader.query(q);
    ++reads;
    ASSERT_GE(got.size(), last_seen) << "rows disappeared";
    last_seen = got.size();
    for (size_t i = 0; i < got.size(); ++i) {
      ASSERT_EQ(got[i].result.measurement_id, i + 1) << "a row is missing or out of order";
      const Result want = sample(i + 1);
      EXPECT_EQ(got[i].result.part_id, want.part_id);
      EXPECT_EQ(got[i].result.diameter_mm, want.diameter_mm);
      EXPECT_EQ(got[i].result.completed_at, want.completed_at);
      EXPECT_EQ(got[i].result.timings.total_ms, want.timings.total_ms);
      EXPECT_EQ(got[i].calibration_created, "calib");
    }
    EXPECT_GE(reader.last_measurement_id(), got.size());
  }
  writing.join();
  EXPECT_EQ(last_seen, static_cast<size_t>(kConcurrentResults));
  EXPECT_EQ(reader.count(), static_cast<std::uint64_t>(kConcurrentResults));
  EXPECT_EQ(reader.last_measurement_id(), static_cast<std::uint64_t>(kConcurrentResults));
  RecordProperty("reads", reads);
}

TEST_F(ResultStoreTest, RefusesAFileThatIsNotADatabaseAndLeavesItAlone) {
  const std::string path = db();
  {
    std::ofstream out(path);
    for (int i = 0; i < 100; ++i) out << "line " << i << " of a text file\n";
  }
  const std::string before = read_text(path);
  for (const auto mode : {ResultStore::Mode::kReadWrite, ResultStore::Mode::kReadOnly}) {
    try {
      ResultStore store(path, mode);
      FAIL() << "a text file was opened as a result database";
    } catch (const StoreError& e) {
      EXPECT_THAT(e.what(), HasSubstr(path + " is not a result database: "));
      EXPECT_THAT(e.what(), HasSubstr("move it away or set results.database to another file"));
    }
  }
  EXPECT_EQ(read_text(path), before);
}

TEST_F(ResultStoreTest, RefusesAnotherProgramsDatabaseWithoutSwitchingItToWal) {
  const std::string path = db();
  {
    RawDb raw(path);
    raw.exec("CREATE TABLE customers (name TEXT); INSERT INTO customers VALUES ('x')");
  }
  try {
    ResultStore store(path);
    FAIL() << "a foreign database was taken";
  } catch (const StoreError& e) {
    EXPECT_THAT(e.what(), HasSubstr(path + " is not a result database: "));
    EXPECT_THAT(e.what(), HasSubstr("another program"));
  }
  RawDb raw(path);
  EXPECT_EQ(raw.value("PRAGMA journal_mode"), "delete");
  EXPECT_EQ(raw.value("SELECT count(*) FROM sqlite_master WHERE name = 'results'"), "0");
}

TEST_F(ResultStoreTest, RefusesANewerSchemaVersion) {
  const std::string path = db();
  { ResultStore store(path); }
  {
    RawDb raw(path);
    raw.exec("PRAGMA user_version = 3");
  }
  for (const auto mode : {ResultStore::Mode::kReadWrite, ResultStore::Mode::kReadOnly}) {
    try {
      ResultStore store(path, mode);
      FAIL() << "schema 3 was opened";
    } catch (const StoreError& e) {
      EXPECT_THAT(e.what(), HasSubstr(path + " is not a result database: "));
      EXPECT_THAT(e.what(),
                  HasSubstr("schema version is 3 and this stationd knows versions 1 to 2"));
      EXPECT_THAT(e.what(), HasSubstr("newer stationd"));
    }
  }
}

// A file of schema 1 as the stationd before schema 2 wrote it, with one result.
void write_schema_1(const std::string& path) {
  RawDb raw(path);
  raw.exec(
      "CREATE TABLE results (measurement_id INTEGER PRIMARY KEY, part_id TEXT NOT NULL,"
      " captured_at TEXT NOT NULL, captured_at_us INTEGER NOT NULL, completed_at TEXT NOT NULL,"
      " diameter_mm REAL, uncertainty_mm REAL, major_axis_mm REAL, model TEXT NOT NULL,"
      " n_points INTEGER NOT NULL, n_profiles INTEGER NOT NULL, rms_fit_mm REAL, arc_deg REAL,"
      " decision TEXT NOT NULL, reason TEXT NOT NULL, cycle_time_ms REAL, nominal_mm REAL,"
      " tolerance_mm REAL, timings_json TEXT NOT NULL, calibration_created TEXT NOT NULL);"
      "CREATE INDEX results_captured_at_us ON results (captured_at_us);"
      "CREATE INDEX results_part_id ON results (part_id);"
      "PRAGMA user_version = 1;"
      "INSERT INTO results VALUES (7, 'P7', '2026-12-16T10:00:07.123456Z', 1797415207123456,"
      " '2026-12-16T10:00:07.373463Z', 20.007, 0.002007, 20.507, 'circle-axis', 1007, 4, 0.01007,"
      " 120.7, 'pass', '', 250.007, 20.0, 0.05, '{\"total_ms\": 28.0}', '2026-12-01T08:00:00Z');");
}

// stationctl history reads a schema-1 file as it is (cameras_used 2 for every row, as they were
// all stereo) and changes nothing; stationd migrates it to schema 2 in one transaction, keeping
// every row, and stores one-camera results in it.
TEST_F(ResultStoreTest, ASchemaOneFileIsReadAsItIsAndMigratedByTheWriter) {
  const std::string path = db();
  write_schema_1(path);
  {
    ResultStore reader(path, ResultStore::Mode::kReadOnly);
    const auto rows = reader.query({});
    ASSERT_EQ(rows.size(), 1u);
    EXPECT_EQ(rows[0].result.measurement_id, 7u);
    EXPECT_EQ(rows[0].result.diameter_mm, 20.007);
    EXPECT_EQ(rows[0].result.cameras_used, 2);
    EXPECT_TRUE(rows[0].result.uncertainty_budget.empty());
    EXPECT_EQ(rows[0].result.coverage_factor, 2.0);
    EXPECT_EQ(rows[0].result.expanded_uncertainty_mm, 2.0 * 0.002007);
    EXPECT_EQ(rows[0].result.timings.total_ms, 28.0);
    EXPECT_EQ(rows[0].calibration_created, "2026-12-01T08:00:00Z");
    EXPECT_EQ(reader.migrated_from(), 0);
  }
  EXPECT_EQ(RawDb(path).value("PRAGMA user_version"), "1");

  {
    ResultStore writer(path);
    EXPECT_EQ(writer.migrated_from(), 1);
    EXPECT_EQ(writer.last_measurement_id(), 7u);
    Result one = sample(10);
    ASSERT_EQ(one.cameras_used, 1);
    writer.append(one, "c");
    const auto rows = writer.query({});
    ASSERT_EQ(rows.size(), 2u);
    EXPECT_EQ(rows[0].result.part_id, "P7");
    EXPECT_EQ(rows[0].result.cameras_used, 2);
    expect_same(one, rows[1].result);
  }
  RawDb raw(path);
  EXPECT_EQ(raw.value("PRAGMA user_version"), "2");
  EXPECT_EQ(raw.value("SELECT group_concat(cameras_used) FROM results"), "2,1");
  // Opened again: nothing more to migrate.
  ResultStore again(path);
  EXPECT_EQ(again.migrated_from(), 0);
  EXPECT_EQ(again.count(), 2u);
}

// A reader that opened the file at schema 1 sees the rows stationd stores after migrating it.
TEST_F(ResultStoreTest, AReaderOpenedBeforeTheMigrationReadsTheNewColumn) {
  const std::string path = db();
  write_schema_1(path);
  ResultStore reader(path, ResultStore::Mode::kReadOnly);
  ASSERT_EQ(reader.count(), 1u);
  {
    ResultStore writer(path);
    writer.append(sample(10), "");
  }
  const auto rows = reader.query({});
  ASSERT_EQ(rows.size(), 2u);
  EXPECT_EQ(rows[1].result.cameras_used, 1);
}

// A cameras_used or an uncertainty_json that another program wrote is named, not taken.
TEST_F(ResultStoreTest, ACamerasUsedOrUncertaintyJsonOfAnotherProgramIsNamed) {
  const std::string path = db();
  {
    ResultStore store(path);
    store.append(sample(1), "");
  }
  RawDb(path).exec("UPDATE results SET cameras_used = 3");
  ResultStore store(path, ResultStore::Mode::kReadOnly);
  try {
    store.query({});
    FAIL() << "cameras_used 3 was read";
  } catch (const StoreError& e) {
    EXPECT_THAT(e.what(), HasSubstr("result 1: cameras_used 3 is not 1 or 2"));
  }
  // So is an uncertainty_json that is not the store's.
  const std::pair<const char*, const char*> bad[] = {
      {"'[1]'", "uncertainty_json is not a JSON object"},
      {"'{\"budget\": 3}'", "uncertainty_json budget is not an array"},
      {"'{\"budget\": [[\"a\"]]}'", "budget holds an item that is not [name, mm]"},
      {"'{\"budget\": [[\"a\", \"x\"]]}'", "uncertainty_json a is not a number"},
      {"'{\"note\": 1}'", "uncertainty_json note is not a string"}};
  for (const auto& [json_text, message] : bad) {
    RawDb(path).exec(std::string("UPDATE results SET cameras_used = 2, uncertainty_json = ") +
                     json_text);
    try {
      store.query({});
      ADD_FAILURE() << json_text << " was read";
    } catch (const StoreError& e) {
      EXPECT_THAT(e.what(), HasSubstr(message)) << json_text;
    }
  }
}

TEST_F(ResultStoreTest, ReadOnlyNeverCreatesAMissingFile) {
  const std::string path = dir_ + "/missing/results.db";
  try {
    ResultStore store(path, ResultStore::Mode::kReadOnly);
    FAIL() << "a missing database was opened";
  } catch (const StoreError& e) {
    EXPECT_THAT(e.what(), HasSubstr("no result database at " + path +
                                    ": is results.database right? stationd creates it"));
  }
  EXPECT_FALSE(fs::exists(dir_ + "/missing"));
}

TEST_F(ResultStoreTest, ReadOnlyAppendIsRefused) {
  { ResultStore store(db()); }
  ResultStore store(db(), ResultStore::Mode::kReadOnly);
  EXPECT_THROW(store.append(sample(1), ""), StoreError);
  EXPECT_EQ(store.count(), 0u);
}

TEST_F(ResultStoreTest, AnEmptyFileIsAnEmptyStoreAndTheWriterInitialisesIt) {
  const std::string path = db();
  std::ofstream(path).close();  // zero bytes: what a writer leaves before its first commit
  ResultStore reader(path, ResultStore::Mode::kReadOnly);
  EXPECT_EQ(reader.count(), 0u);
  EXPECT_TRUE(reader.query({}).empty());
  ResultStore writer(path);
  writer.append(sample(1), "");
  EXPECT_EQ(reader.count(), 1u);  // the reader notices the schema that appeared
  EXPECT_EQ(reader.last_measurement_id(), 1u);
}

TEST_F(ResultStoreTest, CreatesTheMissingDirectoriesWithMode0750) {
  const mode_t old_umask = umask(022);
  const std::string path = dir_ + "/state/stationd/results.db";
  {
    ResultStore store(path);
    store.append(sample(1), "");
  }
  umask(old_umask);
  EXPECT_TRUE(fs::exists(path));
  struct stat st {};
  ASSERT_EQ(stat((dir_ + "/state").c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0750u);
  ASSERT_EQ(stat((dir_ + "/state/stationd").c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0750u);
}

TEST_F(ResultStoreTest, ExplainsADirectoryInTheWay) {
  const std::string file = dir_ + "/plain_file";
  std::ofstream(file) << "x";
  try {
    ResultStore store(file + "/results.db");
    FAIL() << "opened below a plain file";
  } catch (const StoreError& e) {
    EXPECT_THAT(e.what(), HasSubstr(file + " exists and is not a directory"));
  }
  try {
    ResultStore store(dir_);
    FAIL() << "opened a directory";
  } catch (const StoreError& e) {
    EXPECT_THAT(e.what(), HasSubstr(dir_ + " is a directory"));
  }
}

TEST_F(ResultStoreTest, StoresSqlLookingPartIdsVerbatim) {
  const std::vector<std::string> parts = {
      "'; DROP TABLE results; --",
      "Robert'); DELETE FROM results WHERE ('1'='1",
      "quote\" comma, semicolon; %s %n",
      std::string("nul\0byte", 8),
      "\xff\xfe not UTF-8",
  };
  {
    ResultStore store(db());
    for (size_t i = 0; i < parts.size(); ++i) store.append(sample(i + 1, parts[i]), "");
  }
  ResultStore store(db(), ResultStore::Mode::kReadOnly);
  EXPECT_EQ(store.count(), parts.size());
  const auto all = store.query({});
  ASSERT_EQ(all.size(), parts.size());
  for (size_t i = 0; i < parts.size(); ++i) {
    EXPECT_EQ(all[i].result.part_id, parts[i]);
    HistoryQuery q;
    q.part_id = parts[i];
    const auto one = store.query(q);
    ASSERT_EQ(one.size(), 1u) << parts[i];
    EXPECT_EQ(one[0].result.measurement_id, i + 1);
  }
  RawDb raw(db());
  EXPECT_EQ(raw.value("SELECT part_id FROM results WHERE measurement_id = 1"), parts[0]);
}

TEST_F(ResultStoreTest, ResultsSurviveAWriterKilledRightAfterAppendReturns) {
  const std::string path = db();
  int pipe_fds[2];
  ASSERT_EQ(pipe(pipe_fds), 0);
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    // The child: no gtest here, only _exit, so that nothing of the parent runs twice.
    close(pipe_fds[0]);
    std::string message = "done";
    try {
      ResultStore store(path);
      for (int id = 1; id <= kKilledChildResults; ++id) store.append(sample(id), "");
    } catch (const std::exception& e) {
      message = std::string("error: ") + e.what();
    }
    // The store is left open on purpose: the kill comes with the connection still live.
    if (write(pipe_fds[1], message.data(), message.size()) < 0) _exit(3);
    pause();
    _exit(0);
  }
  close(pipe_fds[1]);
  char buffer[4096];
  const ssize_t n = read(pipe_fds[0], buffer, sizeof buffer);
  close(pipe_fds[0]);
  kill(pid, SIGKILL);
  int status = 0;
  ASSERT_EQ(waitpid(pid, &status, 0), pid);
  ASSERT_GT(n, 0);
  ASSERT_EQ(std::string(buffer, static_cast<size_t>(n)), "done");
  EXPECT_TRUE(WIFSIGNALED(status));

  ResultStore store(path);
  EXPECT_EQ(store.count(), static_cast<std::uint64_t>(kKilledChildResults));
  EXPECT_EQ(store.last_measurement_id(), static_cast<std::uint64_t>(kKilledChildResults));
  const auto got = store.query({});
  ASSERT_EQ(got.size(), static_cast<size_t>(kKilledChildResults));
  expect_same(sample(kKilledChildResults), got.back().result);
  store.append(sample(kKilledChildResults + 1), "");  // and the ids go on
}

TEST_F(ResultStoreTest, AFailedWriteThrowsStoresNothingAndLeavesTheStoreUsable) {
  // A file size limit in a child process stands in for a full disk: the write fails with EFBIG.
  const std::string path = db();
  int pipe_fds[2];
  ASSERT_EQ(pipe(pipe_fds), 0);
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    close(pipe_fds[0]);
    std::string message;
    try {
      ResultStore store(path);
      store.append(sample(1), "");
      signal(SIGXFSZ, SIG_IGN);  // a failed write(), not a killed process
      const rlimit limit{512 * 1024, 512 * 1024};
      setrlimit(RLIMIT_FSIZE, &limit);
      Result big = sample(2);
      big.reason = std::string(2 * 1024 * 1024, 'x');  // more than the limit lets through
      try {
        store.append(big, "");
        message = "stored past the size limit";
      } catch (const StoreError& e) {
        message = std::string("refused|") + e.what();
      }
      message += "|" + std::to_string(store.count());
      store.append(sample(3), "");  // small: fits under the limit
      message += "|" + std::to_string(store.last_measurement_id());
    } catch (const std::exception& e) {
      message = std::string("error: ") + e.what();
    }
    if (write(pipe_fds[1], message.data(), message.size()) < 0) _exit(3);
    _exit(0);
  }
  close(pipe_fds[1]);
  std::string message;
  char buffer[4096];
  for (ssize_t n; (n = read(pipe_fds[0], buffer, sizeof buffer)) > 0;) message.append(buffer, n);
  close(pipe_fds[0]);
  int status = 0;
  ASSERT_EQ(waitpid(pid, &status, 0), pid);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0);
  EXPECT_THAT(message, HasSubstr("refused|cannot store measurement 2 in " + path + ": "));
  EXPECT_THAT(message, ::testing::EndsWith("|1|3"));  // nothing of 2 stored; 3 went in
  RecordProperty("message", message);

  ResultStore store(path, ResultStore::Mode::kReadOnly);
  EXPECT_EQ(ids(store.query({})), (std::vector<std::uint64_t>{1, 3}));
}

TEST_F(ResultStoreTest, AHandEditedRowIsAnErrorNamingIt) {
  {
    ResultStore store(db());
    store.append(sample(1), "");
    store.append(sample(2), "");
  }
  {
    RawDb raw(db());
    raw.exec("UPDATE results SET decision = 'maybe' WHERE measurement_id = 2");
  }
  ResultStore store(db(), ResultStore::Mode::kReadOnly);
  try {
    store.query({});
    FAIL() << "a row with decision 'maybe' was read";
  } catch (const StoreError& e) {
    EXPECT_THAT(e.what(), HasSubstr(db() + ": result 2: decision 'maybe'"));
  }
  {
    RawDb raw(db());
    raw.exec("UPDATE results SET decision = 'pass', timings_json = '{' WHERE measurement_id = 2");
  }
  EXPECT_THROW(store.query({}), StoreError);
  HistoryQuery first;
  first.part_id = "P1";
  EXPECT_EQ(store.query(first).size(), 1u);  // the other rows stay readable
}

}  // namespace
}  // namespace station::daemon
