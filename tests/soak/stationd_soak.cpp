// stationd-soak: stationd on the sim backend through many PLC handshake cycles, with a second
// Modbus client polling the status block and a third client reading the control socket, checking
// that the daemon neither leaks (memory, file descriptors, threads) nor loses or repeats a result.
// docs/soak.md says what it checks, why and how to run it.
#include <sys/types.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "daemon/control_socket.h"
#include "tests/daemon/stationd_harness.h"

namespace station::soak {
namespace {

using namespace daemon::harness;

// ---- what the run is asked to do, and its limits ------------------------------------------

struct Options {
  int cycles = 100000;
  int warmup = -1;  // -1: 5% of the cycles, at least 1000, at most half of them
  int sample_every = 100;
  double max_rss_growth_kib = 1024;  // 1 MiB over the run after the warm-up
  double max_heartbeat_gap_s = 2.0;  // the heartbeat counts once a second (docs/register-map.md)
  int progress_every = 10000;
  bool json = false;
  std::vector<std::string> sets;
  std::string keep_dir;
};

// stationd's config for the soak. The cycle count matters here, not precision: one profile per
// trigger, and frames that are exposed from views rendered once without per-frame noise, so
// that a cycle costs the daemon's work (capture, stripes, fit, store, PLC) and not the
// simulator's noise generator (sim/sensor.cpp, expose_radiance: a Poisson draw per dark pixel).
// A pool of one speckle view lets the sim camera precompute ambient + laser once
// (docs/simulator.md, "A moving part"). --set items come after these and override them.
const std::vector<std::string> kSoakSets = {"measure.profiles=1", "sim.noise_scale=0",
                                            "sim.speckle_pool=1"};
constexpr std::uint32_t kFirstPart = 1000000;

// ---- the stationd process as /proc shows it ---------------------------------------------

struct ProcSample {
  int cycle = 0;
  long rss_kib = -1;
  int fds = -1;
  int threads = -1;
};

int count_entries(const std::string& dir) {
  std::error_code ec;
  int n = 0;
  for (std::filesystem::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    ++n;
  }
  return ec ? -1 : n;
}

ProcSample sample_process(pid_t pid, int cycle) {
  const std::string base = "/proc/" + std::to_string(pid);
  ProcSample s;
  s.cycle = cycle;
  std::ifstream status(base + "/status");
  for (std::string line; std::getline(status, line);) {
    if (line.rfind("VmRSS:", 0) == 0) s.rss_kib = std::stol(line.substr(6));  // "NNN kB"
  }
  s.fds = count_entries(base + "/fd");
  s.threads = count_entries(base + "/task");
  return s;
}

// ---- the figures of a run -----------------------------------------------------------------

// What a PLC read when result valid came on, one per cycle.
struct CycleResult {
  std::uint32_t measurement_id = 0;
  std::uint32_t part_id = 0;
  std::int32_t diameter_um = 0;
  std::int32_t uncertainty_um = 0;
  std::uint16_t decision = 0;
  std::uint16_t points = 0;
  std::uint16_t cycle_time_100us = 0;  // register 115: stationd's trigger to result
};

struct PollerFigures {
  long reads = 0;
  long errors = 0;
  long heartbeat_changes = 0;
  double max_heartbeat_gap_s = 0;
  long id_went_back = 0;  // the measurement id seen lower than before
  std::string first_error;
};

struct ControlFigures {
  long requests = 0;
  long errors = 0;
  long faults_seen = 0;
  std::string first_error;
};

struct Figures {
  int cycles_done = 0;
  int warmup = 0;
  double seconds = 0;
  std::vector<ProcSample> samples;
  std::uint32_t id_before = 0, id_first = 0, id_last = 0;
  double mean_station_cycle_ms = 0, max_station_cycle_ms = 0;  // register 115 over the run
  long id_gaps = 0, id_repeats = 0, part_mismatches = 0, invalid_results = 0;
  PollerFigures poller;
  ControlFigures control;
  long store_rows = 0, store_missing = 0, store_mismatched = 0, store_extra = 0,
       store_out_of_order = 0;
  json final_status;
  std::vector<std::string> failures;  // every broken limit, one sentence each
};

const char* decision_name(std::uint16_t d) {
  switch (d) {
    case 1:
      return "pass";
    case 2:
      return "fail-low";
    case 3:
      return "fail-high";
    case 4:
      return "invalid";
    default:
      return "none";
  }
}

// ---- the second client: the status block polled, the heartbeat timed ---------------------

void poll_status(int port, const std::atomic<bool>& stop, std::atomic<bool>& ready,
                 PollerFigures& f) {
  std::optional<ModbusTcp> modbus;
  try {
    modbus.emplace(port);
  } catch (const std::exception& e) {
    f.errors++;
    f.first_error = e.what();
    ready = true;
    return;
  }
  std::optional<std::uint16_t> heartbeat;
  Clock::time_point last_change{};
  std::uint32_t last_id = 0;
  ready = true;
  while (!stop) {
    const auto v = modbus->read_holding(reg::kStatus, reg::kStatusCount);
    const auto now = Clock::now();
    if (!v) {
      if (f.errors++ == 0) f.first_error = "reading holding registers 100-117: " + modbus->error();
    } else {
      ++f.reads;
      StatusBlock b;
      std::copy(v->begin(), v->end(), b.raw.begin());
      if (!heartbeat) {
        last_change = now;  // the first gap is measured from the first read: at most longer
      } else if (b.heartbeat() != *heartbeat) {
        ++f.heartbeat_changes;
        f.max_heartbeat_gap_s = std::max(f.max_heartbeat_gap_s,
                                         std::chrono::duration<double>(now - last_change).count());
        last_change = now;
      }
      heartbeat = b.heartbeat();
      if (b.measurement_id() < last_id) ++f.id_went_back;
      last_id = std::max(last_id, b.measurement_id());
    }
    std::this_thread::sleep_for(10ms);
  }
  // A heartbeat that stopped at the end is a stall too.
  f.max_heartbeat_gap_s = std::max(
      f.max_heartbeat_gap_s, std::chrono::duration<double>(Clock::now() - last_change).count());
}

// ---- the third client: stationd's status over the control socket -------------------------

void read_control(const std::string& socket, const std::atomic<bool>& stop,
                  std::atomic<bool>& ready, ControlFigures& f) {
  // One connection kept open, a status request at a time (daemon/control_socket.h).
  std::optional<daemon::ControlClient> c;
  try {
    c.emplace(socket);
  } catch (const std::exception& e) {
    f.errors++;
    f.first_error = e.what();
    ready = true;
    return;
  }
  ready = true;
  while (!stop) {
    try {
      const json st = c->request({{"command", "status"}}, kStepTimeout);
      ++f.requests;
      if (st.value("state", "") == "fault") ++f.faults_seen;
      if (!st.contains("plc")) throw std::runtime_error("status reply without plc: " + st.dump());
    } catch (const std::exception& e) {
      if (f.errors++ == 0) f.first_error = e.what();
      // One connection for the run: a lost one is counted and opened again (its fd and thread
      // in stationd are then a new pair, which the fd and thread counts must not show).
      try {
        c.emplace(socket);
      } catch (const std::exception&) {
        std::this_thread::sleep_for(1s);
      }
    }
    std::this_thread::sleep_for(100ms);
  }
}

// ---- the store, read back with stationctl history -----------------------------------------

void check_store(const Stationd& s, const std::vector<CycleResult>& results, Figures& f) {
  const int limit = std::max<int>(static_cast<int>(results.size()) + 100, 100);
  const CommandResult r =
      run_command(shell_quote(stationctl_binary()) + " history --json --limit " +
                      std::to_string(limit) + " --database " + shell_quote(s.database()),
                  std::chrono::seconds(600));
  json history;
  try {
    if (r.status == 0) history = json::parse(r.out);
  } catch (const std::exception& e) {
    f.failures.push_back(std::string("stationctl history --json printed no JSON array: ") +
                         e.what());
    return;
  }
  if (!history.is_array()) {
    f.failures.push_back("stationctl history failed: " + describe(r));
    return;
  }
  f.store_rows = static_cast<long>(history.size());
  // Ascending ids (the command prints oldest first): position by id from the first one.
  std::uint64_t previous = 0;
  for (const json& h : history) {
    const std::uint64_t id = h.at("measurement_id").get<std::uint64_t>();
    if (id <= previous) ++f.store_out_of_order;
    previous = id;
  }
  std::size_t at = 0;  // both sequences ascend: walk them together
  for (const CycleResult& c : results) {
    while (at < history.size() &&
           history[at].at("measurement_id").get<std::uint64_t>() < c.measurement_id) {
      ++f.store_extra;
      ++at;
    }
    if (at == history.size() ||
        history[at].at("measurement_id").get<std::uint64_t>() != c.measurement_id) {
      if (f.store_missing++ == 0) {
        f.failures.push_back("measurement " + std::to_string(c.measurement_id) +
                             " read by the PLC is not in the store " + s.database());
      }
      continue;
    }
    const json& h = history[at++];
    // The registers hold whole micrometres (halves away from zero), the store the double, as
    // tests/daemon/test_stationd.cpp compares them; points saturate at 65535 in register 114.
    const auto near_um = [](const json& mm, std::int32_t reg_um) {
      if (!mm.is_number()) return reg_um == kInvalidInt32;
      return std::abs(mm.get<double>() * 1000.0 - reg_um) <= 0.5001;
    };
    const bool same = h.at("part_id") == std::to_string(c.part_id) &&
                      h.at("decision") == decision_name(c.decision) &&
                      near_um(h.at("diameter_mm"), c.diameter_um) &&
                      near_um(h.at("uncertainty_mm"), c.uncertainty_um) &&
                      std::min<long>(h.at("n_points").get<long>(), 65535) == c.points;
    if (!same && f.store_mismatched++ == 0) {
      f.failures.push_back("measurement " + std::to_string(c.measurement_id) +
                           " differs between the PLC (part " + std::to_string(c.part_id) + ", " +
                           std::to_string(c.diameter_um) + " um, " + decision_name(c.decision) +
                           ") and the store: " + h.dump());
    }
  }
  f.store_extra += static_cast<long>(history.size() - at);
}

// ---- the run ------------------------------------------------------------------------------

int warmup_cycles(const Options& o) {
  if (o.warmup >= 0) return std::min(o.warmup, o.cycles);
  return std::min(std::max(1000, o.cycles / 20), o.cycles / 2);
}

// The soak itself; throws on what stops it from running at all (stationd does not start).
Figures run(const Options& o, const TempDir& dir) {
  Figures f;
  f.warmup = warmup_cycles(o);
  std::vector<std::string> sets = kSoakSets;
  sets.insert(sets.end(), o.sets.begin(), o.sets.end());
  Stationd s(dir, sets);
  if (auto up = s.start_and_wait(); !up) throw std::runtime_error(up.message());
  if (auto cal = s.calibrate(); !cal) throw std::runtime_error(cal.message());
  std::ifstream comm("/proc/" + std::to_string(s.pid()) + "/comm");
  std::string name;
  std::getline(comm, name);
  if (name != "stationd") {
    throw std::runtime_error("process " + std::to_string(s.pid()) + " is \"" + name +
                             "\", not stationd: the harness's child did not exec it");
  }

  std::atomic<bool> stop{false}, poller_ready{false}, control_ready{false};
  std::thread poller(poll_status, s.port(), std::cref(stop), std::ref(poller_ready),
                     std::ref(f.poller));
  std::thread control(read_control, s.socket(), std::cref(stop), std::ref(control_ready),
                      std::ref(f.control));
  wait_until([&] { return poller_ready && control_ready; }, kStepTimeout);

  std::vector<CycleResult> results;
  results.reserve(static_cast<std::size_t>(o.cycles));
  const auto t0 = Clock::now();
  try {
    Plc plc(s.port());
    std::uint32_t previous = plc.modbus().block().measurement_id();
    f.id_before = previous;
    f.samples.push_back(sample_process(s.pid(), 0));
    for (int i = 1; i <= o.cycles; ++i) {
      const std::uint32_t part = kFirstPart + static_cast<std::uint32_t>(i - 1);
      const StatusBlock b = plc.cycle(part);
      CycleResult c{b.measurement_id(), b.part_id(), b.diameter_um(), b.uncertainty_um(),
                    b.decision(),       b.points(),  b.raw[15]};
      if (c.measurement_id <= previous) {
        if (f.id_repeats++ == 0) {
          f.failures.push_back("cycle " + std::to_string(i) + ": measurement id " +
                               std::to_string(c.measurement_id) + " after " +
                               std::to_string(previous) + " (repeated or back)");
        }
      } else if (c.measurement_id != previous + 1) {
        f.id_gaps += c.measurement_id - previous - 1;
        if (f.id_gaps == c.measurement_id - previous - 1) {
          f.failures.push_back("cycle " + std::to_string(i) + ": measurement id " +
                               std::to_string(c.measurement_id) + " after " +
                               std::to_string(previous) + " (ids lost)");
        }
      }
      previous = std::max(previous, c.measurement_id);
      if (c.part_id != part && f.part_mismatches++ == 0) {
        f.failures.push_back("cycle " + std::to_string(i) + ": part id " +
                             std::to_string(c.part_id) + " echoed for part " +
                             std::to_string(part));
      }
      if (c.decision == 4) ++f.invalid_results;
      results.push_back(c);
      f.cycles_done = i;
      if (i == f.warmup || i % o.sample_every == 0 || i == o.cycles) {
        f.samples.push_back(sample_process(s.pid(), i));
      }
      if (o.progress_every > 0 && i % o.progress_every == 0) {
        const ProcSample& p = f.samples.back();
        std::fprintf(stderr,
                     "[soak] %d cycles, %.0f s, %.1f cycles/s, rss %ld KiB, %d fds, %d "
                     "threads\n",
                     i, seconds_since(t0), i / seconds_since(t0), p.rss_kib, p.fds, p.threads);
      }
    }
  } catch (const std::exception& e) {
    f.failures.push_back("cycle " + std::to_string(f.cycles_done + 1) +
                         " did not complete: " + e.what());
  }
  f.seconds = seconds_since(t0);
  stop = true;
  if (!results.empty()) {
    f.id_first = results.front().measurement_id;
    f.id_last = results.back().measurement_id;
    double sum = 0;
    for (const CycleResult& c : results) {
      sum += c.cycle_time_100us / 10.0;
      f.max_station_cycle_ms = std::max(f.max_station_cycle_ms, c.cycle_time_100us / 10.0);
    }
    f.mean_station_cycle_ms = sum / static_cast<double>(results.size());
  }
  poller.join();
  control.join();

  try {
    f.final_status = s.status();
  } catch (const std::exception& e) {
    f.failures.push_back(std::string("no final status over the control socket: ") + e.what());
  }
  check_store(s, results, f);
  if (!f.failures.empty()) {
    std::fprintf(stderr, "[soak] stationd's log (%s), its last lines:\n", s.log_path().c_str());
    const std::string log = s.log();
    std::fputs(log.substr(log.size() > 4000 ? log.size() - 4000 : 0).c_str(), stderr);
  }
  return f;
}

// The limits checked against the figures; each broken one becomes a sentence in f.failures.
json evaluate(const Options& o, Figures& f) {
  json j;
  const int n = f.cycles_done;
  j["cycles"] = n;
  j["cycles_asked"] = o.cycles;
  j["seconds"] = f.seconds;
  j["cycles_per_s"] = f.seconds > 0 ? n / f.seconds : 0.0;
  j["warmup_cycles"] = f.warmup;
  j["mean_cycle_ms"] = n > 0 ? 1000.0 * f.seconds / n : 0.0;
  j["stationd_cycle_ms"] = {{"mean", f.mean_station_cycle_ms}, {"max", f.max_station_cycle_ms}};
  if (n < o.cycles) {
    f.failures.push_back("only " + std::to_string(n) + " of " + std::to_string(o.cycles) +
                         " cycles completed");
  }

  // Memory, fds and threads from the warm-up's end on.
  std::vector<ProcSample> after;
  for (const ProcSample& p : f.samples) {
    if (p.cycle >= f.warmup) after.push_back(p);
  }
  if (after.empty() || std::any_of(after.begin(), after.end(), [](const ProcSample& p) {
        return p.rss_kib < 0 || p.fds < 0 || p.threads < 0;
      })) {
    f.failures.push_back("stationd's /proc entries could not be read after the warm-up");
  } else {
    const auto by = [&](auto field) {
      const auto [lo, hi] = std::minmax_element(
          after.begin(), after.end(),
          [&](const ProcSample& a, const ProcSample& b) { return field(a) < field(b); });
      return std::pair{field(*lo), field(*hi)};
    };
    const auto [rss_min, rss_max] = by([](const ProcSample& p) { return p.rss_kib; });
    const long rss_warm = after.front().rss_kib;
    const long growth = rss_max - rss_warm;
    j["rss_kib"] = {{"start", f.samples.front().rss_kib}, {"at_warmup_end", rss_warm},
                    {"min_after_warmup", rss_min},        {"max_after_warmup", rss_max},
                    {"end", after.back().rss_kib},        {"growth", growth},
                    {"limit", o.max_rss_growth_kib}};
    if (growth > o.max_rss_growth_kib) {
      f.failures.push_back("resident memory grew by " + std::to_string(growth) +
                           " KiB after the warm-up (limit " +
                           std::to_string(static_cast<long>(o.max_rss_growth_kib)) + " KiB)");
    }
    const auto [fd_min, fd_max] = by([](const ProcSample& p) { return p.fds; });
    const auto [th_min, th_max] = by([](const ProcSample& p) { return p.threads; });
    j["fds"] = {{"start", f.samples.front().fds}, {"min", fd_min}, {"max", fd_max}};
    j["threads"] = {{"start", f.samples.front().threads}, {"min", th_min}, {"max", th_max}};
    if (fd_min != fd_max) {
      f.failures.push_back("open file descriptors ranged " + std::to_string(fd_min) + ".." +
                           std::to_string(fd_max) + " after the warm-up (must stay constant)");
    }
    if (th_min != th_max) {
      f.failures.push_back("threads ranged " + std::to_string(th_min) + ".." +
                           std::to_string(th_max) + " after the warm-up (must stay constant)");
    }
    j["samples"] = static_cast<long>(after.size());
  }

  j["ids"] = {{"before", f.id_before},
              {"first", f.id_first},
              {"last", f.id_last},
              {"gaps", f.id_gaps},
              {"repeats", f.id_repeats},
              {"part_mismatches", f.part_mismatches},
              {"invalid_results", f.invalid_results}};
  j["store"] = {{"rows", f.store_rows},
                {"missing", f.store_missing},
                {"mismatched", f.store_mismatched},
                {"extra", f.store_extra},
                {"out_of_order", f.store_out_of_order}};
  if (f.store_rows != n && f.failures.empty()) {
    f.failures.push_back("the store holds " + std::to_string(f.store_rows) + " results for " +
                         std::to_string(n) + " cycles");
  }
  if (f.store_extra + f.store_out_of_order > 0) {
    f.failures.push_back("the store holds " + std::to_string(f.store_extra) +
                         " results no PLC read and " + std::to_string(f.store_out_of_order) +
                         " ids out of order");
  }

  j["heartbeat"] = {{"max_gap_s", f.poller.max_heartbeat_gap_s},
                    {"limit_s", o.max_heartbeat_gap_s},
                    {"changes", f.poller.heartbeat_changes}};
  if (f.poller.max_heartbeat_gap_s > o.max_heartbeat_gap_s) {
    f.failures.push_back("the heartbeat stood still for " +
                         std::to_string(f.poller.max_heartbeat_gap_s) + " s (limit " +
                         std::to_string(o.max_heartbeat_gap_s) + " s)");
  }
  j["poller"] = {{"reads", f.poller.reads},
                 {"errors", f.poller.errors},
                 {"id_went_back", f.poller.id_went_back}};
  if (f.poller.errors > 0 || f.poller.id_went_back > 0 || f.poller.reads == 0) {
    f.failures.push_back("status poller: " + std::to_string(f.poller.reads) + " reads, " +
                         std::to_string(f.poller.errors) +
                         " errors (first: " + f.poller.first_error + "), the id went back " +
                         std::to_string(f.poller.id_went_back) + " times");
  }
  j["control"] = {{"requests", f.control.requests},
                  {"errors", f.control.errors},
                  {"faults_seen", f.control.faults_seen}};
  if (f.control.errors > 0 || f.control.faults_seen > 0 || f.control.requests == 0) {
    f.failures.push_back("control socket reader: " + std::to_string(f.control.requests) +
                         " replies, " + std::to_string(f.control.errors) +
                         " errors (first: " + f.control.first_error + "), " +
                         std::to_string(f.control.faults_seen) + " in fault");
  }

  // stationd's own counters agree with the PLC's count.
  if (f.final_status.contains("plc")) {
    const json& plc = f.final_status["plc"];
    j["stationd_counters"] = plc;
    for (const char* key : {"triggers", "results", "result_acks"}) {
      if (plc.value(key, -1L) != n) {
        f.failures.push_back(std::string("stationd counted ") +
                             std::to_string(plc.value(key, -1L)) + " " + key + " for " +
                             std::to_string(n) + " cycles");
      }
    }
    if (plc.value("refused_triggers", -1L) != 0) {
      f.failures.push_back("stationd refused " +
                           std::to_string(plc.value("refused_triggers", -1L)) + " triggers");
    }
  }
  j["passed"] = f.failures.empty();
  j["failures"] = f.failures;
  return j;
}

// The figures one line each on `out`.
void print_text(const json& j, std::FILE* out) {
  std::fprintf(out, "cycles: %d in %.1f s, %.1f cycles/s\n", j["cycles"].get<int>(),
               j["seconds"].get<double>(), j["cycles_per_s"].get<double>());
  std::fprintf(out,
               "cycle: %.2f ms per handshake, of which stationd's trigger to result (register "
               "115) %.2f ms on average, %.1f ms at most\n",
               j["mean_cycle_ms"].get<double>(), j["stationd_cycle_ms"]["mean"].get<double>(),
               j["stationd_cycle_ms"]["max"].get<double>());
  std::fprintf(out, "warm-up: the first %d cycles\n", j["warmup_cycles"].get<int>());
  if (j.contains("rss_kib")) {
    const json& r = j["rss_kib"];
    std::fprintf(out,
                 "rss: %ld KiB at the start, %ld KiB at the warm-up's end, max %ld KiB after it, "
                 "%ld KiB at the end: growth %+ld KiB (limit %.0f KiB)\n",
                 r["start"].get<long>(), r["at_warmup_end"].get<long>(),
                 r["max_after_warmup"].get<long>(), r["end"].get<long>(), r["growth"].get<long>(),
                 r["limit"].get<double>());
    std::fprintf(out, "fds: %d..%d after the warm-up (%d at the start, %ld samples)\n",
                 j["fds"]["min"].get<int>(), j["fds"]["max"].get<int>(),
                 j["fds"]["start"].get<int>(), j["samples"].get<long>());
    std::fprintf(out, "threads: %d..%d after the warm-up (%d at the start)\n",
                 j["threads"]["min"].get<int>(), j["threads"]["max"].get<int>(),
                 j["threads"]["start"].get<int>());
  }
  const json& ids = j["ids"];
  std::fprintf(
      out,
      "ids: %u..%u read by the PLC (%u before), %ld lost, %ld repeated, %ld part ids wrong, %ld "
      "invalid results\n",
      ids["first"].get<unsigned>(), ids["last"].get<unsigned>(), ids["before"].get<unsigned>(),
      ids["gaps"].get<long>(), ids["repeats"].get<long>(), ids["part_mismatches"].get<long>(),
      ids["invalid_results"].get<long>());
  const json& st = j["store"];
  std::fprintf(out, "store: %ld rows, %ld missing, %ld differing, %ld extra, %ld out of order\n",
               st["rows"].get<long>(), st["missing"].get<long>(), st["mismatched"].get<long>(),
               st["extra"].get<long>(), st["out_of_order"].get<long>());
  std::fprintf(out,
               "heartbeat: longest interval between changes %.3f s (limit %.1f s), %ld changes\n",
               j["heartbeat"]["max_gap_s"].get<double>(), j["heartbeat"]["limit_s"].get<double>(),
               j["heartbeat"]["changes"].get<long>());
  std::fprintf(out, "poller: %ld reads, %ld errors; control socket: %ld replies, %ld errors\n",
               j["poller"]["reads"].get<long>(), j["poller"]["errors"].get<long>(),
               j["control"]["requests"].get<long>(), j["control"]["errors"].get<long>());
  for (const auto& why : j["failures"])
    std::fprintf(out, "FAILED: %s\n", why.get<std::string>().c_str());
  std::fprintf(out, "%s\n", j["passed"].get<bool>() ? "soak passed" : "soak FAILED");
}

// The scratch directory's regular files copied to `to` (the control socket is not a file).
void keep(const std::filesystem::path& from, const std::filesystem::path& to) {
  namespace fs = std::filesystem;
  for (const fs::directory_entry& e : fs::recursive_directory_iterator(from)) {
    if (!e.is_regular_file()) continue;
    const fs::path target = to / fs::relative(e.path(), from);
    fs::create_directories(target.parent_path());
    fs::copy_file(e.path(), target, fs::copy_options::overwrite_existing);
  }
}

}  // namespace
}  // namespace station::soak

int main(int argc, char** argv) {
  using namespace station::soak;
  Options o;
  CLI::App app{
      "stationd-soak: stationd on the sim backend through many PLC handshake cycles, "
      "checking memory, file descriptors, threads, measurement ids, the result store "
      "and the heartbeat (docs/soak.md). Exit status 0: every limit held; 1: one was "
      "broken; 2: the soak could not run."};
  app.add_option("--cycles", o.cycles, "handshake cycles to run")->check(CLI::Range(1, 1000000));
  app.add_option("--warmup", o.warmup,
                 "cycles before the memory, fd and thread baseline (default 5% of --cycles, at "
                 "least 1000, at most half)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--sample-every", o.sample_every, "cycles between /proc samples of stationd")
      ->check(CLI::Range(1, 1000000));
  app.add_option("--max-rss-growth-kib", o.max_rss_growth_kib,
                 "limit on resident memory growth after the warm-up, KiB")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--max-heartbeat-gap-s", o.max_heartbeat_gap_s,
                 "limit on the longest interval between heartbeat changes, s")
      ->check(CLI::PositiveNumber);
  app.add_option("--progress-every", o.progress_every,
                 "cycles between progress lines on stderr (0: none)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--set", o.sets, "stationd --set items (KEY=VALUE) after the soak's own");
  app.add_option("--keep", o.keep_dir,
                 "copy the scratch directory (stationd's log, config, result store) here");
  app.add_flag("--json", o.json,
               "print the figures as one JSON object on stdout (the lines go to stderr)");
  CLI11_PARSE(app, argc, argv);

  try {
    TempDir dir("stationd_soak");
    Figures f = run(o, dir);
    const json j = evaluate(o, f);
    if (!o.keep_dir.empty()) {
      keep(dir.path(), o.keep_dir);
    }
    // With --json the lines go to stderr, so that stdout is the JSON object alone.
    print_text(j, o.json ? stderr : stdout);
    if (o.json) std::printf("%s\n", j.dump(2).c_str());
    return j["passed"].get<bool>() ? 0 : 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "stationd-soak: the soak could not run: %s\n", e.what());
    return 2;
  }
}
