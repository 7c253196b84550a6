// ModbusServer on 127.0.0.1: libmodbus, mbpoll and pymodbus as clients, hostile frames, RTU.
#include <fcntl.h>
#include <unistd.h>

#include <modbus/modbus.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <mutex>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "daemon/modbus_server.h"
#include "daemon/plc_link.h"
#include "daemon/plc_registers.h"
#include "tests/support/child_process.h"
#include "tests/support/raw_tcp.h"
#include "tests/support/run_command.h"

namespace station::daemon {
namespace {

using namespace std::chrono_literals;
using test_support::RawTcp;
using Clock = std::chrono::steady_clock;
using Bytes = std::vector<std::uint8_t>;

// The example result of docs/register-map.md.
measure::Result example_result(std::uint64_t id) {
  measure::Result r;
  r.diameter_mm = 25.4;
  r.uncertainty_mm = 0.0031;
  r.major_axis_mm = 25.46;
  r.n_points = 640;
  r.cycle_time_ms = 87.25;
  r.decision = measure::Decision::kPass;
  r.measurement_id = id;
  return r;
}

struct ModbusDeleter {
  void operator()(modbus_t* ctx) const {
    modbus_close(ctx);
    modbus_free(ctx);
  }
};
using Modbus = std::unique_ptr<modbus_t, ModbusDeleter>;

// How long a test waits for what must come (a close, a count, a status bit): only a guard, far
// above the milliseconds these take, so that a loaded host makes a wait longer but never fails it.
constexpr auto kGuard = std::chrono::seconds(30);

// A connected libmodbus TCP client, or null.
Modbus connect_client(int port, int unit = 1) {
  Modbus ctx(modbus_new_tcp("127.0.0.1", port));
  if (!ctx) return nullptr;
  modbus_set_slave(ctx.get(), unit);
  modbus_set_response_timeout(ctx.get(), 3, 0);
  if (modbus_connect(ctx.get()) != 0) return nullptr;
  return ctx;
}

// A Modbus TCP frame: MBAP header (length = unit id + PDU) and the PDU.
Bytes frame(std::uint16_t tid, std::uint8_t unit, const Bytes& pdu) {
  const auto length = static_cast<std::uint16_t>(pdu.size() + 1);
  Bytes f = {static_cast<std::uint8_t>(tid >> 8),    static_cast<std::uint8_t>(tid),    0,   0,
             static_cast<std::uint8_t>(length >> 8), static_cast<std::uint8_t>(length), unit};
  f.insert(f.end(), pdu.begin(), pdu.end());
  return f;
}

Bytes exception_frame(std::uint16_t tid, std::uint8_t unit, std::uint8_t function,
                      std::uint8_t code) {
  return frame(tid, unit, {static_cast<std::uint8_t>(function | 0x80), code});
}

std::string scratch_dir() {
  const std::string dir = ::testing::TempDir() + "/station_modbus_" + std::to_string(getpid());
  std::filesystem::create_directories(dir);
  return dir;
}

// Values of an mbpoll read ("[100]: \t129" lines), by reference.
std::vector<std::pair<int, long>> mbpoll_values(const std::string& out) {
  std::vector<std::pair<int, long>> values;
  std::istringstream in(out);
  for (std::string l; std::getline(in, l);) {
    int reference = 0;
    long value = 0;
    if (std::sscanf(l.c_str(), " [%d]:%ld", &reference, &value) == 2) {
      values.emplace_back(reference, value);
    }
  }
  return values;
}

// A station: a link whose trigger handler hands the part id to a thread that publishes a result
// a little later, as the station loop does (the handler must not call back into the link).
class ModbusServerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    link.set_station(StationState::kReady, true, FaultCode::kNone);
    link.set_trigger_handler([this](std::uint32_t part) {
      std::lock_guard lock(m);
      pending.push_back(part);
      cv.notify_one();
      return true;
    });
    station = std::thread([this] {
      std::unique_lock lock(m);
      for (;;) {
        cv.wait(lock, [this] { return quit || !pending.empty(); });
        if (quit) return;
        const std::uint32_t part = pending.front();
        pending.erase(pending.begin());
        lock.unlock();
        std::this_thread::sleep_for(50ms);  // the measurement
        link.publish(example_result(++results), part);
        lock.lock();
      }
    });
  }
  void TearDown() override {
    server.reset();
    {
      std::lock_guard lock(m);
      quit = true;
      cv.notify_one();
    }
    station.join();
  }
  void start(ModbusServerOptions o = {}) {
    o.bind = "127.0.0.1";
    o.port = 0;
    server = std::make_unique<ModbusServer>(link, o);
    server->start();
    port = server->tcp_port();
    ASSERT_GT(port, 0);
  }
  std::vector<std::uint16_t> status_vector() const {
    const auto s = link.status_block();
    return {s.begin(), s.end()};
  }

  PlcLink link;
  std::unique_ptr<ModbusServer> server;
  int port = 0;
  std::mutex m;
  std::condition_variable cv;
  std::vector<std::uint32_t> pending;
  bool quit = false;
  std::uint64_t results = 0;
  std::thread station;
};

TEST_F(ModbusServerTest, ReadsTheStatusBlockWithFunctionCodes3And4) {
  start();
  link.publish(example_result(41), 555);
  link.tick_heartbeat();
  auto c = connect_client(port);
  ASSERT_TRUE(c);
  std::vector<std::uint16_t> hr(18), ir(18);
  ASSERT_EQ(modbus_read_registers(c.get(), 100, 18, hr.data()), 18) << modbus_strerror(errno);
  ASSERT_EQ(modbus_read_input_registers(c.get(), 100, 18, ir.data()), 18);
  EXPECT_EQ(hr, status_vector());
  EXPECT_EQ(ir, hr);
  EXPECT_EQ(hr[0], 0x00B1);            // online, result valid, pass, calibrated
  EXPECT_EQ(hr[1], 1);                 // heartbeat
  EXPECT_EQ(get_u32(&hr[3]), 41u);     // measurement id
  EXPECT_EQ(get_u32(&hr[5]), 555u);    // part id
  EXPECT_EQ(get_u32(&hr[7]), 25400u);  // diameter um
  EXPECT_EQ(get_u32(&hr[9]), 3u);      // uncertainty um
  EXPECT_EQ(get_float(&hr[12], FloatWordOrder::kABCD), 25.4f);
  EXPECT_EQ(hr[15], 873);  // 87.25 ms in 0.1 ms, rounded

  // Parts of the blocks, and the control block.
  std::uint16_t one = 0;
  ASSERT_EQ(modbus_read_input_registers(c.get(), 117, 1, &one), 1);
  EXPECT_EQ(one, hr[17]);
  std::uint16_t control[3] = {9, 9, 9};
  ASSERT_EQ(modbus_read_registers(c.get(), 0, 3, control), 3);
  EXPECT_EQ(control[0], 0);
  EXPECT_EQ(server->stats().requests, 4u);
  EXPECT_EQ(server->stats().exceptions, 0u);
}

TEST_F(ModbusServerTest, WritesTheControlBlockAndRunsTheHandshake) {
  start();
  auto c = connect_client(port);
  ASSERT_TRUE(c);
  ASSERT_EQ(modbus_write_register(c.get(), 0, control_bits::kTriggerEnable), 1);  // FC 6
  std::uint16_t word = 0;
  ASSERT_EQ(modbus_read_registers(c.get(), 100, 1, &word), 1);
  EXPECT_EQ(word, 0x0083);  // trigger ready
  const std::uint16_t block[3] = {control_bits::kTriggerEnable | control_bits::kTrigger, 0x0001,
                                  0x0002};
  ASSERT_EQ(modbus_write_registers(c.get(), 0, 3, block), 3);  // FC 16
  ASSERT_EQ(modbus_read_registers(c.get(), 100, 1, &word), 1);
  EXPECT_TRUE(word & status_bits::kTriggerAck);
  EXPECT_EQ(link.part_id(), 0x00010002u);
  // The station thread publishes after 50 ms; the PLC polls for result valid.
  const auto deadline = Clock::now() + kGuard;
  while (!(word & status_bits::kResultValid) && Clock::now() < deadline) {
    std::this_thread::sleep_for(10ms);
    ASSERT_EQ(modbus_read_registers(c.get(), 100, 1, &word), 1);
  }
  EXPECT_EQ(word, 0x00B5);  // online, ack, valid, pass, calibrated
  std::uint16_t part[2];
  ASSERT_EQ(modbus_read_registers(c.get(), 105, 2, part), 2);
  EXPECT_EQ(get_u32(part), 0x00010002u);
  ASSERT_EQ(modbus_write_register(c.get(), 0, control_bits::kTriggerEnable), 1);
  ASSERT_EQ(
      modbus_write_register(c.get(), 0, control_bits::kTriggerEnable | control_bits::kResultAck),
      1);
  ASSERT_EQ(modbus_read_registers(c.get(), 100, 1, &word), 1);
  EXPECT_EQ(word, 0x0083);
  EXPECT_EQ(link.counters().triggers, 1u);
  EXPECT_EQ(link.counters().result_acks, 1u);
}

TEST_F(ModbusServerTest, RequestsOutsideTheMapGetExceptions) {
  start();
  auto c = connect_client(port);
  ASSERT_TRUE(c);
  std::uint16_t regs[MODBUS_MAX_READ_REGISTERS] = {};
  std::uint8_t bits[8] = {};
  const std::uint16_t values[3] = {1, 2, 3};
  struct Case {
    const char* what;
    int rc;
    int expected_errno;
  };
  const Case cases[] = {
      {"write HR100 (status)", modbus_write_register(c.get(), 100, 1), EMBXILADD},
      {"write HR100..101", modbus_write_registers(c.get(), 100, 2, values), EMBXILADD},
      {"write HR1..3 (past the control block)", modbus_write_registers(c.get(), 1, 3, values),
       EMBXILADD},
      {"write HR50", modbus_write_register(c.get(), 50, 1), EMBXILADD},
      {"read HR50", modbus_read_registers(c.get(), 50, 1, regs), EMBXILADD},
      {"read HR2..3", modbus_read_registers(c.get(), 2, 2, regs), EMBXILADD},
      {"read HR0..117 across the gap", modbus_read_registers(c.get(), 0, 118, regs), EMBXILADD},
      {"read HR117..118", modbus_read_registers(c.get(), 117, 2, regs), EMBXILADD},
      {"read HR99..100", modbus_read_registers(c.get(), 99, 2, regs), EMBXILADD},
      {"read IR0 (control is not an input)", modbus_read_input_registers(c.get(), 0, 1, regs),
       EMBXILADD},
      {"read IR118", modbus_read_input_registers(c.get(), 118, 1, regs), EMBXILADD},
      {"FC 23 read/write", modbus_write_and_read_registers(c.get(), 0, 1, values, 100, 1, regs),
       EMBXILFUN},
      {"FC 5 write coil", modbus_write_bit(c.get(), 0, 1), EMBXILFUN},
      {"FC 1 read coils", modbus_read_bits(c.get(), 0, 8, bits), EMBXILFUN},
      {"FC 2 read inputs", modbus_read_input_bits(c.get(), 0, 8, bits), EMBXILFUN},
  };
  for (const Case& k : cases) {
    EXPECT_EQ(k.rc, -1) << k.what;
  }
  // errno is per call; repeat the checks one at a time for the codes.
  EXPECT_EQ(modbus_write_register(c.get(), 100, 1), -1);
  EXPECT_EQ(errno, EMBXILADD);
  EXPECT_EQ(modbus_read_registers(c.get(), 50, 1, regs), -1);
  EXPECT_EQ(errno, EMBXILADD);
  EXPECT_EQ(modbus_write_and_read_registers(c.get(), 0, 1, values, 100, 1, regs), -1);
  EXPECT_EQ(errno, EMBXILFUN);
  EXPECT_EQ(modbus_write_bit(c.get(), 0, 1), -1);
  EXPECT_EQ(errno, EMBXILFUN);
  EXPECT_EQ(modbus_read_input_registers(c.get(), 0, 1, regs), -1);
  EXPECT_EQ(errno, EMBXILADD);

  const std::size_t n = std::size(cases) + 5;
  EXPECT_EQ(server->stats().exceptions, n);
  EXPECT_EQ(server->stats().requests, n);
  // Nothing reached the link.
  EXPECT_EQ(link.part_id(), 0u);
  EXPECT_EQ(link.counters().refused_triggers + link.counters().triggers, 0u);
  EXPECT_EQ(link.status_block()[0], 0x0081);
  // The connection is still good.
  EXPECT_EQ(modbus_read_registers(c.get(), 100, 18, regs), 18);
}

TEST_F(ModbusServerTest, UnitIds) {
  start();
  std::uint16_t word = 0;
  auto other = connect_client(port, 7);
  ASSERT_TRUE(other);
  EXPECT_EQ(modbus_read_registers(other.get(), 100, 1, &word), -1);
  EXPECT_EQ(errno, EMBXGTAR);
  auto any = connect_client(port, MODBUS_TCP_SLAVE);  // 0xFF, the usual TCP unit id
  ASSERT_TRUE(any);
  EXPECT_EQ(modbus_read_registers(any.get(), 100, 1, &word), 1);
  EXPECT_EQ(word, 0x0081);
  // Unit 0 over TCP: libmodbus clients treat it as a broadcast and expect no reply, so send it raw.
  RawTcp raw(port);
  ASSERT_TRUE(raw.send(frame(9, 0, {3, 0, 100, 0, 1})));
  EXPECT_EQ(raw.receive(11, 3s), frame(9, 0, {3, 2, 0x00, 0x81}));
}

TEST_F(ModbusServerTest, BadQuantitiesAndLengthsGetException3) {
  start();
  RawTcp raw(port);
  struct Case {
    const char* what;
    Bytes pdu;
    bool malformed;
  };
  const std::vector<Case> cases = {
      {"read quantity 0", {3, 0, 100, 0, 0}, false},
      {"read quantity 126", {3, 0, 100, 0, 126}, false},
      {"FC4 quantity 2000", {4, 0, 100, 0x07, 0xD0}, false},
      {"FC16 byte count 3 for 2 registers", {16, 0, 0, 0, 2, 3, 0, 1, 0}, false},
      {"FC16 quantity 124", {16, 0, 0, 0, 124, 248}, true},  // byte count says 248, none follow
      {"FC16 quantity 0", {16, 0, 0, 0, 0, 0}, false},
      {"FC3 with a byte too many", {3, 0, 100, 0, 1, 0}, true},
      {"FC3 cut short", {3, 0, 100}, true},
      {"FC6 cut short", {6, 0, 0, 1}, true},
      {"FC16 byte count beyond the PDU", {16, 0, 0, 0, 1, 2, 0}, true},
      {"FC16 without a byte count", {16, 0, 0, 0, 1}, true},
  };
  std::uint16_t tid = 1;
  std::uint64_t malformed = 0;
  for (const Case& k : cases) {
    ASSERT_TRUE(raw.send(frame(tid, 1, k.pdu))) << k.what;
    EXPECT_EQ(raw.receive(9, 3s), exception_frame(tid, 1, k.pdu[0], 3)) << k.what;
    malformed += k.malformed;
    ++tid;
  }
  EXPECT_FALSE(raw.closed());
  EXPECT_EQ(server->stats().malformed, malformed);
  EXPECT_EQ(link.part_id(), 0u);
  EXPECT_EQ(link.status_block()[0], 0x0081);
}

TEST_F(ModbusServerTest, PipelinedAndSplitRequestsAreAnswered) {
  start();
  RawTcp raw(port);
  // Two requests in one segment: two replies, in order.
  Bytes two = frame(0x1234, 1, {3, 0, 100, 0, 1});
  const Bytes second = frame(0x1235, 1, {4, 0, 101, 0, 1});
  two.insert(two.end(), second.begin(), second.end());
  ASSERT_TRUE(raw.send(two));
  Bytes expected = frame(0x1234, 1, {3, 2, 0x00, 0x81});
  const Bytes expected2 = frame(0x1235, 1, {4, 2, 0x00, 0x00});
  expected.insert(expected.end(), expected2.begin(), expected2.end());
  EXPECT_EQ(raw.receive(expected.size(), 3s), expected);
  // One request a byte at a time.
  const Bytes write = frame(0x0042, 1, {6, 0, 0, 0, 1});
  for (std::uint8_t b : write) {
    ASSERT_TRUE(raw.send({b}));
    std::this_thread::sleep_for(5ms);
  }
  EXPECT_EQ(raw.receive(write.size(), 3s), write);  // FC 6 echoes the request
  EXPECT_EQ(link.status_block()[0], 0x0083);
}

TEST_F(ModbusServerTest, AFunctionCodeInTheExceptionRangeGetsNoAnswer) {
  start();
  RawTcp raw(port);
  // 0x83 is the form of an exception response to FC 3, not a request; libmodbus alone would
  // answer it with function code 0x03, which reads as a normal FC 3 reply. Sent together with a
  // real request, the first reply on the line must be the real request's, by transaction id.
  Bytes two = frame(0x0500, 1, {0x83, 0, 100, 0, 1});
  const Bytes gateway = frame(0x0501, 9, {0x90, 0, 100, 0, 1});  // another unit: also dropped
  const Bytes real = frame(0x0502, 1, {3, 0, 100, 0, 1});
  two.insert(two.end(), gateway.begin(), gateway.end());
  two.insert(two.end(), real.begin(), real.end());
  ASSERT_TRUE(raw.send(two));
  EXPECT_EQ(raw.receive(11, 30s), frame(0x0502, 1, {3, 2, 0x00, 0x81}));
  EXPECT_EQ(server->stats().malformed, 2u);
}

TEST_F(ModbusServerTest, MalformedHeadersCloseOnlyThatClient) {
  start();
  auto good = connect_client(port);
  ASSERT_TRUE(good);
  const std::vector<std::pair<const char*, Bytes>> headers = {
      {"protocol id 1", {0, 1, 0, 1, 0, 6, 1, 3, 0, 100, 0, 1}},
      {"length 0", {0, 1, 0, 0, 0, 0}},
      {"length 1", {0, 1, 0, 0, 0, 1, 1}},
      {"length 255", {0, 1, 0, 0, 0, 255, 1}},
      {"length 65535", {0, 1, 0, 0, 0xFF, 0xFF, 1, 3}},
  };
  std::uint16_t word = 0;
  for (const auto& [what, bytes] : headers) {
    RawTcp raw(port);
    ASSERT_TRUE(raw.send(bytes)) << what;
    EXPECT_TRUE(raw.wait_closed(kGuard)) << what;
    EXPECT_EQ(modbus_read_registers(good.get(), 100, 1, &word), 1) << what;
  }
  EXPECT_EQ(server->stats().malformed, headers.size());
  EXPECT_EQ(server->stats().clients, 1);
}

TEST_F(ModbusServerTest, GarbageAndTruncatedFramesDoNotHurtTheServer) {
  // Room for the short-lived clients below that the server has not yet seen leave.
  ModbusServerOptions o;
  o.max_clients = 64;
  start(o);
  auto good = connect_client(port);
  ASSERT_TRUE(good);
  std::uint16_t word = 0;
  {
    RawTcp raw(port);  // one byte, then gone
    ASSERT_TRUE(raw.send({0x42}));
  }
  std::mt19937 rng(20240501);
  for (int round = 0; round < 20; ++round) {
    RawTcp raw(port);
    Bytes junk(1 + rng() % 600);
    for (auto& b : junk) b = static_cast<std::uint8_t>(rng());
    raw.send(junk);  // the server may close first: a short send is fine
    // Whatever it makes of it (exceptions, or closing the connection), it answers others.
    ASSERT_EQ(modbus_read_registers(good.get(), 100, 1, &word), 1) << "round " << round;
  }
  // Requests whose sender is gone before the replies: writing to a closed socket must not kill
  // the process (SIGPIPE) or the loop.
  for (int round = 0; round < 20; ++round) {
    RawTcp gone(port);
    Bytes burst;
    for (std::uint16_t t = 0; t < 10; ++t) {
      const Bytes f = frame(t, 1, {3, 0, 100, 0, 18});
      burst.insert(burst.end(), f.begin(), f.end());
    }
    ASSERT_TRUE(gone.send(burst));
  }
  ASSERT_EQ(modbus_read_registers(good.get(), 100, 1, &word), 1);
  // The longest legal request (length 254) whose PDU does not fit its function: exception 3.
  RawTcp big(port);
  Bytes pdu(253, 0);
  pdu[0] = 3;
  ASSERT_TRUE(big.send(frame(77, 1, pdu)));
  EXPECT_EQ(big.receive(9, 3s), exception_frame(77, 1, 3, 3));
  // A header announcing 254 bytes followed by 100: no reply, and the others keep being served.
  RawTcp truncated(port);
  Bytes cut = frame(78, 1, pdu);
  cut.resize(100);
  ASSERT_TRUE(truncated.send(cut));
  EXPECT_TRUE(truncated.receive(1, 300ms).empty());
  EXPECT_EQ(modbus_read_registers(good.get(), 100, 1, &word), 1);
  EXPECT_EQ(word, 0x0081);
  EXPECT_EQ(link.part_id(), 0u);
}

TEST_F(ModbusServerTest, HalfAHeaderThenSilenceDoesNotStallOthers) {
  start();
  RawTcp stalled(port);
  ASSERT_TRUE(stalled.send({0x00, 0x07, 0x00}));
  auto other = connect_client(port);
  ASSERT_TRUE(other);
  const auto t0 = Clock::now();
  std::uint16_t regs[18];
  int answered = 0;
  for (int i = 0; i < 50; ++i) answered += modbus_read_registers(other.get(), 100, 18, regs) == 18;
  const auto elapsed = Clock::now() - t0;
  EXPECT_EQ(answered, 50);
  // 50 reads on loopback take milliseconds; a server stalled behind the half header would answer
  // none before the stalled client's idle timeout (60 s), which this guard stays below.
  EXPECT_LT(elapsed, kGuard);
  stalled.receive(1, 50ms);        // Sees a close, if the server closed it.
  EXPECT_FALSE(stalled.closed());  // kept until its idle timeout
}

TEST_F(ModbusServerTest, EightClientsAtOnceAndTheNinthIsRefused) {
  ModbusServerOptions o;
  o.max_clients = 8;
  std::mutex log_mutex;
  std::vector<std::string> log;
  o.log = [&](const std::string& message) {
    std::lock_guard lock(log_mutex);
    log.push_back(message);
  };
  start(o);
  std::vector<Modbus> clients;
  for (int i = 0; i < 8; ++i) {
    clients.push_back(connect_client(port));
    ASSERT_TRUE(clients.back()) << i;
  }
  std::atomic<int> answered{0};
  std::vector<std::thread> threads;
  for (auto& c : clients) {
    threads.emplace_back([&answered, ctx = c.get()] {
      std::uint16_t regs[18];
      for (int k = 0; k < 50; ++k) answered += modbus_read_registers(ctx, 100, 18, regs) == 18;
    });
  }
  for (auto& t : threads) t.join();
  EXPECT_EQ(answered.load(), 8 * 50);
  EXPECT_EQ(server->stats().clients, 8);
  EXPECT_EQ(server->stats().clients_accepted, 8u);

  // The ninth connects (the kernel accepts it) and is closed at once, without an answer.
  RawTcp ninth(port);
  EXPECT_TRUE(ninth.wait_closed(kGuard));
  EXPECT_EQ(server->stats().clients_refused, 1u);
  {
    std::lock_guard lock(log_mutex);
    ASSERT_EQ(log.size(), 1u);
    EXPECT_NE(log[0].find("refused 127.0.0.1:"), std::string::npos) << log[0];
    EXPECT_NE(log[0].find("plc.max_clients"), std::string::npos) << log[0];
  }

  // Once one leaves, a new client gets in.
  clients.pop_back();
  const auto deadline = Clock::now() + kGuard;
  while (server->stats().clients > 7 && Clock::now() < deadline) std::this_thread::sleep_for(10ms);
  auto again = connect_client(port);
  ASSERT_TRUE(again);
  std::uint16_t word = 0;
  EXPECT_EQ(modbus_read_registers(again.get(), 100, 1, &word), 1);
}

TEST_F(ModbusServerTest, AFloodOfConnectionsIsRefusedAndServiceGoesOn) {
  ModbusServerOptions o;
  o.max_clients = 4;
  start(o);
  auto good = connect_client(port);
  ASSERT_TRUE(good);
  constexpr int kFlood = 300;
  {
    std::vector<std::unique_ptr<RawTcp>> flood;
    for (int i = 0; i < kFlood; ++i) flood.push_back(std::make_unique<RawTcp>(port));
    std::uint16_t word = 0;
    EXPECT_EQ(modbus_read_registers(good.get(), 100, 1, &word), 1);
    const auto deadline = Clock::now() + kGuard;
    while (server->stats().clients_accepted + server->stats().clients_refused < kFlood + 1 &&
           Clock::now() < deadline) {
      std::this_thread::sleep_for(10ms);
    }
  }
  const ModbusStats s = server->stats();
  EXPECT_EQ(s.clients_accepted + s.clients_refused, kFlood + 1u);
  EXPECT_EQ(s.clients_accepted, 4u);  // the good one and the first three of the flood
  std::uint16_t word = 0;
  EXPECT_EQ(modbus_read_registers(good.get(), 100, 1, &word), 1);
}

TEST_F(ModbusServerTest, TheIdleTimeoutClosesASilentClient) {
  ModbusServerOptions o;
  o.idle_timeout = 1000ms;
  start(o);
  auto active = connect_client(port);
  ASSERT_TRUE(active);
  const auto t0 = Clock::now();
  RawTcp silent(port);
  // The active client asks every 20 ms or so until the silent one is closed: its gaps stay far
  // below the idle timeout even when a loaded host delays it, so only the silent one goes.
  std::uint16_t word = 0;
  int asked = 0, answered = 0;
  while (!silent.wait_closed(20ms) && Clock::now() - t0 < kGuard) {
    ++asked;
    answered += modbus_read_registers(active.get(), 100, 1, &word) == 1;
  }
  EXPECT_TRUE(silent.closed()) << "not closed within " << kGuard.count() << " s";
  EXPECT_GE(Clock::now() - t0, o.idle_timeout);  // not before its timeout
  EXPECT_GT(asked, 0);
  EXPECT_EQ(answered, asked);
  EXPECT_EQ(server->stats().idle_closed, 1u);
  EXPECT_EQ(modbus_read_registers(active.get(), 100, 1, &word), 1);
}

TEST_F(ModbusServerTest, StopClosesClientsAndStartServesAgain) {
  start();
  RawTcp raw(port);
  ASSERT_TRUE(raw.send(frame(1, 1, {3, 0, 100, 0, 1})));
  EXPECT_EQ(raw.receive(11, 3s).size(), 11u);
  server->stop();
  EXPECT_TRUE(raw.wait_closed(kGuard));
  server->start();
  auto c = connect_client(port);
  ASSERT_TRUE(c);
  std::uint16_t word = 0;
  EXPECT_EQ(modbus_read_registers(c.get(), 100, 1, &word), 1);
}

TEST_F(ModbusServerTest, ErrorsNameTheAddressAndTheFix) {
  start();
  ModbusServerOptions o;
  o.bind = "127.0.0.1";
  o.port = port;  // taken by the running server
  try {
    ModbusServer second(link, o);
    ADD_FAILURE() << "a second server bound the same port";
  } catch (const PlcError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("127.0.0.1:" + std::to_string(port)), std::string::npos) << what;
    EXPECT_NE(what.find("in use"), std::string::npos) << what;
    EXPECT_NE(what.find("plc.tcp_port"), std::string::npos) << what;
  }
  auto message = [&](ModbusServerOptions opt) -> std::string {
    try {
      ModbusServer s(link, opt);
    } catch (const PlcError& e) {
      return e.what();
    }
    return "(no error)";
  };
  ModbusServerOptions foreign;
  foreign.bind = "192.0.2.1";  // TEST-NET-1, never this host's
  foreign.port = 0;
  EXPECT_NE(message(foreign).find("192.0.2.1:0"), std::string::npos) << message(foreign);
  EXPECT_NE(message(foreign).find("plc.bind"), std::string::npos) << message(foreign);
  ModbusServerOptions unit;
  unit.port = 0;
  unit.unit_id = 248;
  EXPECT_NE(message(unit).find("give 1..247"), std::string::npos) << message(unit);
  ModbusServerOptions device;
  device.tcp_enabled = false;
  device.rtu_device = scratch_dir() + "/no-such-tty";
  EXPECT_NE(message(device).find(device.rtu_device), std::string::npos) << message(device);
  EXPECT_NE(message(device).find("no such device"), std::string::npos) << message(device);
  ModbusServerOptions baud = device;
  baud.rtu_baud = 12345;
  EXPECT_NE(message(baud).find("12345"), std::string::npos) << message(baud);
  ModbusServerOptions none;
  none.tcp_enabled = false;
  EXPECT_NE(message(none).find("neither TCP nor RTU"), std::string::npos) << message(none);
}

TEST_F(ModbusServerTest, MbpollReadsAndWrites) {
  const std::string mbpoll = test_support::find_program("mbpoll");
  if (mbpoll.empty()) GTEST_SKIP() << "mbpoll is not installed (apt-get install mbpoll)";
  start();
  link.publish(example_result(12), 34);
  const std::string base = mbpoll + " -m tcp -p " + std::to_string(port) + " -a 1 -1 -o 3 ";
  // Holding registers 100..117 with 0-based references.
  auto r = test_support::run_command(base + "-t 4 -r 100 -c 18 -0 127.0.0.1");
  ASSERT_EQ(r.status, 0) << r.out << r.err;
  auto values = mbpoll_values(r.out);
  ASSERT_EQ(values.size(), 18u) << r.out;
  const auto expected = status_vector();
  for (int i = 0; i < 18; ++i) {
    EXPECT_EQ(values[i].first, 100 + i);
    EXPECT_EQ(values[i].second, expected[i]) << "register " << 100 + i;
  }
  // Input registers with mbpoll's default 1-based references: 101 is register 100.
  r = test_support::run_command(base + "-t 3 -r 101 -c 18 127.0.0.1");
  ASSERT_EQ(r.status, 0) << r.out << r.err;
  values = mbpoll_values(r.out);
  ASSERT_EQ(values.size(), 18u) << r.out;
  EXPECT_EQ(values[0].second, 0x00B1);
  EXPECT_EQ(values[4].second, 12);  // register 104, the measurement id's low word
  // Write the control word.
  r = test_support::run_command(base + "-t 4 -r 0 -0 127.0.0.1 1");
  ASSERT_EQ(r.status, 0) << r.out << r.err;
  EXPECT_EQ(link.status_block()[0], 0x00B3);  // + trigger ready (the result is still valid)
  // A write into the status block is refused.
  r = test_support::run_command(base + "-t 4 -r 100 -0 127.0.0.1 5");
  EXPECT_NE((r.out + r.err).find("Illegal data address"), std::string::npos) << r.out << r.err;
  EXPECT_EQ(link.status_block()[0], 0x00B3);
}

TEST_F(ModbusServerTest, PymodbusRunsTheFullHandshake) {
  const std::string python = "/usr/bin/python3";
  if (test_support::run_command(python + " -c 'import pymodbus.client'").status != 0) {
    GTEST_SKIP() << "Debian's python3-pymodbus is not installed for /usr/bin/python3";
  }
  start();
  // From the source tree's absolute path: __FILE__ is relative to the build directory when ccache
  // rewrites paths (CCACHE_BASEDIR), and the test runs in another directory.
  const std::string script =
      (std::filesystem::path(STATION_TEST_DATA_DIR).parent_path() / "daemon" / "modbus_peer.py")
          .string();
  const auto r = test_support::run_command(python + " " + script + " --port " +
                                           std::to_string(port) + " --part-id 987654");
  ASSERT_EQ(r.status, 0) << r.out << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["status"]["start"], 0x0081);
  EXPECT_EQ(j["status"]["enabled"], 0x0083);
  EXPECT_TRUE(j["status"]["acknowledged"].get<int>() & status_bits::kTriggerAck);
  EXPECT_EQ(j["status"]["result"], 0x00B5);
  EXPECT_EQ(j["status"]["trigger_dropped"], 0x00B3);
  EXPECT_EQ(j["status"]["result_acked"], 0x0083);
  EXPECT_TRUE(j["fc3_equals_fc4"].get<bool>());
  EXPECT_EQ(j["measurement_id"], 1);
  EXPECT_EQ(j["part_id"], 987654);
  EXPECT_EQ(j["diameter_um"], 25400);
  EXPECT_EQ(j["uncertainty_um"], 3);
  EXPECT_EQ(j["decision"], 1);
  EXPECT_NEAR(j["diameter_mm"].get<double>(), 25.4, 1e-5);
  EXPECT_EQ(j["points"], 640);
  EXPECT_EQ(j["cycle_time_tenth_ms"], 873);
  EXPECT_EQ(j["major_axis_um"], 25460);
  EXPECT_EQ(j["write_to_status_exception"], 2);
  EXPECT_EQ(link.counters().triggers, 1u);
  EXPECT_EQ(link.counters().result_acks, 1u);
}

// Modbus RTU over a pseudo-terminal pair: the server on one end, mbpoll on the other.
class ModbusRtuTest : public ModbusServerTest {
 protected:
  void SetUp() override {
    ModbusServerTest::SetUp();
    socat = test_support::find_program("socat");
    mbpoll = test_support::find_program("mbpoll");
    if (socat.empty() || mbpoll.empty()) return;
    dir = scratch_dir() + "/rtu";
    std::filesystem::remove_all(dir);
    std::filesystem::create_directories(dir);
    pty = std::make_unique<test_support::ChildProcess>(
        std::vector<std::string>{socat, "-d", "-d", "pty,raw,echo=0,link=" + dir + "/a",
                                 "pty,raw,echo=0,link=" + dir + "/b"},
        dir + "/socat.log");
    const auto deadline = Clock::now() + 10s;
    while (!(std::filesystem::exists(dir + "/a") && std::filesystem::exists(dir + "/b")) &&
           Clock::now() < deadline) {
      std::this_thread::sleep_for(20ms);
    }
  }
  void TearDown() override {
    ModbusServerTest::TearDown();
    pty.reset();
  }
  void start_rtu() {
    ASSERT_TRUE(std::filesystem::exists(dir + "/a")) << "socat made no pty pair";
    ModbusServerOptions o;
    o.tcp_enabled = false;
    o.rtu_device = dir + "/a";
    o.rtu_baud = 19200;
    o.rtu_parity = 'E';
    server = std::make_unique<ModbusServer>(link, o);
    server->start();
  }
  // mbpoll takes the values to write after the device.
  test_support::CommandResult run_mbpoll(const std::string& args, const std::string& values = "") {
    return test_support::run_command(mbpoll + " -m rtu -b 19200 -P even -1 " + args + " " + dir +
                                     "/b " + values);
  }
  // Writes bytes to the PLC's end of the line, as a noisy line or a broken master would.
  void write_line(const Bytes& bytes) {
    const int fd = ::open((dir + "/b").c_str(), O_RDWR | O_NOCTTY | O_CLOEXEC);
    ASSERT_GE(fd, 0);
    ASSERT_EQ(::write(fd, bytes.data(), bytes.size()), static_cast<ssize_t>(bytes.size()));
    std::this_thread::sleep_for(200ms);  // past the server's byte timeout
    ::close(fd);
  }

  std::string socat, mbpoll, dir;
  std::unique_ptr<test_support::ChildProcess> pty;
};

TEST_F(ModbusRtuTest, MbpollOverAPtyPair) {
  if (socat.empty() || mbpoll.empty()) GTEST_SKIP() << "socat or mbpoll is not installed";
  start_rtu();
  link.publish(example_result(5), 6);
  auto r = run_mbpoll("-a 1 -t 4 -r 100 -c 18 -0 -o 2");
  ASSERT_EQ(r.status, 0) << r.out << r.err;
  auto values = mbpoll_values(r.out);
  ASSERT_EQ(values.size(), 18u) << r.out;
  const auto expected = status_vector();
  for (int i = 0; i < 18; ++i) EXPECT_EQ(values[i].second, expected[i]) << "register " << 100 + i;

  r = run_mbpoll("-a 1 -t 4 -r 0 -0 -o 2", "1");
  ASSERT_EQ(r.status, 0) << r.out << r.err;
  EXPECT_EQ(link.status_block()[0], 0x00B3);  // trigger ready, result still valid

  // Exceptions come back over RTU too.
  r = run_mbpoll("-a 1 -t 4 -r 100 -0 -o 2", "5");
  EXPECT_NE((r.out + r.err).find("Illegal data address"), std::string::npos) << r.out << r.err;
  EXPECT_GE(server->stats().exceptions, 1u);
}

TEST_F(ModbusRtuTest, BrokenFramesAndOtherUnitsAreIgnored) {
  if (socat.empty() || mbpoll.empty()) GTEST_SKIP() << "socat or mbpoll is not installed";
  start_rtu();
  // For us, but a bad CRC; then a frame cut short after three bytes.
  // Each counted before the next is written: a loaded host that read both at once could not see
  // the silence between them that makes them two frames.
  const auto malformed_reaches = [&](std::uint64_t n) {
    const auto deadline = Clock::now() + kGuard;
    while (server->stats().malformed < n && Clock::now() < deadline) {
      std::this_thread::sleep_for(10ms);
    }
    return server->stats().malformed;
  };
  write_line({0x01, 0x03, 0x00, 0x64, 0x00, 0x01, 0x12, 0x34});
  EXPECT_EQ(malformed_reaches(1), 1u);
  write_line({0x01, 0x03, 0x00});
  EXPECT_EQ(malformed_reaches(2), 2u);
  auto r = run_mbpoll("-a 1 -t 4 -r 100 -c 1 -0 -o 2");
  ASSERT_EQ(r.status, 0) << r.out << r.err;
  auto values = mbpoll_values(r.out);
  ASSERT_EQ(values.size(), 1u) << r.out;
  EXPECT_EQ(values[0].second, 0x0081);

  // Unit 2 is another device on the line: no answer from us.
  r = run_mbpoll("-a 2 -t 4 -r 100 -c 1 -0 -o 0.5");
  EXPECT_TRUE(mbpoll_values(r.out).empty()) << r.out;
  // libmodbus 3.1.6 takes the next frame on the line for unit 2's reply, as on a shared RS-485
  // line (docs/register-map.md says so): that request goes unanswered, the one after is answered.
  r = run_mbpoll("-a 1 -t 4 -r 100 -c 1 -0 -o 1");
  EXPECT_TRUE(mbpoll_values(r.out).empty()) << r.out;
  r = run_mbpoll("-a 1 -t 4 -r 100 -c 1 -0 -o 1");
  values = mbpoll_values(r.out);
  ASSERT_EQ(values.size(), 1u) << r.out << r.err;
  EXPECT_EQ(values[0].second, 0x0081);
  EXPECT_EQ(link.part_id(), 0u);
}

TEST_F(ModbusRtuTest, BroadcastWritesApplyWithoutAReply) {
  if (socat.empty() || mbpoll.empty()) GTEST_SKIP() << "socat or mbpoll is not installed";
  start_rtu();
  // libmodbus as the master, only to frame the request (it adds the CRC).
  Modbus master(modbus_new_rtu((dir + "/b").c_str(), 19200, 'E', 8, 1));
  ASSERT_TRUE(master);
  ASSERT_EQ(modbus_connect(master.get()), 0) << modbus_strerror(errno);
  const std::uint8_t write_enable[] = {0x00, 0x06, 0x00, 0x00, 0x00, 0x01};  // unit 0, HR0 = 1
  ASSERT_GT(modbus_send_raw_request(master.get(), write_enable, sizeof write_enable), 0);
  const auto deadline = Clock::now() + kGuard;
  while (link.status_block()[0] != 0x0083 && Clock::now() < deadline) {
    std::this_thread::sleep_for(10ms);
  }
  EXPECT_EQ(link.status_block()[0], 0x0083);
  // No reply on the line.
  std::uint8_t reply[MODBUS_RTU_MAX_ADU_LENGTH];
  modbus_set_response_timeout(master.get(), 0, 300000);
  EXPECT_EQ(modbus_receive_confirmation(master.get(), reply), -1);
  // A broadcast read is not answered either.
  const std::uint8_t read_status[] = {0x00, 0x03, 0x00, 0x64, 0x00, 0x01};
  ASSERT_GT(modbus_send_raw_request(master.get(), read_status, sizeof read_status), 0);
  EXPECT_EQ(modbus_receive_confirmation(master.get(), reply), -1);
  EXPECT_EQ(server->stats().requests, 2u);
  EXPECT_EQ(server->stats().exceptions, 0u);
}

}  // namespace
}  // namespace station::daemon
