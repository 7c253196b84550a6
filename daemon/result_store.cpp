// The result store on SQLite: WAL, synchronous=FULL, one transaction per result, schema version 2
// (a file of schema 1 is migrated when stationd opens it, and read as it is by stationctl).
#include "daemon/result_store.h"

#include <fcntl.h>
#include <sqlite3.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <limits>
#include <system_error>

#include <nlohmann/json.hpp>

namespace station::daemon {

namespace {

// Schema 2 adds cameras_used (2: stereo; 1: one camera through the laser plane, degraded) and
// uncertainty_json (the uncertainty budget, its note and the coverage factor; see
// uncertainty_json() below).
constexpr int kSchemaVersion = 2;
constexpr int kBusyTimeoutMs = 5000;  // a reader's snapshot never makes the writer fail
// Bounds the -wal file that checkpoints leave behind; the data is in the main file by then.
constexpr long long kWalSizeLimitBytes = 4 * 1024 * 1024;

constexpr const char* kMoveAway = "move it away or set results.database to another file";
constexpr const char* kChanged =
    "; the file was changed by another program, move it away or set results.database to another "
    "file";

// The columns of schema 1, in the order the SELECTs below read them; schema 2 adds cameras_used
// and uncertainty_json.
constexpr const char* kColumnsOfSchema1 =
    "measurement_id, part_id, captured_at, captured_at_us, completed_at, diameter_mm, "
    "uncertainty_mm, major_axis_mm, model, n_points, n_profiles, rms_fit_mm, arc_deg, decision, "
    "reason, cycle_time_ms, nominal_mm, tolerance_mm, timings_json, calibration_created";

// The columns to read from a file of this schema: those it lacks read as their default.
std::string columns(int version) {
  return std::string(kColumnsOfSchema1) + (version >= 2
                                               ? ", cameras_used, uncertainty_json"
                                               : ", 2 AS cameras_used, '{}' AS uncertainty_json");
}

// From schema 1 to 2, in one transaction with the version.
constexpr const char* kMigrate1To2Sql =
    "ALTER TABLE results ADD COLUMN cameras_used INTEGER NOT NULL DEFAULT 2;"
    "ALTER TABLE results ADD COLUMN uncertainty_json TEXT NOT NULL DEFAULT '{}';"
    "PRAGMA user_version = 2;";

constexpr const char* kSchemaSql =
    "CREATE TABLE results ("
    " measurement_id INTEGER PRIMARY KEY,"
    " part_id TEXT NOT NULL,"
    " captured_at TEXT NOT NULL,"
    " captured_at_us INTEGER NOT NULL,"
    " completed_at TEXT NOT NULL,"
    " diameter_mm REAL,"
    " uncertainty_mm REAL,"
    " major_axis_mm REAL,"
    " model TEXT NOT NULL,"
    " n_points INTEGER NOT NULL,"
    " n_profiles INTEGER NOT NULL,"
    " rms_fit_mm REAL,"
    " arc_deg REAL,"
    " decision TEXT NOT NULL,"
    " reason TEXT NOT NULL,"
    " cycle_time_ms REAL,"
    " nominal_mm REAL,"
    " tolerance_mm REAL,"
    " timings_json TEXT NOT NULL,"
    " calibration_created TEXT NOT NULL,"
    " cameras_used INTEGER NOT NULL DEFAULT 2,"
    " uncertainty_json TEXT NOT NULL DEFAULT '{}');"
    "CREATE INDEX results_captured_at_us ON results (captured_at_us);"
    "CREATE INDEX results_part_id ON results (part_id);"
    "PRAGMA user_version = 2;";

// What the operator can do about a failed SQLite call, by its primary result code.
std::string hint(int code) {
  switch (code & 0xff) {
    case SQLITE_FULL:
      return "free space on its file system";
    case SQLITE_READONLY:
    case SQLITE_PERM:
    case SQLITE_CANTOPEN:
    case SQLITE_AUTH:
      return "check that the file and its directory are readable and writable by the user that "
             "runs stationd (and readable by whoever runs stationctl history)";
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
      return "another program has held a lock on it for over 5 s; stop it";
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
      return kMoveAway;
    case SQLITE_IOERR:
      return "check the disk and the kernel log (dmesg)";
    default:
      return "check the file and its file system";
  }
}

// SQLite's message, with the system's reason where there is one ("disk I/O error (No space
// left on device)").
std::string error_text(sqlite3* db) {
  std::string text = sqlite3_errmsg(db);
  const int system_errno = sqlite3_system_errno(db);
  if (system_errno != 0) text += std::string(" (") + std::strerror(system_errno) + ")";
  return text;
}

bool is_not_a_database(int code) {
  return (code & 0xff) == SQLITE_NOTADB || (code & 0xff) == SQLITE_CORRUPT;
}

// Finalizes on scope exit, so that every early throw leaves no statement behind.
class Statement {
 public:
  Statement(sqlite3* db, const std::string& sql, const std::string& path) {
    const int rc =
        sqlite3_prepare_v2(db, sql.c_str(), static_cast<int>(sql.size()), &stmt_, nullptr);
    if (rc != SQLITE_OK) {
      const std::string message = error_text(db);
      if (is_not_a_database(rc) || (rc & 0xff) == SQLITE_ERROR) {
        // A missing table or column: the file holds something else than a result schema.
        throw StoreError(path + " is not a result database: " + message + "; " + kMoveAway);
      }
      throw StoreError("cannot read " + path + ": " + message + "; " + hint(rc));
    }
  }
  ~Statement() { sqlite3_finalize(stmt_); }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;
  sqlite3_stmt* get() const { return stmt_; }

 private:
  sqlite3_stmt* stmt_ = nullptr;
};

int parameter(sqlite3_stmt* stmt, const char* name) {
  const int index = sqlite3_bind_parameter_index(stmt, name);
  if (index == 0) throw std::logic_error(std::string("result store: no SQL parameter ") + name);
  return index;
}

void bind_text(sqlite3_stmt* stmt, const char* name, const std::string& value) {
  // Explicit length: a part id from the PLC may hold any byte, NUL included.
  sqlite3_bind_text(stmt, parameter(stmt, name), value.data(), static_cast<int>(value.size()),
                    SQLITE_TRANSIENT);
}

void bind_real(sqlite3_stmt* stmt, const char* name, double value) {
  if (std::isnan(value)) {
    sqlite3_bind_null(stmt, parameter(stmt, name));
  } else {
    sqlite3_bind_double(stmt, parameter(stmt, name), value);
  }
}

void bind_int(sqlite3_stmt* stmt, const char* name, long long value) {
  sqlite3_bind_int64(stmt, parameter(stmt, name), value);
}

std::string column_text(sqlite3_stmt* stmt, int column) {
  const auto* text = reinterpret_cast<const char*>(sqlite3_column_text(stmt, column));
  if (text == nullptr) return {};
  return std::string(text, static_cast<size_t>(sqlite3_column_bytes(stmt, column)));
}

double column_real(sqlite3_stmt* stmt, int column) {
  if (sqlite3_column_type(stmt, column) == SQLITE_NULL) {
    return std::numeric_limits<double>::quiet_NaN();
  }
  return sqlite3_column_double(stmt, column);
}

std::chrono::microseconds floor_us(std::chrono::system_clock::time_point t) {
  return std::chrono::floor<std::chrono::microseconds>(t.time_since_epoch());
}

nlohmann::json number_or_null(double v) {
  return std::isnan(v) ? nlohmann::json(nullptr) : nlohmann::json(v);
}

// The uncertainty's budget in its order, its note and the coverage factor:
// {"budget": [["stripe noise", 0.0276], ["left camera", 0.0022], ...], "note": "",
//  "coverage_factor": 2}. The expanded uncertainty is coverage_factor x uncertainty_mm.
std::string uncertainty_json(const measure::Result& r) {
  nlohmann::json budget = nlohmann::json::array();
  for (const measure::UncertaintyComponent& c : r.uncertainty_budget) {
    budget.push_back({c.name, number_or_null(c.mm)});
  }
  const nlohmann::json j = {{"budget", budget},
                            {"note", r.uncertainty_note},
                            {"coverage_factor", number_or_null(r.coverage_factor)}};
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

std::string timings_json(const measure::StageTimings& t) {
  const nlohmann::json j = {{"stripe_left_ms", number_or_null(t.stripe_left_ms)},
                            {"stripe_right_ms", number_or_null(t.stripe_right_ms)},
                            {"stripes_ms", number_or_null(t.stripe_ms)},
                            {"pairing_ms", number_or_null(t.pairing_ms)},
                            {"triangulation_ms", number_or_null(t.triangulation_ms)},
                            {"fit_ms", number_or_null(t.fit_ms)},
                            {"total_ms", number_or_null(t.total_ms)}};
  return j.dump();
}

// Creates the missing directories of `dir` one by one with mode 0750 (the state directory of a
// service is not for everyone to read).
void make_directories(const std::filesystem::path& dir, const std::string& db_path) {
  if (dir.empty()) return;
  std::error_code ec;
  if (std::filesystem::is_directory(dir, ec)) return;
  if (std::filesystem::exists(dir, ec)) {
    throw StoreError("cannot create the result database " + db_path + ": " + dir.string() +
                     " exists and is not a directory; " + kMoveAway);
  }
  make_directories(dir.parent_path(), db_path);
  if (::mkdir(dir.c_str(), 0750) != 0 && errno != EEXIST) {
    throw StoreError("cannot create directory " + dir.string() + " for the result database " +
                     db_path + ": " + std::strerror(errno) +
                     "; create it (owned by the user that runs stationd, mode 0750) or set "
                     "results.database to another file");
  }
}

// The file's own first bytes, read past SQLite: in WAL mode a connection keeps its page cache
// while the WAL is unchanged, so a file that another program wrote over (or removed) would go
// unnoticed, and results would be reported stored that no reader, and no restarted stationd,
// can read. Throws StoreError naming the file and the way out.
void check_file_is_still_the_database(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    throw StoreError("the result database " + path + " is gone (" + std::strerror(errno) +
                     ": deleted or moved away while stationd runs), so results cannot be stored; "
                     "put it back, or restart stationd to make a new one");
  }
  static constexpr char kHeader[] = "SQLite format 3";  // with its NUL, the first 16 bytes
  char head[sizeof kHeader] = {};
  const ssize_t n = ::pread(fd, head, sizeof head, 0);
  ::close(fd);
  // A file still empty (no page written to it yet) has nothing to compare.
  if (n > 0 &&
      (n != static_cast<ssize_t>(sizeof head) || std::memcmp(head, kHeader, sizeof head) != 0)) {
    throw StoreError("the result database " + path +
                     " is not a result database any more: its first bytes are not SQLite's "
                     "header (another program wrote over it), so results cannot be stored; stop "
                     "stationd, move the file away (or restore it from a backup) and start it "
                     "again");
  }
}

}  // namespace

ResultStore::ResultStore(const std::string& path, Mode mode) : path_(path), mode_(mode) {
  if (path_.empty()) {
    throw StoreError("the result database path is empty; set results.database to a file");
  }
  try {
    open();
  } catch (...) {
    sqlite3_close(db_);
    db_ = nullptr;
    throw;
  }
}

ResultStore::~ResultStore() {
  // Closing the last connection checkpoints the WAL into the main file.
  sqlite3_close(db_);
}

void ResultStore::open() {
  namespace fs = std::filesystem;
  std::error_code ec;
  // Absolute, so that a relative name starting with "file:" is never taken for a URI.
  const fs::path file = fs::absolute(path_, ec);
  if (ec)
    throw StoreError("cannot resolve the result database path " + path_ + ": " + ec.message());
  if (fs::is_directory(file, ec)) {
    throw StoreError("the result database " + path_ +
                     " is a directory; set results.database to a file in it, e.g. " +
                     (file / "results.db").string());
  }

  int flags = SQLITE_OPEN_NOMUTEX;  // mutex_ serialises the use of the one connection
  if (mode_ == Mode::kReadOnly) {
    if (!fs::exists(file, ec)) {
      throw StoreError("no result database at " + path_ +
                       ": is results.database right? stationd creates it on its first "
                       "measurement");
    }
    flags |= SQLITE_OPEN_READONLY;
  } else {
    make_directories(file.parent_path(), path_);
    flags |= SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE;
  }

  const int rc = sqlite3_open_v2(file.c_str(), &db_, flags, nullptr);
  if (rc != SQLITE_OK) {
    const std::string message = db_ != nullptr ? error_text(db_) : sqlite3_errstr(rc);
    throw StoreError("cannot open the result database " + path_ + ": " + message + "; " + hint(rc));
  }
  sqlite3_extended_result_codes(db_, 1);
  sqlite3_busy_timeout(db_, kBusyTimeoutMs);

  // Look before switching the journal mode: a file of another program is left as it was.
  check_schema();
  if (mode_ == Mode::kReadOnly) return;

  {
    Statement wal(db_, "PRAGMA journal_mode = WAL", path_);
    const int step = sqlite3_step(wal.get());
    const std::string journal_mode = step == SQLITE_ROW ? column_text(wal.get(), 0) : "";
    if (step != SQLITE_ROW) {
      throw StoreError("cannot switch the result database " + path_ +
                       " to WAL mode: " + error_text(db_) + "; " + hint(step));
    }
    if (journal_mode != "wal") {
      throw StoreError("the result database " + path_ + " stays in journal mode '" + journal_mode +
                       "' instead of WAL; put results.database on a local file system");
    }
  }
  char* error = nullptr;
  const std::string pragmas = "PRAGMA synchronous = FULL; PRAGMA journal_size_limit = " +
                              std::to_string(kWalSizeLimitBytes) + ";";
  if (sqlite3_exec(db_, pragmas.c_str(), nullptr, nullptr, &error) != SQLITE_OK) {
    const std::string message = error != nullptr ? error : "unknown error";
    sqlite3_free(error);
    throw StoreError("cannot configure the result database " + path_ + ": " + message);
  }
  // Keep the -wal and -shm files when stationd stops: a reader without write access to the
  // directory (stationctl history run by an operator) can open a WAL database only if they exist.
  int persist = 1;
  sqlite3_file_control(db_, "main", SQLITE_FCNTL_PERSIST_WAL, &persist);

  if (empty_file_ || version_ < kSchemaVersion) update_schema();
}

void ResultStore::check_schema() const {
  int version = 0;
  long long tables = 0;
  {
    Statement stmt(db_,
                   "SELECT (SELECT user_version FROM pragma_user_version), (SELECT count(*) FROM "
                   "sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%')",
                   path_);
    const int rc = sqlite3_step(stmt.get());
    if (rc != SQLITE_ROW) {
      const std::string message = error_text(db_);
      if (is_not_a_database(rc)) {
        throw StoreError(path_ + " is not a result database: " + message + "; " + kMoveAway);
      }
      throw StoreError("cannot read the result database " + path_ + ": " + message + "; " +
                       hint(rc));
    }
    version = sqlite3_column_int(stmt.get(), 0);
    tables = sqlite3_column_int64(stmt.get(), 1);
  }
  empty_file_ = version == 0 && tables == 0;
  if (empty_file_) return;
  if (version == 0) {
    throw StoreError(path_ +
                     " is not a result database: it is an SQLite database of another program "
                     "(tables but no schema version); " +
                     kMoveAway);
  }
  if (version < 1 || version > kSchemaVersion) {
    throw StoreError(path_ + " is not a result database: its schema version is " +
                     std::to_string(version) + " and this stationd knows versions 1 to " +
                     std::to_string(kSchemaVersion) +
                     (version > kSchemaVersion ? " (it was written by a newer stationd); " : "; ") +
                     "install the stationd that wrote it, or " + kMoveAway);
  }
  // Preparing a statement that names every column proves the table has them.
  Statement named(db_, "SELECT " + columns(version) + " FROM results LIMIT 0", path_);
  version_ = version;
}

void ResultStore::update_schema() {
  char* error = nullptr;
  // IMMEDIATE: a second stationd starting on the same file waits, then finds it done.
  int rc = sqlite3_exec(db_, "BEGIN IMMEDIATE", nullptr, nullptr, &error);
  std::string what = "cannot create the tables of the result database " + path_ + ": ";
  if (rc == SQLITE_OK) {
    sqlite3_free(error);
    error = nullptr;
    try {
      check_schema();  // again, inside the transaction
    } catch (...) {
      sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
      throw;
    }
    const int from = empty_file_ ? 0 : version_;
    if (from == 0) {
      rc = sqlite3_exec(db_, kSchemaSql, nullptr, nullptr, &error);
    } else if (from == 1) {
      what = "cannot migrate the result database " + path_ + " from schema 1 to " +
             std::to_string(kSchemaVersion) + " (rolled back: it is still whole, of schema 1): ";
      rc = sqlite3_exec(db_, kMigrate1To2Sql, nullptr, nullptr, &error);
    }
    if (rc == SQLITE_OK) rc = sqlite3_exec(db_, "COMMIT", nullptr, nullptr, &error);
    if (rc == SQLITE_OK && from > 0 && from < kSchemaVersion) migrated_from_ = from;
  }
  if (rc != SQLITE_OK) {
    const std::string message = error_text(db_);
    sqlite3_free(error);
    if (sqlite3_get_autocommit(db_) == 0) sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
    throw StoreError(what + message + "; " + hint(rc));
  }
  empty_file_ = false;
  version_ = kSchemaVersion;
}

std::uint64_t ResultStore::last_measurement_id() const {
  std::lock_guard lock(mutex_);
  if (empty_file_) check_schema();
  if (empty_file_) return 0;
  Statement stmt(db_, "SELECT max(measurement_id) FROM results", path_);
  const int rc = sqlite3_step(stmt.get());
  if (rc != SQLITE_ROW) {
    throw StoreError("cannot read the result database " + path_ + ": " + error_text(db_) + "; " +
                     hint(rc));
  }
  const long long id = sqlite3_column_int64(stmt.get(), 0);  // NULL (empty) reads as 0
  return id > 0 ? static_cast<std::uint64_t>(id) : 0;
}

void ResultStore::append(const measure::Result& r, const std::string& calibration_created) {
  std::lock_guard lock(mutex_);
  const std::string what =
      "cannot store measurement " + std::to_string(r.measurement_id) + " in " + path_ + ": ";
  if (mode_ == Mode::kReadOnly) {
    throw StoreError(what + "the store was opened read-only (stationctl's view of it)");
  }
  if (r.measurement_id > static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max())) {
    throw StoreError(what + "the id is above the largest id SQLite can hold (2^63 - 1)");
  }

  check_file_is_still_the_database(path_);

  char* error = nullptr;
  int rc = sqlite3_exec(db_, "BEGIN IMMEDIATE", nullptr, nullptr, &error);
  if (rc != SQLITE_OK) {
    const std::string message = error_text(db_);
    sqlite3_free(error);
    throw StoreError(what + message + "; " + hint(rc));
  }
  try {
    // The check sits in the transaction, so that even a second writer cannot slip in between.
    long long last = 0;
    {
      Statement max(db_, "SELECT max(measurement_id) FROM results", path_);
      rc = sqlite3_step(max.get());
      if (rc != SQLITE_ROW) throw StoreError(what + error_text(db_) + "; " + hint(rc));
      last = sqlite3_column_int64(max.get(), 0);
    }
    if (static_cast<long long>(r.measurement_id) <= last) {
      throw StoreError(what + "the store already holds ids up to " + std::to_string(last) +
                       " and ids are never reused; continue the id counter from "
                       "last_measurement_id()");
    }

    Statement insert(db_,
                     "INSERT INTO results (" + columns(kSchemaVersion) +
                         ") VALUES (:measurement_id, :part_id, :captured_at, :captured_at_us, "
                         ":completed_at, :diameter_mm, :uncertainty_mm, :major_axis_mm, :model, "
                         ":n_points, :n_profiles, :rms_fit_mm, :arc_deg, :decision, :reason, "
                         ":cycle_time_ms, :nominal_mm, :tolerance_mm, :timings_json, "
                         ":calibration_created, :cameras_used, :uncertainty_json)",
                     path_);
    sqlite3_stmt* s = insert.get();
    bind_int(s, ":measurement_id", static_cast<long long>(r.measurement_id));
    bind_text(s, ":part_id", r.part_id);
    bind_text(s, ":captured_at", measure::format_timestamp(r.captured_at));
    bind_int(s, ":captured_at_us", floor_us(r.captured_at).count());
    bind_text(s, ":completed_at", measure::format_timestamp(r.completed_at));
    bind_real(s, ":diameter_mm", r.diameter_mm);
    bind_real(s, ":uncertainty_mm", r.uncertainty_mm);
    bind_real(s, ":major_axis_mm", r.major_axis_mm);
    bind_text(s, ":model", r.model);
    bind_int(s, ":n_points", r.n_points);
    bind_int(s, ":n_profiles", r.n_profiles);
    bind_real(s, ":rms_fit_mm", r.rms_fit_mm);
    bind_real(s, ":arc_deg", r.arc_deg);
    bind_text(s, ":decision", std::string(measure::to_string(r.decision)));
    bind_text(s, ":reason", r.reason);
    bind_real(s, ":cycle_time_ms", r.cycle_time_ms);
    bind_real(s, ":nominal_mm", r.nominal_mm);
    bind_real(s, ":tolerance_mm", r.tolerance_mm);
    bind_text(s, ":timings_json", timings_json(r.timings));
    bind_text(s, ":calibration_created", calibration_created);
    bind_int(s, ":cameras_used", r.cameras_used);
    bind_text(s, ":uncertainty_json", uncertainty_json(r));
    rc = sqlite3_step(s);
    if (rc != SQLITE_DONE) throw StoreError(what + error_text(db_) + "; " + hint(rc));

    rc = sqlite3_exec(db_, "COMMIT", nullptr, nullptr, &error);
    if (rc != SQLITE_OK) {
      const std::string message = error_text(db_);
      sqlite3_free(error);
      throw StoreError(what + message + "; " + hint(rc));
    }
  } catch (...) {
    if (sqlite3_get_autocommit(db_) == 0) sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
    throw;
  }
}

namespace {

// Appends the WHERE clause of `q`'s filters; binding happens in bind_filters.
std::string where_clause(const HistoryQuery& q) {
  std::string sql = " WHERE 1";
  if (q.since) sql += " AND captured_at_us >= :since_us";
  if (q.part_id) sql += " AND part_id = :part_id";
  return sql;
}

void bind_filters(sqlite3_stmt* stmt, const HistoryQuery& q) {
  if (q.since) {
    // Stored times are whole microseconds: captured_at >= since holds from the next one on.
    bind_int(stmt, ":since_us",
             std::chrono::ceil<std::chrono::microseconds>(q.since->time_since_epoch()).count());
  }
  if (q.part_id) bind_text(stmt, ":part_id", *q.part_id);
}

StoredResult read_row(sqlite3_stmt* s, const std::string& path) {
  StoredResult stored;
  measure::Result& r = stored.result;
  const long long id = sqlite3_column_int64(s, 0);
  const std::string row = path + ": result " + std::to_string(id) + ": ";
  r.measurement_id = id > 0 ? static_cast<std::uint64_t>(id) : 0;
  r.part_id = column_text(s, 1);
  // A time point counts nanoseconds in 64 bits: about 292 years either side of 1970.
  const long long captured_us = sqlite3_column_int64(s, 3);
  constexpr long long kMaxUs = std::numeric_limits<long long>::max() / 1000;
  if (captured_us > kMaxUs || captured_us < -kMaxUs) {
    throw StoreError(row + "captured_at_us " + std::to_string(captured_us) + " is out of range" +
                     kChanged);
  }
  r.captured_at = std::chrono::system_clock::time_point(std::chrono::microseconds(captured_us));
  try {
    r.completed_at = measure::parse_timestamp(column_text(s, 4));
  } catch (const std::exception& e) {
    throw StoreError(row + "completed_at: " + e.what() + kChanged);
  }
  r.diameter_mm = column_real(s, 5);
  r.uncertainty_mm = column_real(s, 6);
  r.major_axis_mm = column_real(s, 7);
  r.model = column_text(s, 8);
  auto integer = [&](int column, const char* name) {
    const long long v = sqlite3_column_int64(s, column);
    if (v < 0 || v > std::numeric_limits<int>::max()) {
      throw StoreError(row + name + " " + std::to_string(v) + " is not a count" + kChanged);
    }
    return static_cast<int>(v);
  };
  r.n_points = integer(9, "n_points");
  r.n_profiles = integer(10, "n_profiles");
  r.rms_fit_mm = column_real(s, 11);
  r.arc_deg = column_real(s, 12);
  const std::string decision = column_text(s, 13);
  const auto parsed = measure::parse_decision(decision);
  if (!parsed) {
    throw StoreError(row + "decision '" + decision +
                     "' is not pass, fail-low, fail-high or invalid" + kChanged);
  }
  r.decision = *parsed;
  r.reason = column_text(s, 14);
  r.cycle_time_ms = column_real(s, 15);
  r.nominal_mm = column_real(s, 16);
  r.tolerance_mm = column_real(s, 17);

  const nlohmann::json t = nlohmann::json::parse(column_text(s, 18), nullptr, false);
  if (!t.is_object()) {
    throw StoreError(row + "timings_json is not a JSON object" + kChanged);
  }
  auto timing = [&](const char* key) {
    const auto it = t.find(key);
    if (it == t.end()) return 0.0;
    if (it->is_null()) return std::numeric_limits<double>::quiet_NaN();
    if (!it->is_number()) {
      throw StoreError(row + "timings_json '" + key + "' is not a number" + kChanged);
    }
    return it->get<double>();
  };
  r.timings.stripe_left_ms = timing("stripe_left_ms");
  r.timings.stripe_right_ms = timing("stripe_right_ms");
  r.timings.stripe_ms = timing("stripes_ms");
  r.timings.pairing_ms = timing("pairing_ms");
  r.timings.triangulation_ms = timing("triangulation_ms");
  r.timings.fit_ms = timing("fit_ms");
  r.timings.total_ms = timing("total_ms");
  stored.calibration_created = column_text(s, 19);
  const long long cameras = sqlite3_column_int64(s, 20);
  if (cameras != 1 && cameras != 2) {
    throw StoreError(row + "cameras_used " + std::to_string(cameras) + " is not 1 or 2" + kChanged);
  }
  r.cameras_used = static_cast<int>(cameras);

  // Schema 1's rows read '{}': no budget, the coverage factor's default.
  const nlohmann::json u = nlohmann::json::parse(column_text(s, 21), nullptr, false);
  if (!u.is_object()) throw StoreError(row + "uncertainty_json is not a JSON object" + kChanged);
  auto number = [&](const nlohmann::json& v, const std::string& what) {
    if (v.is_null()) return std::numeric_limits<double>::quiet_NaN();
    if (!v.is_number())
      throw StoreError(row + "uncertainty_json " + what + " is not a number" + kChanged);
    return v.get<double>();
  };
  r.uncertainty_budget.clear();
  if (const auto b = u.find("budget"); b != u.end()) {
    if (!b->is_array())
      throw StoreError(row + "uncertainty_json budget is not an array" + kChanged);
    for (const nlohmann::json& c : *b) {
      if (!c.is_array() || c.size() != 2 || !c[0].is_string()) {
        throw StoreError(row + "uncertainty_json budget holds an item that is not [name, mm]" +
                         kChanged);
      }
      r.uncertainty_budget.push_back(
          {c[0].get<std::string>(), number(c[1], c[0].get<std::string>())});
    }
  }
  if (const auto n = u.find("note"); n != u.end()) {
    if (!n->is_string()) throw StoreError(row + "uncertainty_json note is not a string" + kChanged);
    r.uncertainty_note = n->get<std::string>();
  }
  if (const auto k = u.find("coverage_factor"); k != u.end()) {
    r.coverage_factor = number(*k, "coverage_factor");
  }
  r.expanded_uncertainty_mm = r.coverage_factor * r.uncertainty_mm;
  return stored;
}

}  // namespace

void ResultStore::for_each(const HistoryQuery& q,
                           const std::function<void(const StoredResult&)>& visit) const {
  if (q.limit < 1) {
    throw StoreError("a history query needs a limit of at least 1 (got " + std::to_string(q.limit) +
                     ")");
  }
  std::lock_guard lock(mutex_);
  // Again each time: stationd may have created the tables or migrated them since.
  if (empty_file_ || version_ < kSchemaVersion) check_schema();
  if (empty_file_) return;
  // The newest `limit` by id, then turned round: ids follow the station's order even when the
  // wall clock was set back.
  Statement stmt(db_,
                 "SELECT * FROM (SELECT " + columns(version_) + " FROM results" + where_clause(q) +
                     " ORDER BY measurement_id DESC LIMIT :limit) ORDER BY measurement_id",
                 path_);
  bind_filters(stmt.get(), q);
  bind_int(stmt.get(), ":limit", q.limit);
  // One statement is one read transaction: every row is whole, none is half-written.
  for (;;) {
    const int rc = sqlite3_step(stmt.get());
    if (rc == SQLITE_DONE) break;
    if (rc != SQLITE_ROW) {
      throw StoreError("cannot read the result database " + path_ + ": " + error_text(db_) + "; " +
                       hint(rc));
    }
    visit(read_row(stmt.get(), path_));
  }
}

std::vector<StoredResult> ResultStore::query(const HistoryQuery& q) const {
  std::vector<StoredResult> results;
  for_each(q, [&](const StoredResult& r) { results.push_back(r); });
  return results;
}

std::uint64_t ResultStore::count_matching(const HistoryQuery& q) const {
  std::lock_guard lock(mutex_);
  if (empty_file_) check_schema();
  if (empty_file_) return 0;
  Statement stmt(db_, "SELECT count(*) FROM results" + where_clause(q), path_);
  bind_filters(stmt.get(), q);
  const int rc = sqlite3_step(stmt.get());
  if (rc != SQLITE_ROW) {
    throw StoreError("cannot read the result database " + path_ + ": " + error_text(db_) + "; " +
                     hint(rc));
  }
  return static_cast<std::uint64_t>(sqlite3_column_int64(stmt.get(), 0));
}

std::uint64_t ResultStore::count() const { return count_matching(HistoryQuery{}); }

}  // namespace station::daemon
