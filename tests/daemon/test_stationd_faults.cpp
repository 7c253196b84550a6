// stationd against what goes wrong on a line: writes outside the control block, many clients,
// a PLC that vanishes mid-handshake, garbage on the Modbus port, a camera that disconnects and a
// station without a (valid) calibration.
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/daemon/stationd_harness.h"

namespace station::daemon {
namespace {

using namespace harness;
using ::testing::ContainsRegex;
using ::testing::HasSubstr;

constexpr int kIllegalFunction = 1, kIllegalDataAddress = 2, kGatewayTarget = 11;

// An MBAP header and PDU: transaction id, protocol id 0, the length, unit 1.
std::vector<std::uint8_t> adu(std::uint16_t transaction, const std::vector<std::uint8_t>& pdu,
                              std::uint8_t unit = 1) {
  const auto length = static_cast<std::uint16_t>(pdu.size() + 1);
  std::vector<std::uint8_t> a = {static_cast<std::uint8_t>(transaction >> 8),
                                 static_cast<std::uint8_t>(transaction & 0xFF),
                                 0,
                                 0,
                                 static_cast<std::uint8_t>(length >> 8),
                                 static_cast<std::uint8_t>(length & 0xFF),
                                 unit};
  a.insert(a.end(), pdu.begin(), pdu.end());
  return a;
}
const std::vector<std::uint8_t> kReadStatusPdu = {0x03, 0x00, 100, 0x00, 18};  // FC 3, 100, 18

// Writes and reads outside the map get exception 2 and change nothing; an unsupported function
// gets exception 1; 8 clients connected at once are all answered, and a ninth is refused.
TEST(StationdFaults, ExceptionsOutsideTheMapAndEightClientsAtOnce) {
  TempDir dir;
  Stationd s(dir, load_margins());
  ASSERT_TRUE(s.start_and_wait());

  {
    ModbusTcp plc(s.port());
    ASSERT_TRUE(plc.write(0, {control::kEnable, 0, 99}));  // enable, part id 99
    const StatusBlock before = plc.block();
    int exceptions = 0;
    auto expect_exception = [&](bool ok, int code, const std::string& what) {
      ++exceptions;
      EXPECT_FALSE(ok) << what << " was accepted";
      EXPECT_EQ(plc.exception_code(), code) << what << ": " << plc.error();
    };
    for (int address : {3, 50, 99, 100, 101, 117, 118, 1000, 65535}) {
      expect_exception(plc.write_single(address, 1), kIllegalDataAddress,
                       "FC 6 to " + std::to_string(address));
    }
    expect_exception(plc.write(1, {0, 0, 0}), kIllegalDataAddress, "FC 16 to 1..3");
    expect_exception(plc.write(2, {0, 0}), kIllegalDataAddress, "FC 16 to 2..3");
    expect_exception(plc.write(99, {0, 0}), kIllegalDataAddress, "FC 16 to 99..100");
    expect_exception(plc.write(100, {0x00FF}), kIllegalDataAddress, "FC 16 to 100");
    expect_exception(plc.write(110, {1, 2, 3, 4, 5, 6, 7, 8}), kIllegalDataAddress,
                     "FC 16 to 110..117");
    expect_exception(plc.read_holding(3, 1).has_value(), kIllegalDataAddress, "FC 3 of 3");
    expect_exception(plc.read_holding(0, 4).has_value(), kIllegalDataAddress, "FC 3 of 0..3");
    expect_exception(plc.read_holding(99, 2).has_value(), kIllegalDataAddress, "FC 3 of 99..100");
    expect_exception(plc.read_holding(117, 2).has_value(), kIllegalDataAddress, "FC 3 of 117..118");
    expect_exception(plc.read_input(0, 3).has_value(), kIllegalDataAddress, "FC 4 of 0..2");
    expect_exception(plc.read_input(100, 19).has_value(), kIllegalDataAddress, "FC 4 of 100..118");
    // The map has no coils.
    {
      std::uint8_t bits[8];
      modbus_t* raw = modbus_new_tcp("127.0.0.1", s.port());
      ASSERT_NE(raw, nullptr);
      modbus_set_slave(raw, 1);
      ASSERT_EQ(modbus_connect(raw), 0);
      EXPECT_EQ(modbus_read_bits(raw, 0, 8, bits), -1);
      EXPECT_EQ(errno, MODBUS_ENOBASE + kIllegalFunction) << modbus_strerror(errno);
      ++exceptions;
      modbus_close(raw);
      modbus_free(raw);
    }
    // mbpoll says so too.
    const CommandResult m = run_command("mbpoll -m tcp -p " + std::to_string(s.port()) +
                                        " -a 1 -1 -o 5 -0 -t 4 -r 3 127.0.0.1 7");
    ++exceptions;
    EXPECT_NE(m.status, 0) << describe(m);
    EXPECT_THAT(m.out + m.err, HasSubstr("Illegal data address"));

    // Nothing changed: the control block as written, the status block as it was.
    const auto control_block = plc.read_holding(0, 3);
    ASSERT_TRUE(control_block) << plc.error();
    EXPECT_EQ(*control_block, (std::vector<std::uint16_t>{control::kEnable, 0, 99}));
    const StatusBlock after = plc.block();
    for (std::size_t i = 0; i < after.raw.size(); ++i) {
      if (i != 1) {
        EXPECT_EQ(after.raw[i], before.raw[i]) << "register " << 100 + i;
      }
    }
    const json st = s.status();
    EXPECT_EQ(st["modbus"]["exceptions"].get<int>(), exceptions) << st["modbus"].dump();
  }

  // Eight clients connected together (plc.max_clients = 8), reading from eight threads at once.
  constexpr int kClients = 8, kReads = 50;
  std::vector<std::unique_ptr<ModbusTcp>> clients;
  for (int i = 0; i < kClients; ++i) clients.push_back(std::make_unique<ModbusTcp>(s.port()));
  ASSERT_TRUE(wait_until([&] { return s.status()["modbus"]["clients"] == kClients; }, kStepTimeout))
      << s.status()["modbus"].dump();
  std::vector<int> answered(kClients, 0);
  {
    std::vector<std::jthread> threads;
    for (int i = 0; i < kClients; ++i) {
      threads.emplace_back([&, i] {
        for (int k = 0; k < kReads; ++k) {
          const auto v = k % 2 ? clients[static_cast<std::size_t>(i)]->read_input(100, 18)
                               : clients[static_cast<std::size_t>(i)]->read_holding(100, 18);
          if (v && v->size() == 18u && ((*v)[0] & status::kOnline)) ++answered[i];
        }
      });
    }
  }
  for (int i = 0; i < kClients; ++i) EXPECT_EQ(answered[static_cast<std::size_t>(i)], kReads);
  // A ninth is accepted and closed at once, before it could ask anything.
  {
    const auto refused_before = s.status()["modbus"]["clients_refused"].get<int>();
    RawTcp ninth(s.port());
    const auto reply = ninth.receive(1, kStepTimeout);
    EXPECT_TRUE(reply.empty());
    EXPECT_TRUE(ninth.closed());
    EXPECT_EQ(s.status()["modbus"]["clients_refused"].get<int>(), refused_before + 1);
  }
  clients.clear();
  ASSERT_TRUE(wait_until([&] { return s.status()["modbus"]["clients"] == 0; }, kStepTimeout));

  // Eight mbpoll processes at once, each polling 20 times; every one is answered every time.
  const std::string poll = "mbpoll -m tcp -p " + std::to_string(s.port()) +
                           " -a 1 -0 -t 3 -r 100 -c 18 -l 10 -o 5 127.0.0.1";
  std::string script;
  for (int i = 0; i < kClients; ++i) {
    script += "timeout -s INT 2 " + poll + " > " +
              shell_quote(dir.file("mbpoll" + std::to_string(i) + ".txt")) + " 2>&1 &\n";
  }
  script += "wait\n";
  const CommandResult all = run_command(script);
  ASSERT_EQ(all.status, 0) << describe(all);
  for (int i = 0; i < kClients; ++i) {
    const std::string out = read_text(dir.file("mbpoll" + std::to_string(i) + ".txt"));
    const auto values = mbpoll_values(out);
    EXPECT_GE(values.size(), 18u * 5) << "mbpoll " << i << ": " << out;
    EXPECT_THAT(out, ::testing::Not(HasSubstr("failed"))) << "mbpoll " << i;
  }
  EXPECT_TRUE(s.running());
}

// A PLC that raises the trigger and disappears: the measurement finishes, result valid comes on
// with its part id, and the next PLC runs its cycles from where the station is.
TEST(StationdFaults, PlcVanishingMidHandshakeLeavesNoStuckState) {
  TempDir dir;
  Stationd s(dir, load_margins());
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  {
    Plc gone(s.port());
    const StatusBlock b = gone.trigger(31);
    EXPECT_TRUE(b.has(status::kTriggerAck)) << hex16(b.word());
  }  // The connection closes here, the trigger bit still 1 in the control block.

  Plc next(s.port());
  const StatusBlock result = next.wait_result();
  EXPECT_EQ(result.measurement_id(), 1u);
  EXPECT_EQ(result.part_id(), 31u);
  EXPECT_EQ(result.decision(), 1) << "pass";
  EXPECT_NEAR(result.diameter_um() / 1000.0, 101.417, 0.1);
  // The handshake still says what the vanished PLC left: its trigger is acknowledged.
  EXPECT_TRUE(result.has(status::kTriggerAck)) << hex16(result.word());
  EXPECT_FALSE(result.has(status::kTriggerReady)) << hex16(result.word());

  // Another PLC program takes over and runs three cycles.
  const CommandResult r =
      run_command(std::string(kPython) + " " + shell_quote(plc_script()) + " --json --port " +
                  std::to_string(s.port()) + " --cycles 3 --first-part 32");
  ASSERT_EQ(r.status, 0) << describe(r) << s.log();
  const std::vector<json> rows = json_lines(r.out);
  ASSERT_EQ(rows.size(), 4u) << r.out;
  for (std::size_t i = 0; i < 3; ++i) {
    EXPECT_EQ(rows[i]["measurement_id"], 2 + i) << rows[i].dump();
    EXPECT_EQ(rows[i]["part_id"], 32 + i) << rows[i].dump();
    EXPECT_EQ(rows[i]["decision"], "pass") << rows[i].dump();
  }
  const json history = s.history_json();
  ASSERT_EQ(history.size(), 4u) << history.dump();
  EXPECT_EQ(history[0]["measurement_id"], 1);
  EXPECT_EQ(history[0]["part_id"], "31");
  EXPECT_EQ(s.status()["plc"]["triggers"], 4);
}

// Random bytes, cut headers and impossible lengths on the Modbus port while a PLC runs its
// cycles: each garbage connection is answered or closed by the server, and every cycle completes.
TEST(StationdFaults, GarbageFramesWhileAnotherPlcKeepsCycling) {
  TempDir dir;
  Stationd s(dir, load_margins({"measure.profiles=1"}));
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  constexpr int kCycles = 40;
  std::optional<CommandResult> handshake;
  std::atomic<bool> done{false};
  std::jthread plc([&] {
    handshake = run_command(std::string(kPython) + " " + shell_quote(plc_script()) +
                            " --json --port " + std::to_string(s.port()) + " --cycles " +
                            std::to_string(kCycles) + " --first-part 100");
    done = true;
  });

  std::mt19937 random(20261216);
  int rounds = 0, malformed_sent = 0;
  const auto closes_without_reply = [&](const std::vector<std::uint8_t>& bytes,
                                        const std::string& what) {
    RawTcp c(s.port());
    EXPECT_TRUE(c.send(bytes));
    const auto reply = c.receive(1, kStepTimeout);
    EXPECT_TRUE(reply.empty()) << what << ": " << reply.size() << " bytes came back";
    EXPECT_TRUE(c.closed()) << what << ": the connection stayed open";
    ++malformed_sent;
  };
  while (!done || rounds == 0) {
    ++rounds;
    // A pause between rounds, so that the closed connections' ports are not used up.
    std::this_thread::sleep_for(20ms);
    // Random bytes, then our side closed: whatever the server makes of them, it ends the
    // connection (an answer, then the close; or the close at once).
    for (int i = 0; i < 10; ++i) {
      std::vector<std::uint8_t> bytes(std::uniform_int_distribution<std::size_t>(1, 300)(random));
      for (auto& b : bytes) b = static_cast<std::uint8_t>(random());
      RawTcp c(s.port());
      EXPECT_TRUE(c.send(bytes));
      c.shutdown_write();
      c.receive(1 << 20, kStepTimeout);
      EXPECT_TRUE(c.closed()) << "random bytes, round " << rounds << ", burst " << i;
    }
    // Half a header, then gone.
    {
      RawTcp c(s.port());
      EXPECT_TRUE(c.send({0x00, 0x01, 0x00}));
    }
    // A header promising more than comes, then gone.
    {
      RawTcp c(s.port());
      EXPECT_TRUE(c.send({0x00, 0x02, 0x00, 0x00, 0x00, 0x06, 0x01, 0x03}));
    }
    closes_without_reply({0x00, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01}, "length 0");
    closes_without_reply({0x00, 0x04, 0x00, 0x00, 0xEA, 0x60, 0x01, 0x03, 0x00, 0x64, 0x00, 0x12},
                         "length 60000");
    closes_without_reply({0x00, 0x05, 0x00, 0x01, 0x00, 0x06, 0x01, 0x03, 0x00, 0x64, 0x00, 0x12},
                         "protocol id 1");
    // Requests that are Modbus but wrong get exceptions, and the connection serves on.
    {
      RawTcp c(s.port());
      std::vector<std::uint8_t> both = adu(6, {0x2B, 0x0E, 0x01, 0x00});  // read device id
      const auto wrong_unit = adu(7, kReadStatusPdu, 7);
      const auto good = adu(8, kReadStatusPdu);
      both.insert(both.end(), wrong_unit.begin(), wrong_unit.end());
      both.insert(both.end(), good.begin(), good.end());  // three requests in one segment
      EXPECT_TRUE(c.send(both));
      const auto reply = c.receive(9 + 9 + 9 + 36, kStepTimeout);
      ASSERT_EQ(reply.size(), 9u + 9u + 9u + 36u) << "round " << rounds;
      EXPECT_EQ(reply[1], 6);
      EXPECT_EQ(reply[7], 0x2B | 0x80);
      EXPECT_EQ(reply[8], kIllegalFunction);
      EXPECT_EQ(reply[9 + 1], 7);
      EXPECT_EQ(reply[9 + 7], 0x03 | 0x80);
      EXPECT_EQ(reply[9 + 8], kGatewayTarget);
      EXPECT_EQ(reply[18 + 1], 8);
      EXPECT_EQ(reply[18 + 7], 0x03);
      EXPECT_EQ(reply[18 + 8], 36);
      EXPECT_FALSE(c.closed());
    }
  }
  plc.join();
  ASSERT_TRUE(handshake.has_value());
  ASSERT_EQ(handshake->status, 0) << describe(*handshake) << s.log();
  const std::vector<json> rows = json_lines(handshake->out);
  ASSERT_EQ(rows.size(), static_cast<std::size_t>(kCycles + 1)) << handshake->out;
  for (int i = 0; i < kCycles; ++i) {
    EXPECT_EQ(rows[static_cast<std::size_t>(i)]["measurement_id"], i + 1);
    EXPECT_EQ(rows[static_cast<std::size_t>(i)]["part_id"], 100 + i);
  }
  std::printf("[ figures  ] %d garbage rounds during %d cycles\n", rounds, kCycles);
  const json st = s.status();
  EXPECT_GE(st["modbus"]["malformed"].get<int>(), malformed_sent) << st["modbus"].dump();
  EXPECT_EQ(st["state"], "ready");
  EXPECT_TRUE(s.running());
}

// The left camera goes away at its 30th exposure for 3 s. The measurement in flight gives up
// after cameras.reconnect_timeout_ms (0.5 s here, so that the outage outlasts it): the PLC sees
// fault 1 (camera disconnected) without trigger ready, then, with nothing done, ready again, and
// the measurement ids go on without a gap.
TEST(StationdFaults, CameraDisconnectShowsFaultOneThenRecoversByItself) {
  TempDir dir;
  Stationd s(dir, {"cameras.left_options.faults=disconnect@30:3000ms",
                   "cameras.reconnect_timeout_ms=500", "measure.profiles=1"});
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());

  Plc plc(s.port());
  std::vector<StatusBlock> results;
  std::optional<StatusBlock> fault;
  bool ready_after_fault = false;
  int valid_after_fault = 0;
  const auto deadline = Clock::now() + 180s;
  for (std::uint32_t part = 1; valid_after_fault < 3 && Clock::now() < deadline; ++part) {
    ASSERT_LE(part, 100u) << "no fault in 100 cycles";
    plc.write_control(control::kEnable, part);
    const StatusBlock ready = plc.wait(
        [&](const StatusBlock& b) {
          if (b.has(status::kFault) && !fault) fault = b;
          return b.has(status::kTriggerReady);
        },
        "trigger ready", kStepTimeout, false);
    if (fault) ready_after_fault = true;
    EXPECT_FALSE(ready.has(status::kFault)) << hex16(ready.word());
    plc.write_control(control::kEnable | control::kTrigger);
    const StatusBlock r = plc.wait(
        [&](const StatusBlock& b) {
          if (b.has(status::kFault) && !fault) fault = b;
          return b.has(status::kResultValid) && !b.has(status::kBusy);
        },
        "result valid", kStepTimeout, false);
    results.push_back(r);
    if (fault && ready_after_fault && r.decision() == 1) ++valid_after_fault;
    plc.acknowledge();
  }
  ASSERT_TRUE(fault.has_value()) << s.log();
  EXPECT_EQ(fault->fault_code(), 1) << "camera disconnected";
  EXPECT_FALSE(fault->has(status::kTriggerReady)) << hex16(fault->word());
  EXPECT_TRUE(fault->has(status::kOnline | status::kCalibrated)) << hex16(fault->word());
  EXPECT_TRUE(ready_after_fault);
  EXPECT_EQ(valid_after_fault, 3);
  // Every trigger gave one result, ids without a gap; the one the outage hit is invalid.
  int invalid = 0;
  for (std::size_t i = 0; i < results.size(); ++i) {
    EXPECT_EQ(results[i].measurement_id(), i + 1) << "cycle " << i + 1;
    EXPECT_EQ(results[i].part_id(), i + 1) << "cycle " << i + 1;
    if (results[i].decision() == 4) {
      ++invalid;
      EXPECT_EQ(results[i].diameter_um(), kInvalidInt32);
    }
  }
  EXPECT_EQ(invalid, 1);
  const json history = s.history_json();
  EXPECT_EQ(history.size(), results.size());
  EXPECT_EQ(s.status()["plc"]["fault_clears"], 0);  // nobody cleared it
  EXPECT_THAT(s.log(), HasSubstr("reconnected"));
}

// Without a calibration (a corrupt file, then none at all) the station measures nothing: bit 7
// off, trigger ready off, a trigger refused and counted, stationctl measure refused with the
// reason, and an empty history.
TEST(StationdFaults, NotCalibratedRefusesMeasurements) {
  TempDir dir;
  Stationd s(dir, load_margins());
  write_text(s.calibration_file(), "%YAML:1.0\n---\nleft:\n   camera_matrix: [ 1, 2\n");
  ASSERT_TRUE(s.start_and_wait());

  Plc plc(s.port());
  const auto check = [&](int refused, const std::string& problem) {
    SCOPED_TRACE(problem);
    json st = s.status();
    EXPECT_EQ(st["state"], "not-calibrated");
    EXPECT_EQ(st["calibrated"], false);
    EXPECT_THAT(st["calibration"]["problem"].get<std::string>(), HasSubstr(problem));
    EXPECT_THAT(st["calibration"]["problem"].get<std::string>(), HasSubstr(s.calibration_file()));

    plc.write_control(control::kEnable, 12);
    // Trigger ready stays off, for a second of polling.
    const auto until = Clock::now() + 1s;
    while (Clock::now() < until) {
      const StatusBlock b = plc.modbus().block();
      EXPECT_TRUE(b.has(status::kOnline)) << hex16(b.word());
      EXPECT_FALSE(b.has(status::kCalibrated)) << hex16(b.word());
      EXPECT_FALSE(b.has(status::kTriggerReady)) << hex16(b.word());
      EXPECT_FALSE(b.has(status::kFault)) << hex16(b.word());
      std::this_thread::sleep_for(20ms);
    }
    // A trigger anyway: no ack, no busy for a second, and the refusal counted.
    plc.write_control(control::kEnable | control::kTrigger);
    const auto ack_until = Clock::now() + 1s;
    while (Clock::now() < ack_until) {
      const StatusBlock b = plc.modbus().block();
      EXPECT_FALSE(b.has(status::kTriggerAck)) << hex16(b.word());
      EXPECT_FALSE(b.has(status::kBusy)) << hex16(b.word());
      EXPECT_EQ(b.measurement_id(), 0u);
      std::this_thread::sleep_for(20ms);
    }
    plc.write_control(control::kEnable);
    const CommandResult status = s.stationctl("status --json");
    ASSERT_EQ(status.status, 0) << describe(status);
    st = json::parse(status.out);
    EXPECT_EQ(st["plc"]["refused_triggers"], refused);
    EXPECT_EQ(st["plc"]["triggers"], 0);

    const CommandResult m = s.stationctl("measure --part 5");
    EXPECT_EQ(m.status, 1) << describe(m);
    EXPECT_THAT(m.err, ContainsRegex("not[ -]calibrated")) << m.err;
    EXPECT_THAT(m.err, HasSubstr(s.calibration_file())) << m.err;
    // The advice once: a message that repeats itself reads as two problems.
    std::size_t advice = 0;
    for (std::size_t at = m.err.find("run stationctl calibrate"); at != std::string::npos;
         at = m.err.find("run stationctl calibrate", at + 1)) {
      ++advice;
    }
    EXPECT_LE(advice, 1u) << m.err;
    const json history = s.history_json();
    EXPECT_TRUE(history.is_array() && history.empty()) << history.dump();
  };
  check(1, "calibration");

  // Commissioning looks at the cameras before there is a calibration: a snapshot needs none.
  const CommandResult snap = s.stationctl("snapshot --json --dir " + shell_quote(dir.file("snap")));
  EXPECT_EQ(snap.status, 0) << "a snapshot is refused on a station without calibration: "
                            << describe(snap);

  // No file at all, read again on `stationctl reload`.
  std::filesystem::remove(s.calibration_file());
  const CommandResult reload = s.stationctl("reload --json");
  ASSERT_EQ(reload.status, 0) << describe(reload);
  check(2, "no calibration");
  EXPECT_TRUE(s.running());
}

}  // namespace
}  // namespace station::daemon
