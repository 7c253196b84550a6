// Trigger-to-result latency of a running stationd as a PLC sees it over Modbus TCP.
//
// The program starts stationd on the sim config with one profile per measurement, calibrates it
// over the control socket (what `stationctl calibrate` asks), and drives the handshake of
// docs/register-map.md with libmodbus as a PLC would. Each cycle is timed from the write that
// raises the trigger to the read that first shows result valid. Register 115 holds the station's
// own cycle time (its start of the job to the result), so what is left (the Modbus requests,
// noticing the edge, starting the job, publishing the result, polling) is reported beside it.
// The status is polled in a tight loop, as a PLC's scan does, and again with 1 ms between polls.
// It prints figures and never fails on a time.
#include <benchmark/benchmark.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <modbus/modbus.h>
#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "daemon/control_socket.h"
#include "daemon/plc_registers.h"
#include "tests/support/child_process.h"

#ifndef STATION_SIM_CONFIG
#define STATION_SIM_CONFIG "systemd/stationd.sim.toml"
#endif

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using nlohmann::json;
using namespace station::daemon;

struct Options {
  std::string stationd;  // "" = <build>/daemon/stationd beside this program
  std::string config = STATION_SIM_CONFIG;
  int cycles = 1000;        // of the full runs; the quick runs take 20
  bool keep_state = false;  // keep stationd's state directory and log
};

enum class Poll { kTight, kSleep1ms };

// One benchmark's figures, kept to print the table at the end.
struct Summary {
  std::string name;
  std::size_t cycles = 0;
  double latency_p50_ms = 0, latency_p99_ms = 0, latency_max_ms = 0;
  double station_p50_ms = 0, station_p99_ms = 0;
  double other_p50_ms = 0, other_p99_ms = 0;
  double other_share_p50 = 0, other_share_p99 = 0;
  double polls_per_cycle = 0;
  int passes = 0, invalid = 0;
};

std::string last_lines(const std::string& path, std::size_t count) {
  std::ifstream in(path);
  std::deque<std::string> lines;
  for (std::string line; std::getline(in, line);) {
    lines.push_back(line);
    if (lines.size() > count) lines.pop_front();
  }
  std::string text;
  for (const auto& line : lines) text += "\n  " + line;
  return text.empty() ? " (empty)" : text;
}

// A port that nothing listens on now; stationd's config has no "any port" value, so it is picked
// here and handed over with --set.
int free_tcp_port() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) throw std::runtime_error(std::string("socket: ") + std::strerror(errno));
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t length = sizeof a;
  const bool ok = bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0 &&
                  getsockname(fd, reinterpret_cast<sockaddr*>(&a), &length) == 0;
  const int e = errno;
  close(fd);
  if (!ok) throw std::runtime_error(std::string("no free TCP port on 127.0.0.1: ") + strerror(e));
  return ntohs(a.sin_port);
}

std::string default_stationd() {
  std::error_code e;
  const fs::path self = fs::read_symlink("/proc/self/exe", e);
  if (e) return "stationd";
  return (self.parent_path().parent_path() / "daemon" / "stationd").string();
}

// stationd on the sim with its own state and runtime directories; SIGKILLed if left running.
class Daemon {
 public:
  explicit Daemon(const Options& options)
      : dir_(fs::temp_directory_path() / ("bench-plc-latency-" + std::to_string(getpid()))),
        socket_((dir_ / "run" / "control.sock").string()),
        log_((dir_ / "stationd.log").string()),
        port_(free_tcp_port()) {
    const std::string program = options.stationd.empty() ? default_stationd() : options.stationd;
    if (access(program.c_str(), X_OK) != 0) {
      throw std::runtime_error("no stationd at " + program +
                               ": build it (cmake --build BUILD --target stationd) or give "
                               "--stationd=PATH");
    }
    if (!fs::is_regular_file(options.config)) {
      throw std::runtime_error("no sim config at " + options.config + ": give --config=PATH");
    }
    fs::remove_all(dir_);
    fs::create_directories(dir_ / "state");
    fs::create_directories(dir_ / "run");
    // The child inherits this environment: the directories systemd would give the service, and
    // no NOTIFY_SOCKET, so that it does not talk to whatever runs this program.
    setenv("STATE_DIRECTORY", (dir_ / "state").c_str(), 1);
    setenv("RUNTIME_DIRECTORY", (dir_ / "run").c_str(), 1);
    unsetenv("NOTIFY_SOCKET");
    child_ = std::make_unique<station::test_support::ChildProcess>(
        std::vector<std::string>{program, "--config", options.config, "--set",
                                 "plc.tcp_port=" + std::to_string(port_), "--set",
                                 "measure.profiles=1"},
        log_);
    std::printf("bench_plc_latency: stationd (pid %d) on %s, Modbus TCP 127.0.0.1:%d, log %s\n",
                static_cast<int>(child_->pid()), options.config.c_str(), port_, log_.c_str());
    wait_until_started();
    calibrate();
  }

  int port() const { return port_; }
  const fs::path& dir() const { return dir_; }

  json status() {
    ControlClient client(socket_);
    return client.request({{"command", "status"}}, std::chrono::seconds(10));
  }

  // SIGTERM, as systemd stops the service; a description of how it ended.
  std::string stop(bool* clean) {
    const bool was_running = child_->running();
    const auto status = child_->kill(SIGTERM, std::chrono::seconds(30));
    *clean = was_running && status && WIFEXITED(*status) && WEXITSTATUS(*status) == 0;
    const std::string before = was_running ? "" : "had already ended before SIGTERM: ";
    if (!status) return before + "could not be reaped";
    if (WIFEXITED(*status)) {
      return before + "exited with status " + std::to_string(WEXITSTATUS(*status));
    }
    const bool timed_out = was_running && WTERMSIG(*status) == SIGKILL;
    return before + "ended by signal " + std::to_string(WTERMSIG(*status)) +
           (timed_out ? " (no exit within 30 s of SIGTERM, so SIGKILL)" : "");
  }

 private:
  [[noreturn]] void fail(const std::string& what) {
    throw std::runtime_error(what + "; the end of " + log_ + ":" + last_lines(log_, 15));
  }

  // The sim cameras render their views first (seconds): wait for the state after "starting".
  void wait_until_started() {
    const auto deadline = Clock::now() + std::chrono::seconds(180);
    std::string last_problem = "no control socket at " + socket_;
    while (Clock::now() < deadline) {
      if (!child_->running()) fail("stationd exited while starting");
      if (fs::exists(socket_)) {
        try {
          const json s = status();
          if (s.value("ok", false) && s.value("state", "") != "starting") return;
          last_problem = "state " + s.value("state", std::string("?"));
        } catch (const ControlError& e) {
          last_problem = e.what();
        }
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    fail("stationd did not finish starting within 180 s (" + last_problem + ")");
  }

  void calibrate() {
    json reply;
    try {
      ControlClient client(socket_);
      reply = client.request({{"command", "calibrate"}, {"dry_run", false}, {"force", false}},
                             std::chrono::seconds(630));
    } catch (const ControlError& e) {
      fail(std::string("calibrate over the control socket: ") + e.what());
    }
    if (!reply.value("ok", false)) {
      fail("stationd refused to calibrate: " +
           reply.value("error", std::string("no reason given")));
    }
    const json s = status();
    if (!s.value("calibrated", false) || s.value("state", "") != "ready") {
      fail("stationd is '" + s.value("state", std::string("?")) +
           "' after calibrating, not ready: " + s.dump());
    }
  }

  fs::path dir_;
  std::string socket_, log_;
  int port_;
  std::unique_ptr<station::test_support::ChildProcess> child_;
};

// The station is started by the first benchmark that runs and stopped at the end of main: these
// are this program's only globals.
Options g_options;
std::unique_ptr<Daemon> g_daemon;
std::string g_daemon_problem;
std::vector<Summary> g_summaries;

Daemon* running_daemon() {
  if (!g_daemon && g_daemon_problem.empty()) {
    try {
      g_daemon = std::make_unique<Daemon>(g_options);
    } catch (const std::exception& e) {
      g_daemon_problem = e.what();
    }
  }
  return g_daemon.get();
}

using Block = std::array<std::uint16_t, kStatusCount>;

std::uint16_t at(const Block& b, int address) {
  return b[static_cast<std::size_t>(address - kStatusAddress)];
}
std::uint32_t u32_at(const Block& b, int address) {
  return (static_cast<std::uint32_t>(at(b, address)) << 16) | at(b, address + 1);
}

// A PLC's Modbus TCP connection to the station: libmodbus's client, closed on scope exit.
class Plc {
 public:
  explicit Plc(int port) : where_("Modbus TCP 127.0.0.1:" + std::to_string(port)) {
    ctx_.reset(modbus_new_tcp("127.0.0.1", port));
    if (!ctx_) throw std::runtime_error(where_ + ": " + modbus_strerror(errno));
    modbus_set_slave(ctx_.get(), 1);
    modbus_set_response_timeout(ctx_.get(), 5, 0);
    if (modbus_connect(ctx_.get()) != 0) {
      throw std::runtime_error(where_ + ": cannot connect: " + modbus_strerror(errno) +
                               "; is stationd still running?");
    }
  }

  Block read_status() {
    Block b{};
    if (modbus_read_registers(ctx_.get(), kStatusAddress, kStatusCount, b.data()) != kStatusCount) {
      throw std::runtime_error(where_ +
                               ": reading holding registers 100-117: " + modbus_strerror(errno));
    }
    return b;
  }

  void write_control(std::uint16_t word, std::optional<std::uint32_t> part_id = std::nullopt) {
    const std::array<std::uint16_t, 3> values = {
        word, static_cast<std::uint16_t>(part_id.value_or(0) >> 16),
        static_cast<std::uint16_t>(part_id.value_or(0) & 0xFFFF)};
    const int count = part_id ? 3 : 1;
    if (modbus_write_registers(ctx_.get(), kControlAddress, count, values.data()) != count) {
      throw std::runtime_error(where_ + ": writing the control block: " + modbus_strerror(errno));
    }
  }

  const std::string& where() const { return where_; }

 private:
  struct Close {
    void operator()(modbus_t* ctx) const {
      modbus_close(ctx);
      modbus_free(ctx);
    }
  };
  std::string where_;
  std::unique_ptr<modbus_t, Close> ctx_;
};

struct CycleResult {
  double latency_ms = 0;  // trigger write sent to the first read that shows the result
  double station_ms = 0;  // register 115
  int polls = 0;          // reads in that time
  std::uint16_t decision = 0;
};

// Reads the status until `done` holds; a fault or 30 s without it ends the wait with an error.
Block wait_for(Plc& plc, Poll poll, const std::function<bool(const Block&)>& done, const char* what,
               int* polls = nullptr) {
  const auto deadline = Clock::now() + std::chrono::seconds(30);
  for (;;) {
    const Block b = plc.read_status();
    if (polls) ++*polls;
    if (done(b)) return b;
    const std::uint16_t status = at(b, reg::kStatusWord);
    if (status & status_bits::kFault) {
      const auto code = static_cast<FaultCode>(at(b, reg::kFaultCode));
      throw std::runtime_error(
          plc.where() + ": the station is in fault " + std::to_string(at(b, reg::kFaultCode)) +
          " (" + std::string(to_string(code)) + ") while waiting for " + what + "; see its log");
    }
    if (Clock::now() > deadline) {
      char word[16];
      std::snprintf(word, sizeof word, "0x%04x", status);
      throw std::runtime_error(plc.where() + ": no " + what + " within 30 s (status word " + word +
                               ")");
    }
    if (poll == Poll::kSleep1ms) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
}

// One handshake (docs/register-map.md, "The handshake"), as scripts/plc_handshake.py runs it.
CycleResult run_cycle(Plc& plc, Poll poll, std::uint32_t part_id) {
  using namespace status_bits;
  constexpr std::uint16_t kEnable = control_bits::kTriggerEnable;
  plc.write_control(kEnable, part_id);
  const Block before = wait_for(
      plc, poll, [](const Block& b) { return at(b, reg::kStatusWord) & kTriggerReady; },
      "trigger ready");
  const std::uint32_t previous_id = u32_at(before, reg::kMeasurementId);

  CycleResult r;
  const auto t0 = Clock::now();
  plc.write_control(kEnable | control_bits::kTrigger);
  // A new measurement id as well as the bits, so that no earlier result can end the wait.
  const Block result = wait_for(
      plc, poll,
      [previous_id](const Block& b) {
        const std::uint16_t s = at(b, reg::kStatusWord);
        return (s & kResultValid) && !(s & kBusy) && u32_at(b, reg::kMeasurementId) != previous_id;
      },
      "result valid", &r.polls);
  r.latency_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  r.station_ms = at(result, reg::kCycleTime) / 10.0;
  r.decision = at(result, reg::kDecision);

  // Trigger back to 0 and the result acknowledged in one write, then the ack bit dropped.
  plc.write_control(kEnable | control_bits::kResultAck);
  wait_for(
      plc, poll,
      [](const Block& b) { return !(at(b, reg::kStatusWord) & (kResultValid | kTriggerAck)); },
      "result ack");
  plc.write_control(kEnable);
  return r;
}

// Nearest-rank percentile (p in 0..1) of a sample, which it sorts.
double percentile(std::vector<double>& v, double p) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  const auto rank = static_cast<std::size_t>(std::ceil(p * static_cast<double>(v.size())));
  return v[std::clamp<std::size_t>(rank, 1, v.size()) - 1];
}

void BM_TriggerToResult(benchmark::State& state, Poll poll, std::string name) {
  Daemon* daemon = running_daemon();
  if (!daemon) {
    state.SkipWithError(("stationd could not be started: " + g_daemon_problem).c_str());
    for (auto _ : state) {
    }
    return;
  }
  std::vector<double> latency, station, other, share;
  long polls = 0;
  Summary s;
  s.name = std::move(name);
  try {
    Plc plc(daemon->port());
    // The first measurement after a connection and a calibration is not timed.
    std::uint32_t part = 1;
    run_cycle(plc, poll, part++);
    for (auto _ : state) {
      const CycleResult r = run_cycle(plc, poll, part++);
      state.SetIterationTime(r.latency_ms / 1000.0);
      latency.push_back(r.latency_ms);
      station.push_back(r.station_ms);
      other.push_back(r.latency_ms - r.station_ms);
      share.push_back((r.latency_ms - r.station_ms) / r.latency_ms);
      polls += r.polls;
      if (r.decision == 1) ++s.passes;
      if (r.decision == 4) ++s.invalid;
    }
  } catch (const std::exception& e) {
    state.SkipWithError(e.what());
    return;
  }
  s.cycles = latency.size();
  s.latency_p50_ms = percentile(latency, 0.50);
  s.latency_p99_ms = percentile(latency, 0.99);
  s.latency_max_ms = latency.empty() ? NAN : latency.back();
  s.station_p50_ms = percentile(station, 0.50);
  s.station_p99_ms = percentile(station, 0.99);
  s.other_p50_ms = percentile(other, 0.50);
  s.other_p99_ms = percentile(other, 0.99);
  s.other_share_p50 = percentile(share, 0.50);
  s.other_share_p99 = percentile(share, 0.99);
  s.polls_per_cycle = s.cycles ? static_cast<double>(polls) / static_cast<double>(s.cycles) : 0;
  state.counters["p50_ms"] = s.latency_p50_ms;
  state.counters["p99_ms"] = s.latency_p99_ms;
  state.counters["max_ms"] = s.latency_max_ms;
  state.counters["station_p50_ms"] = s.station_p50_ms;
  state.counters["station_p99_ms"] = s.station_p99_ms;
  state.counters["other_p50_ms"] = s.other_p50_ms;
  state.counters["other_p99_ms"] = s.other_p99_ms;
  state.counters["other_share_p50"] = s.other_share_p50;
  state.counters["other_share_p99"] = s.other_share_p99;
  state.counters["polls_per_cycle"] = s.polls_per_cycle;
  state.counters["invalid"] = s.invalid;
  g_summaries.push_back(s);
}

void print_summaries() {
  if (g_summaries.empty()) return;
  std::printf(
      "\nTrigger to result over Modbus TCP (ms): latency = trigger write to the read that shows "
      "result valid;\nstation = its cycle time (register 115); other = latency - station, and "
      "its share of the latency.\n\n");
  std::printf(
      "| run | cycles | p50 | p99 | max | station p50 | station p99 | other p50 | other p99 | "
      "other/latency p50 | p99 | polls/cycle |\n"
      "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n");
  for (const Summary& s : g_summaries) {
    std::printf(
        "| %s | %zu | %.2f | %.2f | %.2f | %.1f | %.1f | %.2f | %.2f | %.3f | %.3f | %.0f |\n",
        s.name.c_str(), s.cycles, s.latency_p50_ms, s.latency_p99_ms, s.latency_max_ms,
        s.station_p50_ms, s.station_p99_ms, s.other_p50_ms, s.other_p99_ms, s.other_share_p50,
        s.other_share_p99, s.polls_per_cycle);
  }
  for (const Summary& s : g_summaries) {
    if (s.cycles && s.passes != static_cast<int>(s.cycles)) {
      std::printf("%s: %d of %zu results passed, %d invalid\n", s.name.c_str(), s.passes, s.cycles,
                  s.invalid);
    }
  }
}

void print_help() {
  benchmark::PrintDefaultHelp();
  std::printf(
      "bench_plc_latency's own options:\n"
      "  --cycles=N      handshakes in the full runs (default 1000; the quick runs take 20)\n"
      "  --stationd=PATH the daemon (default: ../daemon/stationd beside this program)\n"
      "  --config=PATH   the sim config (default " STATION_SIM_CONFIG
      ")\n"
      "  --keep-state    keep stationd's state directory and log after a clean exit\n"
      "Pick runs with --benchmark_filter, e.g. --benchmark_filter=cycles:20 for a quick run.\n");
}

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv, print_help);
  CLI::App app("Trigger-to-result latency of stationd over Modbus TCP", "bench_plc_latency");
  app.set_help_flag();  // --help is Google Benchmark's, which prints these options too.
  app.add_option("--cycles", g_options.cycles, "handshakes in the full runs")
      ->check(CLI::Range(1, 1000000));
  app.add_option("--stationd", g_options.stationd, "the stationd program");
  app.add_option("--config", g_options.config, "the sim config");
  app.add_flag("--keep-state", g_options.keep_state, "keep stationd's state directory");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    std::fprintf(stderr, "bench_plc_latency: %s (see --help)\n", e.what());
    return 2;
  }

  struct Run {
    Poll poll;
    const char* poll_name;
    int cycles;
  };
  const std::array<Run, 4> runs = {Run{Poll::kTight, "tight", g_options.cycles},
                                   Run{Poll::kSleep1ms, "sleep1ms", g_options.cycles},
                                   Run{Poll::kTight, "tight", 20},
                                   Run{Poll::kSleep1ms, "sleep1ms", 20}};
  for (std::size_t i = 0; i < runs.size(); ++i) {
    const Run& run = runs[i];
    const std::string name = std::string("TriggerToResult/poll:") + run.poll_name +
                             "/cycles:" + std::to_string(run.cycles);
    // --cycles=20 makes the full runs the quick ones: registered once.
    if (i < 2 && run.cycles == 20) continue;
    benchmark::RegisterBenchmark(name.c_str(), BM_TriggerToResult, run.poll, name)
        ->Iterations(run.cycles)
        ->UseManualTime()
        ->Unit(benchmark::kMillisecond);
  }
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  print_summaries();

  int exit_code = g_daemon_problem.empty() ? 0 : 1;
  if (!g_daemon_problem.empty()) {
    std::fprintf(stderr, "bench_plc_latency: %s\n", g_daemon_problem.c_str());
  }
  if (g_daemon) {
    try {
      const json s = g_daemon->status();
      const auto field = [&s](const char* pointer) {
        const json::json_pointer p(pointer);
        return s.contains(p) ? s.at(p).dump() : std::string("?");
      };
      std::printf("stationd: %s measurements, %s triggers, %s refused triggers\n",
                  field("/counters/measurements").c_str(), field("/plc/triggers").c_str(),
                  field("/plc/refused_triggers").c_str());
    } catch (const std::exception& e) {
      std::printf("stationd: no status before stopping: %s\n", e.what());
    }
    bool clean = false;
    const std::string how = g_daemon->stop(&clean);
    std::printf("stationd, sent SIGTERM: %s\n", how.c_str());
    const fs::path dir = g_daemon->dir();
    g_daemon.reset();
    if (clean && !g_options.keep_state) {
      std::error_code e;
      fs::remove_all(dir, e);
    } else {
      std::printf("stationd's state and log kept in %s\n", dir.c_str());
      if (!clean) exit_code = 1;
    }
  }
  return exit_code;
}
