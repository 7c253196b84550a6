// The result store: every measurement result committed durably to SQLite (WAL) before the PLC
// is told that it is valid, and read back by `stationctl history`.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/error.h"
#include "measure/result.h"

struct sqlite3;

namespace station::daemon {

// A store that cannot be opened, a refused id, or a failed write (disk full, I/O error). The
// message names the database file, what went wrong and what to do.
class StoreError : public Error {
 public:
  explicit StoreError(const std::string& message) : Error(ErrorCode::kStore, message) {}
};

struct StoredResult {
  // Every field round-trips; NaN stays NaN and times keep their microseconds (the resolution of
  // measure::format_timestamp), finer parts of a time point are dropped.
  measure::Result result;
  std::string calibration_created;  // the calibration file's creation time (ISO 8601) or ""
};

struct HistoryQuery {
  std::optional<std::chrono::system_clock::time_point> since;  // captured_at >= since
  std::optional<std::string> part_id;                          // exact match
  // The newest `limit` matches (highest measurement ids), returned oldest first; at least 1.
  int limit = 100;
};

class ResultStore {
 public:
  // kReadWrite creates the file (and its directory, mode 0750) and the schema if missing; that
  // is stationd. kReadOnly never creates or changes anything; that is stationctl history, which
  // reads while stationd writes.
  enum class Mode { kReadWrite, kReadOnly };

  // Throws StoreError for a missing file (kReadOnly), a file that is not a result database, a
  // database of a newer schema, or a directory that cannot be created or written.
  explicit ResultStore(const std::string& path, Mode mode = Mode::kReadWrite);
  ~ResultStore();
  ResultStore(const ResultStore&) = delete;
  ResultStore& operator=(const ResultStore&) = delete;

  const std::string& path() const { return path_; }
  Mode mode() const { return mode_; }

  // The highest stored measurement id; 0 for an empty store. Read from the file, so it also
  // sees what another process appended.
  std::uint64_t last_measurement_id() const;

  // Commits the result durably (one transaction, synchronous=FULL): when this returns, a crash or
  // a power cut does not lose it. Throws StoreError for an id that is not above
  // last_measurement_id() (ids are never reused), for a read-only store and for any SQLite
  // failure (disk full...); nothing is stored then.
  void append(const measure::Result& result, const std::string& calibration_created);

  std::vector<StoredResult> query(const HistoryQuery& query) const;
  // The same rows, handed one at a time to `visit` so that a long history is never all in
  // memory. `visit` must not call this store (the store is locked meanwhile).
  void for_each(const HistoryQuery& query,
                const std::function<void(const StoredResult&)>& visit) const;

  std::uint64_t count() const;
  // The schema version the file had when this store migrated it to the current one (stationd
  // logs it), or 0 if it did not.
  int migrated_from() const { return migrated_from_; }

  // How many results match `query`'s since and part_id, whatever its limit.
  std::uint64_t count_matching(const HistoryQuery& query) const;

 private:
  void open();
  // Creates the tables in an empty file, or migrates schema 1 to the current one, in one
  // transaction (kReadWrite only).
  void update_schema();
  // Sets empty_file_ for a file without tables yet and version_; throws for a file that is not a
  // result database of schema 1 or later up to this one.
  void check_schema() const;

  std::string path_;
  Mode mode_;
  sqlite3* db_ = nullptr;
  mutable bool empty_file_ = false;  // a read-only view of a file stationd has not initialised yet
  mutable int version_ = 0;  // the file's schema version (read-only views may see an older one)
  int migrated_from_ = 0;
  // One connection, used by the writer thread and by readers in the same process.
  mutable std::mutex mutex_;
};

}  // namespace station::daemon
