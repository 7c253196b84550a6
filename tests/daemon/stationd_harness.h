// The integration tests' harness: stationd on the sim backend as a child process with its own
// directories and port, and the clients that drive it (libmodbus as a PLC, the control socket,
// stationctl, mbpoll and other programs).
#pragma once

#include <modbus/modbus.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <memory>
#include <optional>
#include <regex>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/support/child_process.h"
#include "tests/support/files.h"
#include "tests/support/raw_tcp.h"
#include "tests/support/run_command.h"

namespace station::daemon::harness {

using nlohmann::json;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;
using test_support::CommandResult;
using test_support::describe;
using test_support::RawTcp;
using test_support::read_text;
using test_support::run_command;
using test_support::shell_quote;
using test_support::TempDir;
using test_support::write_text;

// Every step a test waits for gets this long: the machine may be loaded by other tests.
inline constexpr auto kStepTimeout = 60s;
// The sim cameras render their views when stationd starts: a few seconds idle, far more loaded.
inline constexpr auto kStartTimeout = 120s;

// The skew and frame timeout of systemd/stationd.sim.toml (10 ms, 2 s) are a station's; two
// software triggers on a loaded host are stamped further apart than 10 ms (16.7 ms seen under
// stress-ng, an invalid result). What these tests check is not the pairing's timing: their
// daemons allow 1 s of skew and 10 s for a frame (frame ids and the stale check still pair;
// tests/drivers/test_stereo_capture.cpp tests the skew check).
inline std::vector<std::string> load_margins(std::vector<std::string> sets = {}) {
  sets.push_back("cameras.max_skew_us=1000000");
  sets.push_back("cameras.grab_timeout_ms=10000");
  return sets;
}

// ---- the register map as a PLC programmer reads it in docs/register-map.md -----------------

namespace reg {
inline constexpr int kControlWord = 0, kPartId = 1, kStatus = 100, kStatusCount = 18;
}  // namespace reg
namespace control {
inline constexpr std::uint16_t kEnable = 0x0001, kTrigger = 0x0002, kResultAck = 0x0004,
                               kClearFault = 0x0008;
}  // namespace control
namespace status {
inline constexpr std::uint16_t kOnline = 0x0001, kTriggerReady = 0x0002, kTriggerAck = 0x0004,
                               kBusy = 0x0008, kResultValid = 0x0010, kResultPass = 0x0020,
                               kFault = 0x0040, kCalibrated = 0x0080,
                               kResultOneCamera = 0x0100;
}  // namespace status
inline constexpr std::int32_t kInvalidInt32 = INT32_MIN;

// Registers 100..117 decoded (offsets from 100).
struct StatusBlock {
  std::array<std::uint16_t, reg::kStatusCount> raw{};
  std::uint16_t word() const { return raw[0]; }
  std::uint16_t heartbeat() const { return raw[1]; }
  std::uint16_t fault_code() const { return raw[2]; }
  std::uint32_t measurement_id() const { return u32(3); }
  std::uint32_t part_id() const { return u32(5); }
  std::int32_t diameter_um() const { return static_cast<std::int32_t>(u32(7)); }
  std::int32_t uncertainty_um() const { return static_cast<std::int32_t>(u32(9)); }
  std::uint16_t decision() const { return raw[11]; }
  float diameter_mm_float() const {  // ABCD, the default word order
    const std::uint32_t bits = u32(12);
    float f = 0;
    std::memcpy(&f, &bits, sizeof f);
    return f;
  }
  std::uint16_t points() const { return raw[14]; }
  std::int32_t major_axis_um() const { return static_cast<std::int32_t>(u32(16)); }
  bool has(std::uint16_t bits) const { return (word() & bits) == bits; }
  std::uint32_t u32(int offset) const {
    return (std::uint32_t{raw[static_cast<std::size_t>(offset)]} << 16) |
           raw[static_cast<std::size_t>(offset) + 1];
  }
};

inline std::string hex16(std::uint16_t v) {
  char text[8];
  std::snprintf(text, sizeof text, "0x%04X", v);
  return text;
}

// ---- files, programs, waiting --------------------------------------------------------------

inline std::string source_dir() {
  return std::filesystem::weakly_canonical(STATION_TEST_DATA_DIR "/../..").string();
}
inline std::string stationd_binary() { return STATION_BINARY_DIR "/daemon/stationd"; }
inline std::string stationctl_binary() { return STATION_BINARY_DIR "/daemon/stationctl"; }
inline std::string plc_script() { return source_dir() + "/scripts/plc_handshake.py"; }
// Debian's pymodbus is installed for the system interpreter, not for one found first on PATH.
inline constexpr const char* kPython = "/usr/bin/python3";

// Polls `done` until it holds or `timeout` passes; the last answer.
template <typename F>
bool wait_until(F done, std::chrono::milliseconds timeout,
                std::chrono::milliseconds period = 50ms) {
  const auto deadline = Clock::now() + timeout;
  for (;;) {
    if (done()) return true;
    if (Clock::now() > deadline) return done();
    std::this_thread::sleep_for(period);
  }
}

inline double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

// A TCP port nobody listens on now: bound to 127.0.0.1:0 and released.
inline int free_tcp_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return 20000 + ::getpid() % 20000;
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof a;
  int port = 20000 + ::getpid() % 20000;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0 &&
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) == 0) {
    port = ntohs(a.sin_port);
  }
  ::close(fd);
  return port;
}

// ---- the control socket (JSON lines), for polling without a process per question ----------

inline json control_request(const std::string& socket_path, const json& request,
                            std::chrono::milliseconds timeout = 10s) {
  const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) throw std::runtime_error("socket: " + std::string(std::strerror(errno)));
  std::unique_ptr<int, void (*)(int*)> guard(new int(fd), [](int* p) {
    ::close(*p);
    delete p;
  });
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  std::snprintf(a.sun_path, sizeof a.sun_path, "%s", socket_path.c_str());
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    throw std::runtime_error("cannot connect to " + socket_path + ": " + std::strerror(errno));
  }
  const std::string line = request.dump() + "\n";
  if (::send(fd, line.data(), line.size(), MSG_NOSIGNAL) != static_cast<ssize_t>(line.size())) {
    throw std::runtime_error("cannot send to " + socket_path + ": " + std::strerror(errno));
  }
  std::string reply;
  const auto deadline = Clock::now() + timeout;
  while (reply.find('\n') == std::string::npos) {
    const auto left =
        std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
    pollfd p{fd, POLLIN, 0};
    if (left.count() <= 0 || ::poll(&p, 1, static_cast<int>(left.count())) <= 0) {
      throw std::runtime_error("no reply from " + socket_path + " to " + request.dump());
    }
    char buf[65536];
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n <= 0) throw std::runtime_error(socket_path + " closed before its reply");
    reply.append(buf, static_cast<std::size_t>(n));
  }
  return json::parse(reply.substr(0, reply.find('\n')));
}

// ---- a Modbus TCP client (libmodbus), as a PLC uses one ------------------------------------

class ModbusTcp {
 public:
  explicit ModbusTcp(int port, int unit = 1) {
    ctx_ = modbus_new_tcp("127.0.0.1", port);
    if (!ctx_) throw std::runtime_error("modbus_new_tcp failed");
    modbus_set_slave(ctx_, unit);
    modbus_set_response_timeout(ctx_, 10, 0);
    if (modbus_connect(ctx_) != 0) {
      const std::string why = modbus_strerror(errno);
      modbus_free(ctx_);
      ctx_ = nullptr;
      throw std::runtime_error("cannot connect to Modbus TCP 127.0.0.1:" + std::to_string(port) +
                               ": " + why);
    }
  }
  ~ModbusTcp() {
    if (!ctx_) return;
    modbus_close(ctx_);
    modbus_free(ctx_);
  }
  ModbusTcp(const ModbusTcp&) = delete;
  ModbusTcp& operator=(const ModbusTcp&) = delete;

  // nullopt on an error; exception_code() or error() then says which.
  std::optional<std::vector<std::uint16_t>> read_holding(int address, int count) {
    std::vector<std::uint16_t> v(static_cast<std::size_t>(count));
    if (modbus_read_registers(ctx_, address, count, v.data()) != count) return fail();
    return v;
  }
  std::optional<std::vector<std::uint16_t>> read_input(int address, int count) {
    std::vector<std::uint16_t> v(static_cast<std::size_t>(count));
    if (modbus_read_input_registers(ctx_, address, count, v.data()) != count) return fail();
    return v;
  }
  bool write_single(int address, std::uint16_t value) {  // FC 6
    errno_ = 0;
    if (modbus_write_register(ctx_, address, value) == 1) return true;
    errno_ = errno;
    return false;
  }
  bool write(int address, const std::vector<std::uint16_t>& values) {  // FC 16
    errno_ = 0;
    const int n = static_cast<int>(values.size());
    if (modbus_write_registers(ctx_, address, n, values.data()) == n) return true;
    errno_ = errno;
    return false;
  }
  // The Modbus exception code of the last failed call, 0 for another error.
  int exception_code() const {
    return errno_ > MODBUS_ENOBASE && errno_ < MODBUS_ENOBASE + 64 ? errno_ - MODBUS_ENOBASE : 0;
  }
  std::string error() const { return modbus_strerror(errno_); }

  // Registers 100..117 in one request (one consistent snapshot); throws on an error.
  StatusBlock block() {
    const auto v = read_holding(reg::kStatus, reg::kStatusCount);
    if (!v) throw std::runtime_error("reading holding registers 100-117: " + error());
    StatusBlock b;
    std::copy(v->begin(), v->end(), b.raw.begin());
    return b;
  }

 private:
  std::nullopt_t fail() {
    errno_ = errno;
    return std::nullopt;
  }

  modbus_t* ctx_ = nullptr;
  int errno_ = 0;
};

// The handshake of docs/register-map.md, step by step, as scripts/plc_handshake.py does it.
class Plc {
 public:
  explicit Plc(int port) : modbus_(port) {}

  ModbusTcp& modbus() { return modbus_; }

  // Polls 100..117 until `done`; throws naming `what` and the last status word after `timeout`,
  // or at once on a fault when `fault_is_error`.
  StatusBlock wait(const std::function<bool(const StatusBlock&)>& done, const std::string& what,
                   std::chrono::milliseconds timeout = kStepTimeout, bool fault_is_error = true) {
    const auto deadline = Clock::now() + timeout;
    for (;;) {
      const StatusBlock b = modbus_.block();
      if (done(b)) return b;
      if (fault_is_error && b.has(status::kFault)) {
        throw std::runtime_error("station in fault (code " + std::to_string(b.fault_code()) +
                                 ") while waiting for " + what);
      }
      if (Clock::now() > deadline) {
        throw std::runtime_error("no " + what + " within " +
                                 std::to_string(timeout.count() / 1000) + " s (status word " +
                                 hex16(b.word()) + ")");
      }
      std::this_thread::sleep_for(2ms);
    }
  }

  void write_control(std::uint16_t word, std::optional<std::uint32_t> part_id = std::nullopt) {
    std::vector<std::uint16_t> v{word};
    if (part_id) {
      v.push_back(static_cast<std::uint16_t>(*part_id >> 16));
      v.push_back(static_cast<std::uint16_t>(*part_id & 0xFFFF));
    }
    if (!modbus_.write(reg::kControlWord, v)) {
      throw std::runtime_error("writing the control block: " + modbus_.error());
    }
  }

  // Enable and part id, trigger ready, trigger: returns the block with trigger ack (or busy).
  StatusBlock trigger(std::uint32_t part_id) {
    write_control(control::kEnable, part_id);
    wait([](const StatusBlock& b) { return b.has(status::kTriggerReady); }, "trigger ready");
    write_control(control::kEnable | control::kTrigger);
    return modbus_.block();
  }
  StatusBlock wait_result() {
    return wait(
        [](const StatusBlock& b) { return b.has(status::kResultValid) && !b.has(status::kBusy); },
        "result valid");
  }
  // Trigger off with the result ack's rising edge, then the ack bit dropped.
  void acknowledge() {
    write_control(control::kEnable | control::kResultAck);
    wait(
        [](const StatusBlock& b) {
          return !b.has(status::kResultValid) && !b.has(status::kTriggerAck);
        },
        "result valid off after the ack");
    write_control(control::kEnable);
  }
  // One whole cycle; the block read when result valid came on.
  StatusBlock cycle(std::uint32_t part_id) {
    trigger(part_id);
    const StatusBlock b = wait_result();
    acknowledge();
    return b;
  }

 private:
  ModbusTcp modbus_;
};

// ---- stationd ------------------------------------------------------------------------------

// stationd --config <a copy of systemd/stationd.sim.toml> with its state and runtime directories
// in the test's scratch directory and a port of its own. Stopped with SIGTERM (SIGKILL after
// 10 s) when it goes out of scope.
class Stationd {
 public:
  // `sets`: --set items beyond the port; `env`: KEY=VALUE items for stationd's environment.
  explicit Stationd(const TempDir& scratch, std::vector<std::string> sets = {},
                    std::vector<std::string> env = {})
      : sets_(std::move(sets)),
        env_(std::move(env)),
        state_dir_(scratch.file("state")),
        run_dir_(scratch.file("run")),
        config_(scratch.file("stationd.toml")),
        log_dir_(scratch.path().string()) {
    std::filesystem::create_directories(state_dir_);
    std::filesystem::create_directories(run_dir_);
    if (!std::filesystem::exists(config_)) {
      std::filesystem::copy_file(source_dir() + "/systemd/stationd.sim.toml", config_);
    }
    port_ = free_tcp_port();
  }
  ~Stationd() { stop(10s); }
  Stationd(const Stationd&) = delete;
  Stationd& operator=(const Stationd&) = delete;

  // Starts the process (again, after a stop or a kill, on the same directories and port).
  void start() {
    stop(10s);
    ++starts_;
    // A service manager of the test's own, or none: nothing inherited from the test's caller.
    std::vector<std::string> argv = {"/usr/bin/env",
                                     "-u",
                                     "NOTIFY_SOCKET",
                                     "-u",
                                     "WATCHDOG_USEC",
                                     "-u",
                                     "WATCHDOG_PID",
                                     "STATE_DIRECTORY=" + state_dir_,
                                     "RUNTIME_DIRECTORY=" + run_dir_};
    argv.insert(argv.end(), env_.begin(), env_.end());
    argv.insert(argv.end(), {stationd_binary(), "--config", config_, "--set",
                             "plc.tcp_port=" + std::to_string(port_)});
    for (const std::string& s : sets_) argv.insert(argv.end(), {"--set", s});
    started_at_ = Clock::now();
    child_ = std::make_unique<test_support::ChildProcess>(argv, log_path());
  }

  // Waits until the control socket answers with a state other than "starting".
  ::testing::AssertionResult wait_up(std::chrono::milliseconds timeout = kStartTimeout) {
    json last;
    const bool up = wait_until(
        [&] {
          if (!running()) return true;
          try {
            last = control_request(socket(), {{"command", "status"}});
            return last.value("state", "starting") != "starting";
          } catch (const std::exception&) {
            return false;
          }
        },
        timeout, 100ms);
    if (!running()) {
      return ::testing::AssertionFailure() << "stationd exited while starting:\n" << log();
    }
    if (!up) {
      return ::testing::AssertionFailure()
             << "stationd still starting after " << timeout.count() / 1000 << " s: " << last.dump()
             << "\n"
             << log();
    }
    startup_s_ = seconds_since(started_at_);
    return ::testing::AssertionSuccess();
  }

  // start() and wait_up(); a port taken since free_tcp_port() chose it gets another one.
  ::testing::AssertionResult start_and_wait() {
    for (int attempt = 1;; ++attempt) {
      start();
      ::testing::AssertionResult up = wait_up();
      if (up || attempt == 3 || log().find("Address already in use") == std::string::npos) {
        return up;
      }
      port_ = free_tcp_port();
    }
  }

  bool running() { return child_ && child_->running(); }
  pid_t pid() const { return child_ ? child_->pid() : -1; }
  int port() const { return port_; }
  double startup_seconds() const { return startup_s_; }

  json status() { return control_request(socket(), {{"command", "status"}}); }

  // stationctl with `args` (quoted already) and --socket this station's socket appended.
  CommandResult stationctl(const std::string& args, std::chrono::seconds timeout = 200s) {
    return run_command(
        shell_quote(stationctl_binary()) + " " + args + " --socket " + shell_quote(socket()),
        timeout);
  }
  CommandResult history() {
    return run_command(shell_quote(stationctl_binary()) +
                       " history --json --limit 100000 --database " + shell_quote(database()));
  }
  // The history as a JSON array (ascending ids); ADD_FAILURE and [] if it cannot be read.
  json history_json() {
    const CommandResult r = history();
    try {
      if (r.status == 0) return json::parse(r.out);
    } catch (const std::exception&) {
    }
    ADD_FAILURE() << "stationctl history: " << describe(r);
    return json::array();
  }

  // `stationctl calibrate`; success with its reply, or the command's output.
  ::testing::AssertionResult calibrate(const std::string& extra = "") {
    const CommandResult r = stationctl("calibrate --json " + extra);
    if (r.status != 0) {
      return ::testing::AssertionFailure()
             << "stationctl calibrate " << extra << ": " << describe(r) << "\n"
             << log();
    }
    return ::testing::AssertionSuccess();
  }

  // SIGTERM, then SIGKILL after `deadline`; the wait status, or nullopt if none was running.
  std::optional<int> stop(std::chrono::milliseconds deadline, double* seconds = nullptr) {
    if (!child_) return std::nullopt;
    const auto t0 = Clock::now();
    std::optional<int> st = child_->kill(SIGTERM, deadline);
    if (seconds) *seconds = seconds_since(t0);
    child_.reset();
    return st;
  }
  // SIGKILL: nothing of stationd runs after the return.
  void kill9() {
    if (!child_) return;
    child_->kill(SIGKILL, 10s);
    child_.reset();
  }
  void signal(int signo) {
    if (child_) ::kill(child_->pid(), signo);
  }

  std::string log_path() const {
    return log_dir_ + "/stationd-" + std::to_string(starts_) + ".log";
  }
  std::string log() const { return read_text(log_path()); }
  // Waits until the current log holds `text`.
  bool wait_log(const std::string& text, std::chrono::milliseconds timeout = kStepTimeout) {
    return wait_until([&] { return log().find(text) != std::string::npos; }, timeout, 100ms);
  }

  const std::string& config_path() const { return config_; }
  const std::string& state_dir() const { return state_dir_; }
  const std::string& run_dir() const { return run_dir_; }
  std::string socket() const { return run_dir_ + "/control.sock"; }
  std::string database() const { return state_dir_ + "/results.db"; }
  std::string calibration_file() const { return state_dir_ + "/calibration.yaml"; }

 private:
  std::vector<std::string> sets_, env_;
  std::string state_dir_, run_dir_, config_, log_dir_;
  int port_ = 0;
  int starts_ = 0;
  Clock::time_point started_at_{};
  double startup_s_ = 0;
  std::unique_ptr<test_support::ChildProcess> child_;
};

// stationd's wait status as text, for messages.
inline std::string wait_status_text(std::optional<int> st) {
  if (!st) return "not reaped";
  if (WIFEXITED(*st)) return "exit " + std::to_string(WEXITSTATUS(*st));
  if (WIFSIGNALED(*st)) return "killed by signal " + std::to_string(WTERMSIG(*st));
  return "wait status " + std::to_string(*st);
}

// The values of `mbpoll` output lines "[REF]: <tab>VALUE", in order.
inline std::vector<std::pair<int, std::string>> mbpoll_values(const std::string& out) {
  std::vector<std::pair<int, std::string>> values;
  const std::regex line(R"(^\[(\d+)\]:\s+(\S+))");
  std::istringstream in(out);
  for (std::string l; std::getline(in, l);) {
    std::smatch m;
    if (std::regex_search(l, m, line)) values.emplace_back(std::stoi(m[1]), m[2]);
  }
  return values;
}

// One JSON object per line (scripts/plc_handshake.py --json); lines that are not JSON are skipped.
inline std::vector<json> json_lines(const std::string& out) {
  std::vector<json> rows;
  std::istringstream in(out);
  for (std::string l; std::getline(in, l);) {
    if (l.empty() || l[0] != '{') continue;
    try {
      rows.push_back(json::parse(l));
    } catch (const std::exception&) {
    }
  }
  return rows;
}

}  // namespace station::daemon::harness
