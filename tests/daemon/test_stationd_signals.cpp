// stationd and its service manager: sd_notify traffic, SIGTERM with the laser on, SIGKILL during a
// calibration save and after a published result, SIGHUP with a good and a broken configuration.
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "calib/calib_file.h"
#include "tests/daemon/stationd_harness.h"

namespace station::daemon {
namespace {

using namespace harness;
using ::testing::HasSubstr;

// Limits, stated up front. Times are printed figures against their goals; what is asserted on
// them is either a guard that no load reaches or a bound that load cannot break (load only
// delays what the daemon sends, it never adds to it).
constexpr double kSigtermGoalS = 2.0;    // SIGTERM to exit on an idle machine
constexpr double kSigtermUnitS = 5.0;    // TimeoutStopSec in systemd/stationd.service.in
constexpr double kSigtermGuardS = 30.0;  // what the test allows: a hang, not a slow host
constexpr int kWatchdogMin = 2;          // WATCHDOG=1 after READY=1 (interval 1 s), waited for
// At most this many WATCHDOG=1 a second (the interval asks for 1), over a span that contains
// every one counted, plus 2.
constexpr double kWatchdogMaxPerSecond = 2.0;

// A service manager's end of NOTIFY_SOCKET: every datagram with its arrival time and sender.
class NotifyListener {
 public:
  struct Message {
    Clock::time_point at;
    pid_t pid = 0;
    std::string text;
  };

  explicit NotifyListener(const std::string& path) : path_(path) {
    fd_ = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (fd_ < 0) throw std::runtime_error("socket: " + std::string(std::strerror(errno)));
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    std::snprintf(a.sun_path, sizeof a.sun_path, "%s", path.c_str());
    ::unlink(path.c_str());
    if (::bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
      throw std::runtime_error("bind " + path + ": " + std::strerror(errno));
    }
    const int one = 1;
    ::setsockopt(fd_, SOL_SOCKET, SO_PASSCRED, &one, sizeof one);  // the sender's pid
    thread_ = std::jthread([this](std::stop_token stop) { receive(stop); });
  }
  ~NotifyListener() {
    thread_.request_stop();
    thread_.join();
    ::close(fd_);
    ::unlink(path_.c_str());
  }

  std::vector<Message> messages() const {
    std::lock_guard lock(mutex_);
    return messages_;
  }
  // The first message holding the line `line` (e.g. "READY=1"), if any came.
  std::optional<Message> find(const std::string& line) const {
    for (const Message& m : messages()) {
      if (has_line(m.text, line)) return m;
    }
    return std::nullopt;
  }
  static bool has_line(const std::string& text, const std::string& line) {
    std::istringstream in(text);
    for (std::string l; std::getline(in, l);) {
      if (l == line || (line.back() == '=' && l.rfind(line, 0) == 0)) return true;
    }
    return false;
  }

 private:
  void receive(std::stop_token stop) {
    while (!stop.stop_requested()) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, 50) <= 0) continue;
      char buf[4096];
      iovec iov{buf, sizeof buf};
      alignas(cmsghdr) char control[CMSG_SPACE(sizeof(ucred))];
      msghdr msg{};
      msg.msg_iov = &iov;
      msg.msg_iovlen = 1;
      msg.msg_control = control;
      msg.msg_controllen = sizeof control;
      const ssize_t n = ::recvmsg(fd_, &msg, 0);
      if (n < 0) continue;
      Message m;
      m.at = Clock::now();
      m.text.assign(buf, static_cast<std::size_t>(n));
      for (cmsghdr* c = CMSG_FIRSTHDR(&msg); c; c = CMSG_NXTHDR(&msg, c)) {
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_CREDENTIALS) {
          ucred cred{};
          std::memcpy(&cred, CMSG_DATA(c), sizeof cred);
          m.pid = cred.pid;
        }
      }
      std::lock_guard lock(mutex_);
      messages_.push_back(std::move(m));
    }
  }

  std::string path_;
  int fd_ = -1;
  mutable std::mutex mutex_;
  std::vector<Message> messages_;
  std::jthread thread_;
};

// READY=1 once the PLC link answers, STATUS= with the state, WATCHDOG=1 at half of
// WATCHDOG_USEC, STOPPING=1 on SIGTERM, all from stationd's own pid.
TEST(StationdSignals, NotifiesReadyStatusWatchdogAndStopping) {
  TempDir dir;
  NotifyListener manager(dir.file("notify.sock"));
  // WATCHDOG_PID is left unset: the child's pid is not known before its exec (sd_watchdog_enabled
  // then takes the watchdog as meant for this process).
  Stationd s(dir, load_margins(),
             {"NOTIFY_SOCKET=" + dir.file("notify.sock"), "WATCHDOG_USEC=2000000"});
  const auto t_start = Clock::now();  // Before anything the daemon sends.
  s.start();
  ASSERT_TRUE(wait_until([&] { return manager.find("READY=1") || !s.running(); }, kStartTimeout))
      << s.log();
  ASSERT_TRUE(s.running()) << s.log();
  const NotifyListener::Message ready = *manager.find("READY=1");
  {
    // The PLC link is up when READY=1 is sent: the port answers and the station is online.
    ModbusTcp plc(s.port());
    const StatusBlock b = plc.block();
    EXPECT_TRUE(b.has(status::kOnline)) << hex16(b.word());
  }
  EXPECT_EQ(ready.pid, s.pid());
  EXPECT_TRUE(NotifyListener::has_line(ready.text, "STATUS=not-calibrated")) << ready.text;

  // The watchdog: WATCHDOG_USEC / 2 = 1 s. Waited for, not counted in a window of wall time, so
  // that a loaded host (which delays the pings) cannot fail it.
  const auto watchdogs_after_ready = [&] {
    int n = 0;
    for (const auto& m : manager.messages()) {
      n += NotifyListener::has_line(m.text, "WATCHDOG=1") && m.at >= ready.at;
    }
    return n;
  };
  ASSERT_TRUE(wait_until([&] { return watchdogs_after_ready() >= kWatchdogMin; }, kStepTimeout))
      << watchdogs_after_ready() << " WATCHDOG=1 after READY=1 in " << kStepTimeout.count() << " s";
  // Not far more often than asked: every one received so far was sent between t_start and now.
  const auto messages = manager.messages();
  const double span_s = std::chrono::duration<double>(Clock::now() - t_start).count();
  int watchdogs = 0;
  for (const auto& m : messages) {
    if (!NotifyListener::has_line(m.text, "WATCHDOG=1")) continue;
    ++watchdogs;
    EXPECT_EQ(m.pid, s.pid());
  }
  std::printf("[ figures  ] %d WATCHDOG=1 in the %.1f s since the start (%d after READY=1)\n",
              watchdogs, span_s, watchdogs_after_ready());
  EXPECT_LE(watchdogs, kWatchdogMaxPerSecond * span_s + 2) << "far more often than asked";

  // STATUS= follows the state: ready after a calibration, then the last result.
  ASSERT_TRUE(s.calibrate());
  const CommandResult m = s.stationctl("measure --part 3");
  ASSERT_EQ(m.status, 0) << describe(m);
  // The datagrams are sent before the reply, but the listener's thread may read them later.
  bool status_ready = false, status_result = false;
  wait_until(
      [&] {
        for (const auto& msg : manager.messages()) {
          std::istringstream in(msg.text);
          for (std::string line; std::getline(in, line);) {
            if (line == "STATUS=ready") status_ready = true;
            if (line.rfind("STATUS=ready; last 1: 101.", 0) == 0) status_result = true;
          }
        }
        return status_ready && status_result;
      },
      kStepTimeout);
  EXPECT_TRUE(status_ready);
  EXPECT_TRUE(status_result);

  const std::optional<int> st = s.stop(std::chrono::seconds(static_cast<int>(kSigtermGuardS)));
  ASSERT_TRUE(st && WIFEXITED(*st)) << wait_status_text(st);
  EXPECT_EQ(WEXITSTATUS(*st), 0);
  wait_until([&] { return manager.find("STOPPING=1").has_value(); }, kStepTimeout);
  const auto stopping = manager.find("STOPPING=1");
  ASSERT_TRUE(stopping.has_value());
  // Nothing claims readiness after STOPPING=1.
  for (const auto& msg : manager.messages()) {
    if (msg.at > stopping->at) {
      EXPECT_FALSE(NotifyListener::has_line(msg.text, "READY=1"));
    }
  }
}

// SIGTERM while the free run measures: stationd finishes the cycle, switches the laser off and
// exits 0 (about 2 s idle, the goal; the unit allows 5 s; the test guards against a hang at
// 30 s, since a loaded host stretches the cycle); every stored measurement is whole.
TEST(StationdSignals, SigtermDuringFreeRunLeavesTheLaserOffAndEveryResultWhole) {
  TempDir dir;
  const std::string laser_file = dir.file("laser");
  Stationd s(dir, load_margins({"laser.spec=sim:state_file=" + laser_file,
                                "measure.free_run_interval_ms=10"}));
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  ASSERT_TRUE(wait_until([&] { return s.status()["counters"]["measurements"] >= 5; }, kStepTimeout))
      << s.status().dump();
  // SIGTERM while the laser is on, in the middle of a capture cycle.
  ASSERT_TRUE(
      wait_until([&] { return read_text(laser_file).substr(0, 1) == "1"; }, kStepTimeout, 1ms))
      << "the laser never came on";
  double seconds = 0;
  const std::optional<int> st =
      s.stop(std::chrono::seconds(static_cast<int>(kSigtermGuardS)), &seconds);
  std::printf(
      "[ figures  ] SIGTERM to exit: %.2f s (goal %.0f s, the unit's TimeoutStopSec %.0f s, "
      "guard %.0f s)\n",
      seconds, kSigtermGoalS, kSigtermUnitS, kSigtermGuardS);
  ASSERT_TRUE(st && WIFEXITED(*st)) << wait_status_text(st);
  EXPECT_EQ(WEXITSTATUS(*st), 0);
  EXPECT_LT(seconds, kSigtermGuardS);
  EXPECT_EQ(read_text(laser_file).substr(0, 1), "0") << "the laser was left on";

  // Every record complete and consistent. A capture that timed out on a loaded machine may be
  // invalid, with its reason; the cycle SIGTERM came into (the last one) ran to its end.
  const json history = s.history_json();
  ASSERT_GE(history.size(), 5u);
  for (std::size_t i = 0; i < history.size(); ++i) {
    const json& h = history[i];
    SCOPED_TRACE(h.dump());
    EXPECT_EQ(h["measurement_id"], i + 1);
    EXPECT_FALSE(h["completed_at"].get<std::string>().empty());
    if (h["decision"] == "invalid" && i + 1 < history.size()) {
      EXPECT_FALSE(h["reason"].get<std::string>().empty());
      continue;
    }
    EXPECT_NE(h["decision"], "invalid");
    EXPECT_EQ(h["n_profiles"], 4);
    ASSERT_TRUE(h["diameter_mm"].is_number());
    EXPECT_NEAR(h["diameter_mm"].get<double>(), 101.417, 0.1);
  }
  // The log's last id is the store's.
  EXPECT_THAT(s.log(), HasSubstr(std::to_string(history.size()) + " is the last measurement id"));
}

// SIGKILL at increasing delays into `stationctl calibrate --force`: the calibration file is
// always one that loads (the old one or the new one), and a restarted stationd is calibrated.
TEST(StationdSignals, SigkillDuringCalibrationLeavesALoadableCalibration) {
  TempDir dir;
  Stationd s(dir, load_margins());
  ASSERT_TRUE(s.start_and_wait());
  const auto t0 = Clock::now();
  ASSERT_TRUE(s.calibrate());
  // The kills spread over one calibration as a fresh stationd takes it (target render included).
  const double calibrate_s = seconds_since(t0);
  std::printf("[ figures  ] one calibration: %.2f s\n", calibrate_s);
  ASSERT_NO_THROW(calib::load_calibration(s.calibration_file()));

  std::string summary;
  for (const double fraction : {0.1, 0.4, 0.7, 0.85, 1.0, 1.15}) {
    const double delay_s = std::max(0.2, fraction * calibrate_s);
    SCOPED_TRACE("kill " + std::to_string(delay_s) + " s into the calibration");
    const std::string before = read_text(s.calibration_file());
    {
      test_support::ChildProcess ctl(
          {stationctl_binary(), "calibrate", "--force", "--json", "--socket", s.socket()},
          dir.file("calibrate.log"));
      std::this_thread::sleep_for(std::chrono::duration<double>(delay_s));
      s.kill9();
    }
    const std::string after = read_text(s.calibration_file());
    EXPECT_NO_THROW(calib::load_calibration(s.calibration_file()));
    summary += " " + std::to_string(delay_s).substr(0, 4) +
               " s: " + (after == before ? "old" : "new") + ";";
    ASSERT_TRUE(s.start_and_wait());
    const json st = s.status();
    EXPECT_EQ(st["calibrated"], true) << st.dump();
    EXPECT_EQ(st["state"], "ready") << st.dump();
  }
  std::printf("[ figures  ] calibration file after each kill:%s\n", summary.c_str());
  int temp_files = 0;
  for (const auto& e : std::filesystem::directory_iterator(s.state_dir())) {
    if (e.path().filename().string().find(".tmp.") != std::string::npos) ++temp_files;
  }
  std::printf("[ figures  ] temporary calibration files left by the kills: %d\n", temp_files);
}

// SIGKILL right after the PLC saw result valid: the result is in the store, and the restarted
// station continues with the next id.
TEST(StationdSignals, SigkillAfterResultValidKeepsThatResult) {
  TempDir dir;
  Stationd s(dir, load_margins({"measure.profiles=1"}));
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  StatusBlock seen;
  {
    Plc plc(s.port());
    for (std::uint32_t part = 1; part <= 3; ++part) plc.cycle(7000 + part);
    plc.trigger(7004);
    seen = plc.wait_result();
    s.kill9();  // before the PLC acknowledges, as fast as the test can
  }
  const std::uint32_t n = seen.measurement_id();
  EXPECT_EQ(n, 4u);
  ASSERT_TRUE(s.start_and_wait());
  const json history = s.history_json();
  ASSERT_EQ(history.size(), 4u) << history.dump();
  const json& last = history.back();
  EXPECT_EQ(last["measurement_id"], n);
  EXPECT_EQ(last["part_id"], "7004");
  EXPECT_NEAR(last["diameter_mm"].get<double>() * 1000.0, seen.diameter_um(), 0.5001);
  EXPECT_EQ(s.status()["last_measurement_id"], n);

  Plc plc(s.port());
  const StatusBlock before = plc.modbus().block();
  EXPECT_EQ(before.measurement_id(), 0u) << "a restarted station shows no result yet";
  const StatusBlock next = plc.cycle(7005);
  EXPECT_EQ(next.measurement_id(), n + 1);
  EXPECT_EQ(next.part_id(), 7005u);
}

// SIGHUP applies a changed nominal diameter to the next result; a broken file keeps the running
// configuration, measurements go on, and the log says what is wrong where.
TEST(StationdSignals, SighupReloadsTheNominalAndKeepsItOnABrokenFile) {
  TempDir dir;
  Stationd s(dir, load_margins({"measure.profiles=1"}));
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  const auto measure = [&](const std::string& part) {
    const CommandResult m = s.stationctl("measure --json --part " + part);
    EXPECT_EQ(m.status, 0) << describe(m);
    return m.status == 0 ? json::parse(m.out) : json::object();
  };
  json r = measure("1");
  EXPECT_DOUBLE_EQ(r.value("nominal_mm", 0.0), 101.417);

  const std::string original = read_text(s.config_path());
  const std::string key = "nominal_mm = 101.417";
  ASSERT_NE(original.find(key), std::string::npos);
  std::string changed = original;
  changed.replace(changed.find(key), key.size(), "nominal_mm = 101.5");
  write_text(s.config_path(), changed);
  s.signal(SIGHUP);
  ASSERT_TRUE(s.wait_log("keys applied")) << s.log();
  r = measure("2");
  EXPECT_DOUBLE_EQ(r.value("nominal_mm", 0.0), 101.5);
  // 101.417 against 101.5 +- 0.05 is low.
  EXPECT_EQ(r.value("decision", ""), "fail-low") << r.dump();
  EXPECT_DOUBLE_EQ(s.status()["measure"]["nominal_mm"].get<double>(), 101.5);

  // A value of the wrong type on a known line.
  std::string broken = changed;
  broken.replace(broken.find("nominal_mm = 101.5"), std::string("nominal_mm = 101.5").size(),
                 "nominal_mm = \"big\"");
  write_text(s.config_path(), broken);
  std::size_t line = 1;
  for (std::size_t i = 0; i < broken.find("nominal_mm = \"big\""); ++i) line += broken[i] == '\n';
  s.signal(SIGHUP);
  ASSERT_TRUE(s.wait_log("kept the running configuration")) << s.log();
  const std::string log = s.log();
  EXPECT_THAT(log, HasSubstr(s.config_path() + ":" + std::to_string(line)));
  EXPECT_THAT(log, HasSubstr("measure.nominal_mm"));
  r = measure("3");
  EXPECT_DOUBLE_EQ(r.value("nominal_mm", 0.0), 101.5);
  EXPECT_EQ(r.value("measurement_id", 0), 3);
  // stationctl reload says the same and fails.
  const CommandResult reload = s.stationctl("reload");
  EXPECT_EQ(reload.status, 1) << describe(reload);
  EXPECT_THAT(reload.err, HasSubstr("kept the running configuration"));
  EXPECT_EQ(s.status()["state"], "ready");
}

}  // namespace
}  // namespace station::daemon
