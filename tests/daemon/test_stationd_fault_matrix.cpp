// The fault matrix of docs/operations.md: each fault a line sees, what the PLC sees of it (status
// bits, fault code), and how the station recovers. Rows covered elsewhere are named there; these
// are the rest: frame timeouts, stereo desyncs, the laser, 32 clients at once, a full disk, a
// locked or corrupt result database, SIGKILL during result commits, and the wall clock stepping.
#include <sched.h>
#include <sys/mount.h>
#include <sys/stat.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <latch>
#include <optional>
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

constexpr std::uint16_t kFaultCameraTimeout = 2, kFaultCaptureDesync = 3, kFaultLaser = 4,
                        kFaultResultStore = 5;
constexpr std::uint16_t kDecisionInvalid = 4;
// A measured part: pass, fail low or fail high (with one profile the sim part's 101.417 mm may
// come out a few micrometres past the tolerance of 0.05 mm).
bool measured(const StatusBlock& b) { return b.decision() >= 1 && b.decision() <= 3; }
// A fault that needs the PLC's clear must still be there after this long with nothing done.
constexpr auto kFaultHold = 1s;

std::size_t count_of(const std::string& text, const std::string& what) {
  std::size_t n = 0;
  for (auto at = text.find(what); at != std::string::npos; at = text.find(what, at + 1)) ++n;
  return n;
}

// ---- a PLC that goes through faults --------------------------------------------------------

// The handshake of docs/register-map.md with the faults a PLC program handles (its step 90): a
// fault seen while waiting for trigger ready is recorded, checked to hold until cleared, and then
// cleared with the clear fault bit.
class FaultPlc {
 public:
  explicit FaultPlc(Stationd& station) : station_(station), plc_(station.port()) {}

  ModbusTcp& modbus() { return plc_.modbus(); }
  const std::vector<StatusBlock>& faults() const { return faults_; }
  int clears() const { return clears_; }

  // Trigger enable and `part`, until trigger ready. Each fault on the way is recorded (its first
  // block); it must hold for kFaultHold, and is then cleared if `clear`, else this returns false.
  bool wait_ready(std::uint32_t part, bool clear = true) {
    plc_.write_control(control::kEnable, part);
    const auto deadline = Clock::now() + 3 * kStepTimeout;
    bool cleared = false;
    for (;;) {
      const StatusBlock b = modbus().block();
      if (b.has(status::kTriggerReady)) return true;
      if (b.has(status::kFault)) {
        // A fault must hold until it is cleared: that is checked where it is first seen. Once a
        // clear went out, a fault still shown may be one that stayed or one whose end a loaded
        // station has not shown yet; either way it is cleared again, not judged by the clock.
        if (!cleared) {
          faults_.push_back(b);
          SCOPED_TRACE("fault " + std::to_string(b.fault_code()) +
                       " seen waiting for trigger ready, part " + std::to_string(part));
          expect_fault_holds(b.fault_code());
        }
        if (!clear) return false;
        clear_fault(part);
        cleared = true;
      }
      if (Clock::now() > deadline) {
        throw std::runtime_error("no trigger ready within " +
                                 std::to_string(3 * kStepTimeout.count()) + " s (status word " +
                                 hex16(b.word()) + ", fault code " +
                                 std::to_string(b.fault_code()) + ")");
      }
      std::this_thread::sleep_for(5ms);
    }
  }

  // The fault bit with `code` and no trigger ready, for kFaultHold of polling.
  void expect_fault_holds(std::uint16_t code) {
    const auto until = Clock::now() + kFaultHold;
    while (Clock::now() < until) {
      const StatusBlock b = modbus().block();
      if (!b.has(status::kFault)) {
        ADD_FAILURE() << "the fault went by itself: " << hex16(b.word())
                      << "; the station's status: " << station_.status().dump();
        return;
      }
      EXPECT_EQ(b.fault_code(), code);
      EXPECT_FALSE(b.has(status::kTriggerReady)) << hex16(b.word());
      EXPECT_TRUE(b.has(status::kOnline)) << hex16(b.word());
      std::this_thread::sleep_for(20ms);
    }
  }

  // A rising edge of clear fault, then the bit back to 0; returns once the station loop has taken
  // it (its log says so) and either ended the fault or kept it, so that a fault seen after this is
  // one that stayed, not one that was about to go.
  void clear_fault(std::uint32_t part) {
    plc_.write_control(control::kEnable | control::kClearFault, part);
    plc_.write_control(control::kEnable, part);
    ++clears_;
    EXPECT_TRUE(wait_until(
        [&] {
          return count_of(station_.log(), "clear fault requested") >=
                 static_cast<std::size_t>(clears_);
        },
        kStepTimeout))
        << "the clear fault edge was not taken";
    // Taken; the state follows in the same step of the loop. A second is only the guard.
    wait_until([&] { return !modbus().block().has(status::kFault); }, 1s, 5ms);
  }

  // Trigger (after wait_ready), then the block once the station is done with it: busy off and
  // result valid on, or the fault bit on without a result (a result that could not be stored).
  // Acknowledged either way.
  StatusBlock trigger(std::uint32_t part) {
    plc_.write_control(control::kEnable | control::kTrigger, part);
    const StatusBlock b = plc_.wait(
        [](const StatusBlock& s) {
          return !s.has(status::kBusy) && (s.has(status::kResultValid) || s.has(status::kFault));
        },
        "result valid or a fault", kStepTimeout, false);
    plc_.write_control(control::kEnable | control::kResultAck, part);
    plc_.wait(
        [](const StatusBlock& s) {
          return !s.has(status::kResultValid) && !s.has(status::kTriggerAck);
        },
        "result valid and trigger ack off after the ack", kStepTimeout, false);
    plc_.write_control(control::kEnable, part);
    return b;
  }

 private:
  Stationd& station_;
  Plc plc_;
  std::vector<StatusBlock> faults_;
  int clears_ = 0;
};

// Cycles until three valid results came after the first fault: the results' blocks in order,
// and how many results came before the fault.
struct FaultRun {
  std::vector<StatusBlock> results;
  std::size_t results_before_fault = 0;
};
FaultRun cycle_through_a_fault(FaultPlc& plc, std::uint32_t max_cycles) {
  FaultRun run;
  int valid_after_fault = 0;
  for (std::uint32_t part = 1; valid_after_fault < 3; ++part) {
    if (part > max_cycles) {
      ADD_FAILURE() << "no fault and recovery in " << max_cycles << " cycles";
      break;
    }
    const bool faulted = !plc.faults().empty();
    plc.wait_ready(part);
    if (!faulted && !plc.faults().empty()) run.results_before_fault = run.results.size();
    run.results.push_back(plc.trigger(part));
    if (!plc.faults().empty() && measured(run.results.back())) {
      ++valid_after_fault;
    }
  }
  return run;
}

// What a capture fault repeated until the station gives up looks like on the PLC side: one fault
// of `code`, cleared once; the three measurements before it, which could not be captured,
// published as invalid (results, not silence) and every other one measured; ids and part ids
// without a gap.
void expect_one_capture_fault(Stationd& s, const FaultPlc& plc, const FaultRun& run,
                              std::uint16_t code) {
  const std::vector<StatusBlock>& results = run.results;
  ASSERT_EQ(plc.faults().size(), 1u) << s.log();
  const StatusBlock& fault = plc.faults().front();
  EXPECT_EQ(fault.fault_code(), code);
  EXPECT_TRUE(fault.has(status::kOnline | status::kCalibrated)) << hex16(fault.word());
  EXPECT_EQ(plc.clears(), 1);
  std::vector<std::size_t> invalid;
  for (std::size_t i = 0; i < results.size(); ++i) {
    SCOPED_TRACE("cycle " + std::to_string(i + 1));
    EXPECT_EQ(results[i].measurement_id(), i + 1);
    EXPECT_EQ(results[i].part_id(), i + 1);
    EXPECT_TRUE(results[i].has(status::kResultValid)) << hex16(results[i].word());
    if (results[i].decision() == kDecisionInvalid) {
      invalid.push_back(i);
      EXPECT_EQ(results[i].diameter_um(), kInvalidInt32);
    } else {
      EXPECT_TRUE(measured(results[i])) << results[i].decision();
    }
  }
  ASSERT_EQ(invalid.size(), 3u);
  EXPECT_EQ(invalid[0] + 3, run.results_before_fault) << "the three right before the fault";
  EXPECT_EQ(invalid[2], invalid[0] + 2) << "the three invalid results come in a row";
  const json st = s.status();
  EXPECT_EQ(st["state"], "ready");
  EXPECT_EQ(st["counters"]["capture_failures"], 3);
  EXPECT_EQ(st["plc"]["fault_clears"], 1);
  EXPECT_EQ(s.history_json().size(), results.size());
}

// ---- a file system of the test's own ------------------------------------------------------

// A tmpfs mounted at `dir` in a mount namespace of the calling thread's own (unshare(2) with
// CLONE_NEWNS, propagation private): stationd, started from this thread, sees it; the host never
// does, and it goes away with the test process even if the test dies. fill() takes all its space.
class PrivateTmpfs {
 public:
  PrivateTmpfs(const std::string& dir, const std::string& size) : dir_(dir) {
    std::filesystem::create_directories(dir);
    if (::unshare(CLONE_NEWNS) != 0) {
      why_ = std::string("unshare(CLONE_NEWNS): ") + std::strerror(errno) + " (needs root)";
      return;
    }
    if (::mount(nullptr, "/", nullptr, MS_REC | MS_PRIVATE, nullptr) != 0) {
      why_ = std::string("making / private in the new mount namespace: ") + std::strerror(errno);
      return;
    }
    const std::string options = "size=" + size + ",mode=0755";
    if (::mount("tmpfs", dir.c_str(), "tmpfs", MS_NOSUID | MS_NODEV, options.c_str()) != 0) {
      why_ = "mount -t tmpfs -o " + options + " tmpfs " + dir + ": " + std::strerror(errno);
      return;
    }
    mounted_ = true;
  }
  ~PrivateTmpfs() {
    if (mounted_) ::umount2(dir_.c_str(), MNT_DETACH);
  }
  PrivateTmpfs(const PrivateTmpfs&) = delete;
  PrivateTmpfs& operator=(const PrivateTmpfs&) = delete;

  bool mounted() const { return mounted_; }
  const std::string& why_not() const { return why_; }
  std::string filler() const { return dir_ + "/filler"; }

  // Appends to the filler file until the file system says ENOSPC; the bytes written.
  std::size_t fill() {
    FILE* f = std::fopen(filler().c_str(), "ab");
    if (!f) {
      ADD_FAILURE() << "cannot open " << filler() << ": " << std::strerror(errno);
      return 0;
    }
    std::setvbuf(f, nullptr, _IONBF, 0);
    const std::vector<char> block(4096, 'x');
    std::size_t written = 0;
    for (;;) {
      const std::size_t n = std::fwrite(block.data(), 1, block.size(), f);
      written += n;
      if (n < block.size()) break;
    }
    EXPECT_EQ(errno, ENOSPC) << std::strerror(errno);
    std::fclose(f);
    return written;
  }
  void free_space() { std::filesystem::remove(filler()); }

 private:
  std::string dir_, why_;
  bool mounted_ = false;
};

// ---- rows 2 and 3: frame timeouts and stereo desyncs --------------------------------------

// A station whose left camera meets `fault` (a sim camera fault, docs/simulator.md) at frame 20
// and at frames 40 to `last`, cycled through it by a PLC: one capture fault `code`, cleared, and
// at least ten failed attempts in the log (`per_attempt`), then `fault_line`. cameras.max_skew_us
// is wide, so that only the injected faults fail a capture on a loaded machine (a pair 10 ms
// apart is a desync under the default limit).
void cycle_through_injected_faults(const std::string& fault, int last,
                                   std::vector<std::string> sets, std::uint16_t code,
                                   const std::string& per_attempt, const std::string& fault_line) {
  TempDir dir;
  std::string faults = fault + "@20";
  for (int frame = 40; frame <= last; ++frame) faults += "," + fault + "@" + std::to_string(frame);
  sets.push_back("cameras.left_options.faults=" + faults);
  sets.push_back("cameras.max_skew_us=2000000");
  sets.push_back("measure.profiles=1");
  Stationd s(dir, sets);
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  FaultPlc plc(s);
  expect_one_capture_fault(s, plc, cycle_through_a_fault(plc, 60), code);
  const std::string log = s.log();
  EXPECT_GE(count_of(log, per_attempt), 10u) << log;
  EXPECT_THAT(log, HasSubstr(fault_line));
}

// One frame that never arrives (stall@20) costs one retry and the measurement is good. Nine in a
// row (stall@40..48) fail three measurements of three attempts each: they are published as
// invalid, and the station goes to fault 2 (camera-timeout) without trigger ready, which holds
// until the PLC clears it; then the next measurements are good, and the ids have no gap.
TEST(StationdFaultMatrix, FrameTimeoutsAreRetriedThenFaultTwoHoldsUntilCleared) {
  // One attempt per stalled frame: the single one retried, the nine in three measurements.
  cycle_through_injected_faults("stall", 48, {"cameras.grab_timeout_ms=1000"}, kFaultCameraTimeout,
                                "no frame within 1000 ms",
                                "fault camera-timeout (code 2): 3 measurements in a row");
}

// The same with the left camera's frame counter skipping ids (desync@20, desync@40..58): each
// failed attempt meets two skips (the pair and the resynchronisation), so the nineteen fail
// three measurements of three attempts and end in fault 3 (capture-desync).
TEST(StationdFaultMatrix, StereoDesyncsAreRetriedThenFaultThreeHoldsUntilCleared) {
  cycle_through_injected_faults("desync", 58, {}, kFaultCaptureDesync,
                                "are not from the same trigger",
                                "fault capture-desync (code 3): 3 measurements in a row");
}

// ---- row 4: the laser ----------------------------------------------------------------------

// The sim laser mirrors its state into a file (docs/simulator.md); on a full file system, with
// that file emptied, the laser cannot be switched: the measurement in progress is published as
// invalid and the station goes to fault 4 (laser) at once. A clear while the laser still fails
// keeps the fault; with the laser working again a clear ends it and the next results are good.
TEST(StationdFaultMatrix, ALaserThatCannotBeSwitchedIsFaultFourUntilItWorksAndIsCleared) {
  TempDir dir;
  const std::string disk_dir = dir.file("laser-disk");
  PrivateTmpfs disk(disk_dir, "256k");
  if (!disk.mounted()) GTEST_SKIP() << "no tmpfs of the test's own: " << disk.why_not();
  const std::string laser_file = disk_dir + "/laser";
  Stationd s(dir, {"laser.spec=sim:state_file=" + laser_file, "measure.profiles=1"});
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  FaultPlc plc(s);
  std::vector<StatusBlock> results;
  for (std::uint32_t part = 1; part <= 2; ++part) {
    ASSERT_TRUE(plc.wait_ready(part));
    results.push_back(plc.trigger(part));
    EXPECT_TRUE(measured(results.back()));
  }
  // The station is idle (the laser off, nothing written): empty the state file, take the space.
  std::filesystem::resize_file(laser_file, 0);
  disk.fill();

  ASSERT_TRUE(plc.wait_ready(3));
  results.push_back(plc.trigger(3));
  EXPECT_EQ(results.back().decision(), kDecisionInvalid);
  EXPECT_EQ(results.back().diameter_um(), kInvalidInt32);
  ASSERT_FALSE(plc.wait_ready(4, false));  // the fault, held
  ASSERT_EQ(plc.faults().size(), 1u);
  EXPECT_EQ(plc.faults()[0].fault_code(), kFaultLaser);
  json st = s.status();
  EXPECT_EQ(st["fault"]["name"], "laser");
  EXPECT_THAT(st["fault"]["message"].get<std::string>(), HasSubstr(laser_file));
  EXPECT_THAT(st["fault"]["message"].get<std::string>(), HasSubstr("No space left on device"));
  // Cleared while the laser still fails: the fault stays.
  plc.clear_fault(4);
  plc.expect_fault_holds(kFaultLaser);
  EXPECT_EQ(s.status()["state"], "fault");

  disk.free_space();
  ASSERT_TRUE(plc.wait_ready(4));  // records the fault again, holds it, clears it
  EXPECT_EQ(plc.clears(), 2);
  for (std::uint32_t part = 4; part <= 5; ++part) {
    if (part > 4) {
      ASSERT_TRUE(plc.wait_ready(part));
    }
    results.push_back(plc.trigger(part));
    EXPECT_TRUE(measured(results.back()));
  }
  for (std::size_t i = 0; i < results.size(); ++i) {
    EXPECT_EQ(results[i].measurement_id(), i + 1);
  }
  EXPECT_EQ(read_text(laser_file).substr(0, 1), "0") << "the laser was left on";
  EXPECT_EQ(s.status()["state"], "ready");
  EXPECT_THAT(s.log(), HasSubstr("fault laser (code 4)"));
}

// A laser that cannot be opened at start (its sim state file a link to /dev/full, where every
// write fails with ENOSPC): stationd comes up in fault 4 (laser), not in a camera's fault, and
// opens its devices again every 2 s; once the link points to a file it can write, the fault ends
// by itself and the station measures.
TEST(StationdFaultMatrix, ALaserThatCannotBeOpenedAtStartIsFaultFourUntilItOpens) {
  TempDir dir;
  const std::string link = dir.file("laser-link");
  std::filesystem::create_symlink("/dev/full", link);
  Stationd s(dir, {"laser.spec=sim:state_file=" + link, "measure.profiles=1"});
  ASSERT_TRUE(s.start_and_wait());
  json st = s.status();
  EXPECT_EQ(st["state"], "fault") << st.dump();
  EXPECT_EQ(st["fault"]["name"], "laser") << st.dump();
  EXPECT_THAT(st["fault"]["message"].get<std::string>(), HasSubstr(link));
  {
    FaultPlc plc(s);
    ASSERT_FALSE(plc.wait_ready(1, false));
    EXPECT_EQ(plc.faults().front().fault_code(), kFaultLaser);
  }
  std::filesystem::remove(link);
  std::filesystem::create_symlink(dir.file("laser-state"), link);
  ASSERT_TRUE(wait_until([&] { return s.status()["state"] != "fault"; }, kStepTimeout))
      << s.status().dump();
  ASSERT_TRUE(s.calibrate());
  FaultPlc plc(s);
  ASSERT_TRUE(plc.wait_ready(1));
  EXPECT_TRUE(measured(plc.trigger(1)));
  EXPECT_TRUE(plc.faults().empty());
  EXPECT_EQ(read_text(dir.file("laser-state")).substr(0, 1), "0") << "the laser was left on";
}

// ---- row 6: 32 clients at once --------------------------------------------------------------

// FC 3 of 100..117 with transaction id `transaction`, unit 1.
std::vector<std::uint8_t> read_status_request(std::uint16_t transaction) {
  return {static_cast<std::uint8_t>(transaction >> 8),
          static_cast<std::uint8_t>(transaction & 0xFF),
          0,
          0,
          0,
          6,
          1,
          0x03,
          0x00,
          100,
          0x00,
          18};
}
constexpr std::size_t kStatusReplyBytes = 9 + 36;

// 32 PLCs connect together (plc.max_clients = 8) and each asks for 100..117: 8 are answered,
// the other 24 are accepted and closed at once without a reply, and counted; the 8 go on being
// answered, and once they leave, new clients are served.
TEST(StationdFaultMatrix, ThirtyTwoClientsAtOnceEightAreServedAndTwentyFourClosed) {
  TempDir dir;
  Stationd s(dir);
  ASSERT_TRUE(s.start_and_wait());
  constexpr int kClients = 32, kServed = 8, kReads = 50;
  const int refused_before = s.status()["modbus"]["clients_refused"].get<int>();

  std::vector<std::unique_ptr<RawTcp>> clients(kClients);
  std::vector<int> answered(kClients, 0), first_reply(kClients, 0);
  std::latch connected(kClients), all_first_replies(kClients);
  {
    std::vector<std::jthread> threads;
    for (int i = 0; i < kClients; ++i) {
      threads.emplace_back([&, i] {
        const auto k = static_cast<std::size_t>(i);
        try {
          clients[k] = std::make_unique<RawTcp>(s.port());
        } catch (const std::exception&) {
        }
        connected.arrive_and_wait();  // all 32 connected before any asks
        if (clients[k]) {
          // A refused connection may be closed before the request goes: the receive sees that.
          clients[k]->send(read_status_request(static_cast<std::uint16_t>(i)));
          const auto reply = clients[k]->receive(kStatusReplyBytes, kStepTimeout);
          first_reply[k] = reply.size() == kStatusReplyBytes && reply[1] == i ? 1 : 0;
        }
        all_first_replies.arrive_and_wait();  // the refused ones are closed by now
        if (!first_reply[k]) return;
        for (int r = 0; r < kReads; ++r) {
          const auto t = static_cast<std::uint16_t>(1000 + r);
          if (!clients[k]->send(read_status_request(t))) break;
          const auto reply = clients[k]->receive(kStatusReplyBytes, kStepTimeout);
          if (reply.size() == kStatusReplyBytes && reply[1] == (t & 0xFF) && (reply[10] & 0x01)) {
            ++answered[k];
          }
        }
      });
    }
  }
  int served = 0, closed = 0, connect_failures = 0;
  for (int i = 0; i < kClients; ++i) {
    const auto k = static_cast<std::size_t>(i);
    if (!clients[k]) {
      ++connect_failures;
    } else if (first_reply[k]) {
      ++served;
      EXPECT_EQ(answered[k], kReads) << "client " << i << " stopped being served";
    } else {
      ++closed;
      EXPECT_TRUE(clients[k]->closed()) << "client " << i << " neither answered nor closed";
    }
  }
  EXPECT_EQ(connect_failures, 0);
  EXPECT_EQ(served, kServed);
  EXPECT_EQ(closed, kClients - kServed);
  json st = s.status();
  EXPECT_EQ(st["modbus"]["clients"], kServed) << st["modbus"].dump();
  EXPECT_EQ(st["modbus"]["clients_refused"].get<int>() - refused_before, kClients - kServed);
  EXPECT_THAT(s.log(), HasSubstr("plc: "));  // the refusals are logged

  clients.clear();
  ASSERT_TRUE(wait_until([&] { return s.status()["modbus"]["clients"] == 0; }, kStepTimeout));
  std::vector<std::unique_ptr<ModbusTcp>> next;
  for (int i = 0; i < kServed; ++i) next.push_back(std::make_unique<ModbusTcp>(s.port()));
  for (auto& c : next) EXPECT_TRUE(c->block().has(status::kOnline));
  EXPECT_TRUE(s.running());
}

// ---- row 8: connections that send nothing --------------------------------------------------

// A client that opens connections and sends nothing holds the slots it took: with a PLC already
// connected and seven silent ones (plc.max_clients = 8), a PLC that connects now is closed at
// once without a reply. The idle timeout (3 s here) closes the silent ones, the connected PLC is
// answered all along, and a new one is served again.
TEST(StationdFaultMatrix, SilentConnectionsHoldSlotsUntilTheIdleTimeoutClosesThem) {
  TempDir dir;
  Stationd s(dir, {"plc.idle_timeout_s=3"});
  ASSERT_TRUE(s.start_and_wait());
  ModbusTcp plc(s.port());
  ASSERT_TRUE(plc.read_holding(100, 1).has_value()) << plc.error();
  std::vector<std::unique_ptr<RawTcp>> silent;
  for (int i = 0; i < 7; ++i) silent.push_back(std::make_unique<RawTcp>(s.port()));
  ASSERT_TRUE(wait_until([&] { return s.status()["modbus"]["clients"] == 8; }, kStepTimeout))
      << s.status()["modbus"].dump();
  {
    RawTcp late(s.port());
    EXPECT_TRUE(late.send(read_status_request(1)));
    EXPECT_TRUE(late.receive(kStatusReplyBytes, kStepTimeout).empty());
    EXPECT_TRUE(late.closed());
  }
  // The connected PLC polls every 100 ms until the silent ones are gone.
  int reads = 0, answered = 0;
  const bool closed = wait_until(
      [&] {
        ++reads;
        answered += plc.read_holding(100, 18).has_value();
        return s.status()["modbus"]["idle_closed"] == 7;
      },
      kStepTimeout, 100ms);
  EXPECT_TRUE(closed) << s.status()["modbus"].dump();
  EXPECT_EQ(answered, reads);
  for (auto& c : silent) {
    c->receive(1, kStepTimeout);
    EXPECT_TRUE(c->closed());
  }
  ModbusTcp next(s.port());
  EXPECT_TRUE(next.block().has(status::kOnline));
  EXPECT_TRUE(plc.read_holding(100, 18).has_value()) << plc.error();
}

// ---- row 12: SIGKILL during result commits --------------------------------------------------

// stationd measuring in free run (10 ms apart) is killed with SIGKILL at five moments: each time
// the database passes SQLite's integrity check, holds ids 1..n without a gap, and the restarted
// station continues at n + 1.
TEST(StationdFaultMatrix, SigkillDuringResultCommitsLeavesAWholeStoreAndIdsContinue) {
  TempDir dir;
  Stationd s(dir, {"measure.profiles=1", "measure.free_run_interval_ms=10"});
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  std::uint64_t last = 0;
  for (int round = 1; round <= 5; ++round) {
    SCOPED_TRACE("round " + std::to_string(round));
    // A few more results than last time, then the kill in the middle of the next ones.
    ASSERT_TRUE(wait_until(
        [&] { return s.status()["last_measurement_id"].get<std::uint64_t>() >= last + 2; },
        kStepTimeout))
        << s.log();
    std::this_thread::sleep_for(std::chrono::milliseconds(7 * round));
    s.kill9();
    const CommandResult check =
        run_command("sqlite3 " + shell_quote(s.database()) + " 'PRAGMA integrity_check'");
    EXPECT_EQ(check.status, 0) << describe(check);
    EXPECT_EQ(check.out, "ok\n");
    const json history = s.history_json();
    ASSERT_FALSE(history.empty());
    for (std::size_t i = 0; i < history.size(); ++i) {
      ASSERT_EQ(history[i]["measurement_id"], i + 1) << history[i].dump();
    }
    EXPECT_GE(history.size(), last + 2);
    last = history.size();
    ASSERT_TRUE(s.start_and_wait());
    // Free run goes on at once after the restart, so the station may already be past `last`;
    // that it went on at last + 1 is the next round's gap-free history (and the end's check).
    EXPECT_GE(s.status()["last_measurement_id"].get<std::uint64_t>(), last);
  }
  ASSERT_TRUE(
      wait_until([&] { return s.status()["last_measurement_id"].get<std::uint64_t>() >= last + 1; },
                 kStepTimeout));
  const json history = s.history_json();
  ASSERT_GT(history.size(), last);
  EXPECT_EQ(history[last]["measurement_id"], last + 1);
}

// ---- row 13: a full disk -------------------------------------------------------------------

// The calibration file and the result database on a small tmpfs of the test's own, which then
// fills up. A calibration save fails with the reason, nothing is replaced and the old
// calibration stays loaded; a result that cannot be committed is not published: the PLC sees
// fault 5 (result-store) without result valid, and the fault holds until cleared. With space
// back, a clear ends it, the next result takes the next id, and nothing stored before is lost.
TEST(StationdFaultMatrix, AFullDiskKeepsTheOldCalibrationAndFaultsFiveUntilSpaceIsBack) {
  TempDir dir;
  const std::string disk_dir = dir.file("disk");
  PrivateTmpfs disk(disk_dir, "2m");
  if (!disk.mounted()) GTEST_SKIP() << "no tmpfs of the test's own: " << disk.why_not();
  const std::string calibration = disk_dir + "/calibration.yaml";
  const std::string database = disk_dir + "/results.db";
  Stationd s(dir, {"calibration.file=" + calibration, "results.database=" + database,
                   "measure.profiles=1"});
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  const std::string first_calibration = read_text(calibration);
  const std::string created = s.status()["calibration"]["created"];
  FaultPlc plc(s);
  for (std::uint32_t part = 1; part <= 3; ++part) {
    ASSERT_TRUE(plc.wait_ready(part));
    EXPECT_TRUE(measured(plc.trigger(part)));
  }

  disk.fill();
  // A calibration on the full disk: refused with the reason, the old one in place and loaded.
  const CommandResult c = s.stationctl("calibrate --json --force");
  EXPECT_NE(c.status, 0) << describe(c);
  EXPECT_THAT(c.out + c.err, HasSubstr("nothing saved"));
  EXPECT_THAT(c.out + c.err, HasSubstr("No space left on device"));
  EXPECT_THAT(c.out + c.err, HasSubstr(calibration));
  EXPECT_EQ(read_text(calibration), first_calibration);
  EXPECT_NO_THROW(calib::load_calibration(calibration));
  json st = s.status();
  EXPECT_EQ(st["state"], "ready");
  EXPECT_EQ(st["calibrated"], true);
  EXPECT_EQ(st["calibration"]["created"], created);
  for (const auto& e : std::filesystem::directory_iterator(disk_dir)) {
    EXPECT_EQ(e.path().filename().string().find(".tmp."), std::string::npos)
        << "a temporary file left on the full disk: " << e.path();
  }

  // A measurement on the full disk: not stored, so not published.
  ASSERT_TRUE(plc.wait_ready(4));
  const StatusBlock failed = plc.trigger(4);
  EXPECT_TRUE(failed.has(status::kFault)) << hex16(failed.word());
  EXPECT_FALSE(failed.has(status::kResultValid)) << hex16(failed.word());
  EXPECT_EQ(failed.fault_code(), kFaultResultStore);
  EXPECT_EQ(failed.measurement_id(), 3u) << "the registers still hold the last stored result";
  ASSERT_FALSE(plc.wait_ready(5, false));  // the fault, held
  st = s.status();
  EXPECT_EQ(st["fault"]["name"], "result-store");
  EXPECT_THAT(st["fault"]["message"].get<std::string>(), HasSubstr(database));
  EXPECT_THAT(st["fault"]["message"].get<std::string>(), HasSubstr("free space"));
  EXPECT_EQ(st["last_measurement_id"], 3);

  disk.free_space();
  ASSERT_TRUE(plc.wait_ready(5));  // records the fault again, holds it, clears it
  const StatusBlock next = plc.trigger(5);
  EXPECT_TRUE(measured(next));
  EXPECT_EQ(next.measurement_id(), 4u);
  EXPECT_EQ(next.part_id(), 5u);
  const json history =
      json::parse(run_command(shell_quote(stationctl_binary()) + " history --json --database " +
                              shell_quote(database))
                      .out);
  ASSERT_EQ(history.size(), 4u) << history.dump();
  const std::vector<std::string> parts = {"1", "2", "3", "5"};
  for (std::size_t i = 0; i < history.size(); ++i) {
    EXPECT_EQ(history[i]["measurement_id"], i + 1);
    EXPECT_EQ(history[i]["part_id"], parts[i]);
  }
  // And a calibration saves again.
  ASSERT_TRUE(s.calibrate("--force"));
  EXPECT_NE(read_text(calibration), first_calibration);
  EXPECT_NO_THROW(calib::load_calibration(calibration));
}

// ---- row 14: a locked or corrupt result database -------------------------------------------

// Another process holds SQLite's write lock (BEGIN EXCLUSIVE) on the result database until it is
// killed: stationd starts on it all the same (WAL readers are not blocked), and a result it cannot
// commit within the 5 s busy timeout gives fault 5 without result valid; with the lock gone, a
// clear ends it and the ids go on. The same while running.
TEST(StationdFaultMatrix, ALockedResultDatabaseFaultsFiveUntilTheLockIsGoneAndCleared) {
  TempDir dir;
  Stationd s(dir, {"measure.profiles=1"});
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  auto lock_database = [&](const std::string& name) {
    const std::string log = dir.file(name + ".log");
    auto locker = std::make_unique<test_support::ChildProcess>(
        std::vector<std::string>{kPython, "-c",
                                 "import sqlite3, sys, time\n"
                                 "c = sqlite3.connect(sys.argv[1], isolation_level=None)\n"
                                 "c.execute('BEGIN EXCLUSIVE')\n"
                                 "print('locked', flush=True)\n"
                                 "time.sleep(600)\n",
                                 s.database()},
        log);
    EXPECT_TRUE(wait_until([&] { return read_text(log).find("locked") != std::string::npos; },
                           kStepTimeout))
        << read_text(log);
    return locker;
  };
  std::uint32_t part = 0;
  std::uint32_t id = 0;
  const auto one_good_cycle = [&](FaultPlc& plc) {
    ++part;
    ASSERT_TRUE(plc.wait_ready(part));
    const StatusBlock b = plc.trigger(part);
    EXPECT_TRUE(measured(b));
    EXPECT_EQ(b.measurement_id(), ++id);
  };
  const auto locked_cycle = [&](FaultPlc& plc) {
    ++part;
    ASSERT_TRUE(plc.wait_ready(part));
    const StatusBlock b = plc.trigger(part);
    EXPECT_TRUE(b.has(status::kFault)) << hex16(b.word());
    EXPECT_FALSE(b.has(status::kResultValid)) << hex16(b.word());
    EXPECT_EQ(b.fault_code(), kFaultResultStore);
    const json st = s.status();
    EXPECT_THAT(st["fault"]["message"].get<std::string>(), HasSubstr(s.database()));
    EXPECT_THAT(st["fault"]["message"].get<std::string>(), HasSubstr("held a lock"));
  };
  {
    FaultPlc plc(s);
    one_good_cycle(plc);
    auto locker = lock_database("lock-running");
    locked_cycle(plc);
    EXPECT_FALSE(plc.wait_ready(part + 1, false));  // held while locked
    locker->kill(SIGKILL, 10s);
    one_good_cycle(plc);  // clears it first
    EXPECT_EQ(plc.clears(), 1);
  }
  // Locked when stationd starts.
  s.stop(10s);
  {
    auto locker = lock_database("lock-start");
    ASSERT_TRUE(s.start_and_wait());
    EXPECT_EQ(s.status()["state"], "ready");
    EXPECT_EQ(s.status()["last_measurement_id"], id);
    FaultPlc plc(s);
    locked_cycle(plc);
    locker->kill(SIGKILL, 10s);
    one_good_cycle(plc);
  }
  const json history = s.history_json();
  ASSERT_EQ(history.size(), id);
  for (std::size_t i = 0; i < history.size(); ++i) EXPECT_EQ(history[i]["measurement_id"], i + 1);
}

// A result database that is not one (overwritten by something else) at start: stationd does not
// start, and says which file and what to do; moved away, a new store is made.
TEST(StationdFaultMatrix, ACorruptResultDatabaseAtStartStopsStationdNamingTheFileAndTheFix) {
  TempDir dir;
  Stationd s(dir, {"measure.profiles=1"});
  std::filesystem::create_directories(s.state_dir());
  std::string garbage(8192, '\0');
  for (std::size_t i = 0; i < garbage.size(); ++i) garbage[i] = static_cast<char>(i * 7 + 3);
  write_text(s.database(), garbage);
  s.start();
  ASSERT_TRUE(wait_until([&] { return !s.running(); }, kStartTimeout)) << s.log();
  const std::optional<int> st = s.stop(10s);
  ASSERT_TRUE(st && WIFEXITED(*st)) << wait_status_text(st);
  EXPECT_EQ(WEXITSTATUS(*st), 1) << s.log();
  const std::string log = s.log();
  EXPECT_THAT(log, HasSubstr(s.database()));
  EXPECT_THAT(log, HasSubstr("is not a result database"));
  EXPECT_THAT(log, HasSubstr("move it away or set results.database to another file"));
  EXPECT_EQ(read_text(s.database()), garbage) << "the file was changed";

  std::filesystem::rename(s.database(), s.database() + ".corrupt");
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  const CommandResult m = s.stationctl("measure --json --part 1");
  ASSERT_EQ(m.status, 0) << describe(m);
  EXPECT_EQ(json::parse(m.out)["measurement_id"], 1);
}

// Another program writes over the result database while stationd runs. SQLite's page cache would
// hide it (in WAL mode it is kept while the WAL is unchanged) and results would be reported
// stored that nobody can read; stationd reads the file's header before each commit instead: the
// result is not published, the PLC sees fault 5 without result valid, and the status names the
// file and what to do. A clear does not bring the file back: the next result faults again.
TEST(StationdFaultMatrix, AResultDatabaseOverwrittenWhileRunningIsFaultFiveAndNothingIsReported) {
  TempDir dir;
  Stationd s(dir, {"measure.profiles=1"});
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  FaultPlc plc(s);
  ASSERT_TRUE(plc.wait_ready(1));
  EXPECT_TRUE(measured(plc.trigger(1)));
  {
    std::fstream f(s.database(), std::ios::in | std::ios::out | std::ios::binary);
    ASSERT_TRUE(f.is_open());
    const std::string garbage(16384, '\x5A');
    f.write(garbage.data(), static_cast<std::streamsize>(garbage.size()));
  }
  for (std::uint32_t part = 2; part <= 3; ++part) {
    SCOPED_TRACE("part " + std::to_string(part));
    ASSERT_TRUE(plc.wait_ready(part));  // the second time: clears the fault of the first
    const StatusBlock b = plc.trigger(part);
    EXPECT_TRUE(b.has(status::kFault)) << hex16(b.word());
    EXPECT_FALSE(b.has(status::kResultValid)) << hex16(b.word());
    EXPECT_EQ(b.fault_code(), kFaultResultStore);
    EXPECT_EQ(b.measurement_id(), 1u);
    const json st = s.status();
    EXPECT_EQ(st["last_measurement_id"], 1);
    EXPECT_THAT(st["fault"]["message"].get<std::string>(), HasSubstr(s.database()));
    EXPECT_THAT(st["fault"]["message"].get<std::string>(),
                HasSubstr("another program wrote over it"));
    EXPECT_THAT(st["fault"]["message"].get<std::string>(), HasSubstr("move the file away"));
  }
  EXPECT_FALSE(plc.wait_ready(4, false));  // held
  EXPECT_EQ(plc.faults().size(), 2u);
  EXPECT_EQ(plc.clears(), 1);
}

// ---- row 15: the wall clock steps ----------------------------------------------------------

// stationd under libfaketime (wall clock only: FAKETIME_DONT_FAKE_MONOTONIC), its offset read
// from a file at every call (FAKETIME_NO_CACHE). The wall clock goes back a day, then forward
// two, then back an hour: ids keep increasing, the heartbeat keeps counting, every handshake
// completes, and an idle PLC connection outlives steps far beyond plc.idle_timeout_s (60 s: the
// timeouts run on the monotonic clock). The stored times show the steps.
TEST(StationdFaultMatrix, WallClockStepsKeepIdsHeartbeatHandshakeAndTimeouts) {
  const std::string faketime = "/usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1";
  if (!std::filesystem::exists(faketime)) {
    GTEST_SKIP() << faketime << " is missing: install Debian's faketime (scripts/setup)";
  }
  TempDir dir;
  const std::string offset_file = dir.file("faketime-offset");
  write_text(offset_file, "+0\n");
  Stationd s(dir, {"measure.profiles=1"},
             {"LD_PRELOAD=" + faketime, "FAKETIME_TIMESTAMP_FILE=" + offset_file,
              "FAKETIME_NO_CACHE=1", "FAKETIME_DONT_FAKE_MONOTONIC=1"});
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  Plc plc(s.port());
  ModbusTcp idle(s.port());
  ASSERT_TRUE(idle.read_holding(100, 1).has_value()) << idle.error();
  std::uint32_t part = 0;
  const auto heartbeat_counts = [&] {
    const std::uint16_t h0 = plc.modbus().block().heartbeat();
    return wait_until(
        [&] { return static_cast<std::uint16_t>(plc.modbus().block().heartbeat() - h0) >= 3; },
        kStepTimeout, 100ms);
  };
  std::vector<StatusBlock> results;
  const auto cycles = [&](int n) {
    for (int i = 0; i < n; ++i) results.push_back(plc.cycle(++part));
  };
  cycles(2);
  for (const char* offset : {"-86400", "+172800", "-3600"}) {
    SCOPED_TRACE(std::string("wall clock offset ") + offset + " s");
    write_text(offset_file, std::string(offset) + "\n");
    EXPECT_TRUE(heartbeat_counts()) << "the heartbeat stopped";
    cycles(2);
    // Silent since the step: a wall-clock timeout would have closed it.
    const auto v = idle.read_holding(100, 1);
    EXPECT_TRUE(v.has_value()) << "the idle connection was closed: " << idle.error();
  }
  EXPECT_EQ(s.status()["modbus"]["idle_closed"], 0);
  for (std::size_t i = 0; i < results.size(); ++i) {
    EXPECT_EQ(results[i].measurement_id(), i + 1);
    EXPECT_EQ(results[i].part_id(), i + 1);
    EXPECT_TRUE(measured(results[i]));
  }
  const json history = s.history_json();
  ASSERT_EQ(history.size(), 8u) << history.dump();
  for (std::size_t i = 0; i < history.size(); ++i) EXPECT_EQ(history[i]["measurement_id"], i + 1);
  // The steps were in effect: a day back between results 2 and 3, two days on between 4 and 5.
  const auto at = [&](std::size_t i) { return history[i]["captured_at"].get<std::string>(); };
  EXPECT_LT(at(2), at(1));
  EXPECT_GT(at(4), at(3));
  EXPECT_LT(at(6), at(5));
  EXPECT_EQ(s.status()["state"], "ready");
  EXPECT_EQ(count_of(s.log(), "fault "), 0u) << s.log();
}

}  // namespace
}  // namespace station::daemon
