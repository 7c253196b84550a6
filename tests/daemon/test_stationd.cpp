// stationd end to end on the sim backend, driven by independent clients: the PLC handshake in
// Python (pymodbus), mbpoll over Modbus TCP and RTU, stationctl's history, snapshot and status.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <set>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "tests/daemon/stationd_harness.h"

namespace station::daemon {
namespace {

using namespace harness;
using ::testing::HasSubstr;

// The scenario of systemd/stationd.sim.toml and its limits.
constexpr double kTrueDiameterMm = 101.417;  // sim.diameter_mm
constexpr double kToleranceMm = 0.05;        // measure.tolerance_mm, nominal = the true value
constexpr double kSigmas = 4.0;              // every diameter within 4 reported uncertainties
constexpr int kCycles = 100;
constexpr std::uint32_t kFirstPart = 5001;

// scripts/plc_handshake.py --json against the station.
CommandResult plc_handshake(const Stationd& s, int cycles, std::uint32_t first_part) {
  return run_command(std::string(kPython) + " " + shell_quote(plc_script()) + " --json --port " +
                         std::to_string(s.port()) + " --cycles " + std::to_string(cycles) +
                         " --first-part " + std::to_string(first_part),
                     std::chrono::seconds(60 + 60 * cycles));
}

// 100 handshake cycles through the Python PLC: every result a measurement of the sim part, ids
// consecutive, part ids echoed, the same results in the store, and the heartbeat counting.
TEST(Stationd, HundredHandshakeCyclesMatchTheStore) {
  TempDir dir;
  Stationd s(dir, load_margins(
                      {"measure.profiles=1"}));  // the count of cycles matters here, not precision
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());

  const CommandResult r = plc_handshake(s, kCycles, kFirstPart);
  ASSERT_EQ(r.status, 0) << describe(r) << s.log();
  std::vector<json> rows = json_lines(r.out);
  ASSERT_EQ(rows.size(), static_cast<std::size_t>(kCycles + 1)) << r.out;
  const json summary = rows.back();
  rows.pop_back();
  ASSERT_TRUE(summary.value("summary", false)) << summary.dump();

  double worst_sigmas = 0;
  for (int i = 0; i < kCycles; ++i) {
    const json& row = rows[static_cast<std::size_t>(i)];
    SCOPED_TRACE("cycle " + std::to_string(i + 1) + ": " + row.dump());
    // A fresh store: ids 1..100, each one more than the id shown before its trigger.
    EXPECT_EQ(row["measurement_id"].get<std::uint64_t>(), static_cast<std::uint64_t>(i + 1));
    EXPECT_EQ(row["previous_id"].get<std::uint64_t>(), static_cast<std::uint64_t>(i));
    EXPECT_EQ(row["part_id"].get<std::uint64_t>(), kFirstPart + static_cast<std::uint64_t>(i));
    EXPECT_EQ(row["fault_code"].get<int>(), 0);
    ASSERT_FALSE(row["diameter_um"].is_null());
    ASSERT_FALSE(row["uncertainty_um"].is_null());
    const double d_mm = row["diameter_um"].get<double>() / 1000.0;
    // The register holds whole micrometres: the rounding's half micrometre is part of the error.
    const double u_mm = std::max(row["uncertainty_um"].get<double>(), 1.0) / 1000.0;
    const double sigmas = std::abs(d_mm - kTrueDiameterMm) / u_mm;
    worst_sigmas = std::max(worst_sigmas, sigmas);
    EXPECT_LE(sigmas, kSigmas) << "diameter " << d_mm << " mm, uncertainty " << u_mm << " mm";
    EXPECT_NEAR(row["diameter_mm_float"].get<double>(), d_mm, 0.0006);
    // One profile scatters by a few tens of um, so some results leave the 0.05 mm tolerance:
    // the decision must follow the diameter (away from the limit, where the register's
    // rounding could not decide it), and result pass the decision.
    const double deviation = d_mm - kTrueDiameterMm;
    if (std::abs(std::abs(deviation) - kToleranceMm) > 0.001) {
      EXPECT_EQ(row["decision"], std::abs(deviation) <= kToleranceMm ? "pass"
                                 : deviation < 0                     ? "fail-low"
                                                                     : "fail-high");
    }
    EXPECT_EQ(row["result_pass"].get<bool>(), row["decision"] == "pass");
  }
  std::printf("[ figures  ] worst |d - %.3f| = %.2f reported sigmas (limit %.1f)\n",
              kTrueDiameterMm, worst_sigmas, kSigmas);

  // The heartbeat counts once a second: at least seconds - 2 over the run, at most seconds + 2.
  // Load does not move this: the daemon counts on a deadline grid (daemon/station.cpp catches up
  // after a late wake-up) and the PLC times the run on its own clock; only the two reads'
  // latencies enter, far below the 2 s margin.
  const double seconds = summary["seconds"].get<double>();
  const int beats = summary["heartbeats"].get<int>();
  std::printf("[ figures  ] %d cycles in %.1f s, heartbeat +%d\n", kCycles, seconds, beats);
  EXPECT_GE(beats, static_cast<int>(std::floor(seconds)) - 2);
  EXPECT_LE(beats, static_cast<int>(std::ceil(seconds)) + 2);

  // The store holds the same 100 results, paired by measurement id.
  const json history = s.history_json();
  ASSERT_EQ(history.size(), static_cast<std::size_t>(kCycles)) << history.dump();
  std::map<std::uint64_t, json> stored;
  for (const json& h : history) stored[h["measurement_id"].get<std::uint64_t>()] = h;
  ASSERT_EQ(stored.size(), static_cast<std::size_t>(kCycles)) << "repeated ids in the history";
  for (const json& row : rows) {
    const std::uint64_t id = row["measurement_id"].get<std::uint64_t>();
    ASSERT_TRUE(stored.count(id)) << "measurement " << id << " is not in the history";
    const json& h = stored[id];
    SCOPED_TRACE("measurement " + std::to_string(id) + ": " + h.dump());
    EXPECT_EQ(h["part_id"], std::to_string(row["part_id"].get<std::uint64_t>()));
    EXPECT_EQ(h["decision"], row["decision"]);
    EXPECT_NEAR(h["diameter_mm"].get<double>() * 1000.0, row["diameter_um"].get<double>(), 0.5001);
    EXPECT_NEAR(h["uncertainty_mm"].get<double>() * 1000.0, row["uncertainty_um"].get<double>(),
                0.5001);
    EXPECT_EQ(h["n_points"].get<int>(), row["points"].get<int>());
  }
  const json st = s.status();
  EXPECT_EQ(st["plc"]["triggers"], kCycles);
  EXPECT_EQ(st["plc"]["results"], kCycles);
  EXPECT_EQ(st["plc"]["result_acks"], kCycles);
  EXPECT_EQ(st["plc"]["refused_triggers"], 0);
  EXPECT_EQ(st["last_measurement_id"], kCycles);
}

// mbpoll, a second client: the result block by FC 3 and FC 4 (1-based and 0-based references),
// the same values as stationctl's result; writes to the status block refused, to HR 0 taken.
TEST(Stationd, MbpollReadsTheResultBlockAndWritesOnlyTheControlBlock) {
  TempDir dir;
  Stationd s(dir, load_margins());
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());
  const CommandResult m = s.stationctl("measure --json --part 4242");
  ASSERT_EQ(m.status, 0) << describe(m);
  const json result = json::parse(m.out);
  ASSERT_EQ(result["measurement_id"], 1) << m.out;
  // The online calibration keeps both cameras' covariances in the file, so the result's budget
  // holds their shares beside the stripe noise, and the store keeps the budget.
  const json& budget = result["uncertainty_budget"];
  ASSERT_TRUE(budget.is_object()) << m.out;
  double sum2 = 0.0;
  for (const char* component : {"stripe noise", "left camera", "right camera"}) {
    ASSERT_TRUE(budget.contains(component) && budget[component].is_number())
        << component << ": " << m.out;
    const double mm = budget[component].get<double>();
    EXPECT_GT(mm, 0.0) << component;
    sum2 += mm * mm;
  }
  const double u = result["uncertainty_mm"].get<double>();
  EXPECT_NEAR(std::sqrt(sum2), u, 1e-9);
  EXPECT_EQ(result["coverage_factor"], 2.0);
  EXPECT_NEAR(result["expanded_uncertainty_mm"].get<double>(), 2.0 * u, 1e-12);
  std::printf(
      "[ figures  ] budget on the sim station: stripe noise %.4f, left camera %.4f, right "
      "camera %.4f mm; u %.4f, U (k = 2) %.4f mm\n",
      budget["stripe noise"].get<double>(), budget["left camera"].get<double>(),
      budget["right camera"].get<double>(), u, result["expanded_uncertainty_mm"].get<double>());
  const json stored = s.history_json();
  ASSERT_EQ(stored.size(), 1u);
  EXPECT_EQ(stored[0]["uncertainty_budget"], budget);
  EXPECT_EQ(stored[0]["expanded_uncertainty_mm"], result["expanded_uncertainty_mm"]);

  const std::string tcp = "mbpoll -m tcp -p " + std::to_string(s.port()) + " -a 1 -1 -o 5 ";
  // Holding registers, 1-based references 101..118 (protocol addresses 100..117).
  const CommandResult hr = run_command(tcp + "-t 4 -r 101 -c 18 127.0.0.1");
  ASSERT_EQ(hr.status, 0) << describe(hr);
  const auto hv = mbpoll_values(hr.out);
  ASSERT_EQ(hv.size(), 18u) << hr.out;
  // Input registers, 0-based (-0): the same block.
  const CommandResult ir = run_command(tcp + "-0 -t 3 -r 100 -c 18 127.0.0.1");
  ASSERT_EQ(ir.status, 0) << describe(ir);
  const auto iv = mbpoll_values(ir.out);
  ASSERT_EQ(iv.size(), 18u) << ir.out;

  StatusBlock b;
  for (int i = 0; i < 18; ++i) {
    EXPECT_EQ(hv[static_cast<std::size_t>(i)].first, 101 + i);
    EXPECT_EQ(iv[static_cast<std::size_t>(i)].first, 100 + i);
    b.raw[static_cast<std::size_t>(i)] =
        static_cast<std::uint16_t>(std::stoul(hv[static_cast<std::size_t>(i)].second));
    // The heartbeat may count between the two reads; nothing else moves without a trigger.
    if (i != 1) {
      EXPECT_EQ(hv[static_cast<std::size_t>(i)].second, iv[static_cast<std::size_t>(i)].second)
          << "register " << 100 + i;
    }
  }
  // stationctl measure leaves result valid on: the PLC sees the measurement like its own.
  EXPECT_EQ(b.word() & ~status::kTriggerReady,
            status::kOnline | status::kResultValid | status::kResultPass | status::kCalibrated)
      << hex16(b.word());
  EXPECT_EQ(b.fault_code(), 0);
  EXPECT_EQ(b.measurement_id(), 1u);
  EXPECT_EQ(b.part_id(), 4242u);
  EXPECT_EQ(b.diameter_um(), std::llround(result["diameter_mm"].get<double>() * 1000.0));
  EXPECT_EQ(b.uncertainty_um(), std::llround(result["uncertainty_mm"].get<double>() * 1000.0));
  EXPECT_EQ(b.decision(), 1);  // pass
  EXPECT_NEAR(b.diameter_mm_float(), result["diameter_mm"].get<double>(), 1e-4);
  EXPECT_EQ(b.points(), result["n_points"].get<int>());
  EXPECT_EQ(b.major_axis_um(), std::llround(result["major_axis_mm"].get<double>() * 1000.0));

  // The 32-bit views mbpoll offers: -B is high word first, as the integers are.
  const CommandResult d = run_command(tcp + "-0 -B -t 4:int -r 107 127.0.0.1");
  ASSERT_EQ(d.status, 0) << describe(d);
  const auto dv = mbpoll_values(d.out);
  ASSERT_EQ(dv.size(), 1u) << d.out;
  EXPECT_EQ(std::stoll(dv[0].second), b.diameter_um());

  // A write into the status block: exception 2.
  const CommandResult bad = run_command(tcp + "-0 -t 4 -r 100 127.0.0.1 5");
  EXPECT_NE(bad.status, 0) << describe(bad);
  EXPECT_THAT(bad.out + bad.err, HasSubstr("Illegal data address"));
  // HR 0 = trigger enable: written, read back, and trigger ready comes on.
  const CommandResult w = run_command(tcp + "-0 -t 4 -r 0 127.0.0.1 1");
  EXPECT_EQ(w.status, 0) << describe(w);
  EXPECT_THAT(w.out, HasSubstr("Written 1 references"));
  const CommandResult back = run_command(tcp + "-0 -t 4 -r 0 -c 3 127.0.0.1");
  ASSERT_EQ(back.status, 0) << describe(back);
  const auto bv = mbpoll_values(back.out);
  ASSERT_EQ(bv.size(), 3u) << back.out;
  EXPECT_EQ(bv[0].second, "1");
  ModbusTcp plc(s.port());
  EXPECT_TRUE(plc.block().has(status::kTriggerReady)) << hex16(plc.block().word());
  // The status block is unchanged by the refused write.
  EXPECT_EQ(plc.block().measurement_id(), 1u);
}

// The PLC on a serial line: a pseudo-terminal pair from socat, mbpoll as the RTU master reading
// the block and driving a whole handshake.
TEST(Stationd, ModbusRtuHandshakeThroughAPseudoTerminal) {
  TempDir dir;
  const std::string plc_end = dir.file("plc"), station_end = dir.file("station");
  test_support::ChildProcess socat(
      {"socat", "-d", "-d", "pty,raw,echo=0,link=" + plc_end, "pty,raw,echo=0,link=" + station_end},
      dir.file("socat.log"));
  ASSERT_TRUE(wait_until(
      [&] { return std::filesystem::exists(plc_end) && std::filesystem::exists(station_end); },
      kStepTimeout))
      << read_text(dir.file("socat.log"));
  Stationd s(dir, load_margins({"plc.rtu_device=" + station_end, "measure.profiles=1"}));
  ASSERT_TRUE(s.start_and_wait());
  ASSERT_TRUE(s.calibrate());

  const std::string rtu = "mbpoll -m rtu -b 19200 -P even -a 1 -1 -o 2 -0 ";
  auto read_block = [&](StatusBlock& b) -> ::testing::AssertionResult {
    const CommandResult r = run_command(rtu + "-t 4 -r 100 -c 18 " + shell_quote(plc_end));
    if (r.status != 0) return ::testing::AssertionFailure() << describe(r);
    const auto v = mbpoll_values(r.out);
    if (v.size() != 18u) return ::testing::AssertionFailure() << r.out;
    for (std::size_t i = 0; i < 18; ++i) {
      b.raw[i] = static_cast<std::uint16_t>(std::stoul(v[i].second));
    }
    return ::testing::AssertionSuccess();
  };
  auto write_control = [&](const std::string& values) -> ::testing::AssertionResult {
    const CommandResult r = run_command(rtu + "-t 4 -r 0 " + shell_quote(plc_end) + " " + values);
    if (r.status != 0) return ::testing::AssertionFailure() << values << ": " << describe(r);
    return ::testing::AssertionSuccess();
  };
  auto wait_word = [&](std::uint16_t bits, std::uint16_t absent, StatusBlock& b) {
    return wait_until(
        [&] { return read_block(b) && (b.word() & bits) == bits && (b.word() & absent) == 0; },
        kStepTimeout, 20ms);
  };

  StatusBlock b;
  ASSERT_TRUE(read_block(b));
  EXPECT_TRUE(b.has(status::kOnline | status::kCalibrated)) << hex16(b.word());
  EXPECT_EQ(b.measurement_id(), 0u);
  // The same block over TCP at the same time.
  ModbusTcp tcp(s.port());
  EXPECT_EQ(tcp.block().measurement_id(), 0u);

  // Enable with part id 777 (0x0000 0x0309), trigger, result, trigger off, ack.
  ASSERT_TRUE(write_control("1 0 777"));
  ASSERT_TRUE(wait_word(status::kTriggerReady, 0, b)) << hex16(b.word());
  ASSERT_TRUE(write_control("3"));
  ASSERT_TRUE(wait_word(status::kResultValid, status::kBusy, b)) << hex16(b.word());
  EXPECT_EQ(b.measurement_id(), 1u);
  EXPECT_EQ(b.part_id(), 777u);
  EXPECT_EQ(b.decision(), 1);
  EXPECT_NEAR(b.diameter_um() / 1000.0, kTrueDiameterMm, 0.2);
  EXPECT_TRUE(b.has(status::kTriggerAck));
  ASSERT_TRUE(write_control("5"));
  ASSERT_TRUE(wait_word(status::kTriggerReady, status::kResultValid | status::kTriggerAck, b))
      << hex16(b.word());
  ASSERT_TRUE(write_control("1"));

  const json history = s.history_json();
  ASSERT_EQ(history.size(), 1u) << history.dump();
  EXPECT_EQ(history[0]["part_id"], "777");
  EXPECT_NEAR(history[0]["diameter_mm"].get<double>() * 1000.0, b.diameter_um(), 0.5001);
  const json st = s.status();
  EXPECT_EQ(st["plc"]["triggers"], 1);
  EXPECT_EQ(st["plc"]["result_acks"], 1);
}

// stationctl snapshot writes the four frames of a capture cycle; stationctl status --json has
// the fields its documentation names, with this station's figures.
TEST(Stationd, SnapshotWritesFourFramesAndStatusDescribesTheStation) {
  TempDir dir;
  Stationd s(dir, load_margins());
  ASSERT_TRUE(s.start_and_wait());

  CommandResult st = s.stationctl("status --json");
  ASSERT_EQ(st.status, 0) << describe(st);
  json j = json::parse(st.out);
  EXPECT_EQ(j["ok"], true);
  EXPECT_EQ(j["state"], "not-calibrated");
  EXPECT_EQ(j["calibrated"], false);
  EXPECT_EQ(j["calibration"]["file"], s.calibration_file());
  EXPECT_THAT(j["calibration"]["problem"].get<std::string>(), HasSubstr(s.calibration_file()));
  EXPECT_EQ(j["last_measurement_id"], 0);
  EXPECT_TRUE(j["last_result"].is_null());
  EXPECT_EQ(j["fault"]["code"], 0);
  EXPECT_EQ(j["fault"]["name"], "none");

  ASSERT_TRUE(s.calibrate());
  const std::string snapshots = dir.file("snapshot");
  const CommandResult snap = s.stationctl("snapshot --json --dir " + shell_quote(snapshots));
  ASSERT_EQ(snap.status, 0) << describe(snap) << s.log();
  const json files = json::parse(snap.out)["files"];
  ASSERT_EQ(files.size(), 4u) << snap.out;
  std::set<std::string> names;
  std::map<std::string, cv::Mat> images;
  for (const json& f : files) {
    const std::string path = f.get<std::string>();
    EXPECT_EQ(std::filesystem::path(path).parent_path(), std::filesystem::path(snapshots));
    const cv::Mat image = cv::imread(path, cv::IMREAD_UNCHANGED);
    ASSERT_FALSE(image.empty()) << path;
    EXPECT_EQ(image.cols, 1280) << path;
    EXPECT_EQ(image.rows, 1024) << path;
    EXPECT_EQ(image.type(), CV_8UC1) << path;  // Mono8
    images[std::filesystem::path(path).filename().string()] = image;
  }
  ASSERT_EQ(images.size(), 4u);
  for (const char* side : {"left", "right"}) {
    const cv::Mat lit = images[std::string(side) + "_lit.png"];
    const cv::Mat dark = images[std::string(side) + "_dark.png"];
    ASSERT_FALSE(lit.empty()) << side;
    ASSERT_FALSE(dark.empty()) << side;
    // The laser stripe is in the lit frame only: well over the ambient light (about 200 DN).
    cv::Mat diff;
    cv::subtract(lit, dark, diff);
    double max_diff = 0;
    cv::minMaxLoc(diff, nullptr, &max_diff);
    EXPECT_GT(max_diff, 100.0) << side;
    // A stripe about 3 px wide across the part's lit arc (a few hundred rows).
    EXPECT_GT(cv::countNonZero(diff > 100), 200) << side;
  }

  const CommandResult m = s.stationctl("measure --json --part 17");
  ASSERT_EQ(m.status, 0) << describe(m);
  st = s.stationctl("status --json");
  ASSERT_EQ(st.status, 0) << describe(st);
  j = json::parse(st.out);
  EXPECT_EQ(j["state"], "ready");
  EXPECT_EQ(j["calibrated"], true);
  EXPECT_FALSE(j["calibration"]["created"].get<std::string>().empty());
  EXPECT_EQ(j["calibration"]["problem"], "");
  EXPECT_EQ(j["last_measurement_id"], 1);
  ASSERT_TRUE(j["last_result"].is_object());
  EXPECT_EQ(j["last_result"]["part_id"], "17");
  EXPECT_EQ(j["last_result"]["measurement_id"], 1);
  EXPECT_EQ(j["counters"]["measurements"], 1);
  EXPECT_EQ(j["counters"]["invalid_results"], 0);
  EXPECT_EQ(j["counters"]["capture_failures"], 0);
  EXPECT_EQ(j["plc"]["triggers"], 0);
  EXPECT_EQ(j["modbus"]["port"], s.port());
  EXPECT_EQ(j["results_database"], s.database());
  EXPECT_GT(j["uptime_s"].get<double>(), s.startup_seconds() * 0.5);
  EXPECT_EQ(j["measure"]["model"], "circle-axis");
  EXPECT_EQ(j["measure"]["profiles"], 4);
  EXPECT_DOUBLE_EQ(j["measure"]["nominal_mm"].get<double>(), 101.417);
  EXPECT_DOUBLE_EQ(j["measure"]["tolerance_mm"].get<double>(), 0.05);
  EXPECT_FALSE(j["version"].get<std::string>().empty());
  std::printf("[ figures  ] stationd up in %.1f s\n", s.startup_seconds());
}

}  // namespace
}  // namespace station::daemon
