// Stereo measurement cycles per second at 1280 x 1024 Mono8 from the simulated rig: the in-process
// sim backend, and the project's fake GigE Vision cameras (sim/fake_gv_server.h) over loopback
// through the aravis backend, in a private network namespace.
//
// Both render the default cylinder scene once and expose every frame afresh (about 10 ms of one
// core per frame). The fake cameras poll for software triggers at 100 Hz, so a pair waits up to
// 10 ms for its tick; they run in this process, so the figure includes serving the frames as well
// as receiving them.
#include <benchmark/benchmark.h>

#include <unistd.h>

#include <cstdio>
#include <memory>
#include <string>

#include "drivers/registry.h"
#include "drivers/stereo_capture.h"
#include "tests/support/private_netns.h"
#include "sim/sim_backend.h"
#include "sim/sim_laser.h"
#if STATION_SIM_WITH_FAKE_GV
#include "sim/fake_gv_server.h"
#endif

namespace {

using namespace station;

struct Rig {
#if STATION_SIM_WITH_FAKE_GV
  std::unique_ptr<sim::FakeGvServer> left_server, right_server;
#endif
  std::unique_ptr<drivers::Camera> left, right;
  std::unique_ptr<drivers::StereoCapture> stereo;
  std::unique_ptr<sim::SimLaser> laser;
};

// Benchmark fixture state, this program's only globals; destroyed before main returns.
std::unique_ptr<Rig> g_sim;
std::unique_ptr<Rig> g_gige;

drivers::CameraConfig full_frame() {
  drivers::CameraConfig config;
  config.roi = {0, 0, 1280, 1024};
  config.exposure_us = 1000;
  config.gain_db = 0;
  config.trigger = drivers::TriggerMode::kSoftware;
  return config;
}

void start_pair(Rig& rig, std::chrono::milliseconds max_skew) {
  for (drivers::Camera* c : {rig.left.get(), rig.right.get()}) {
    c->configure(full_frame());
    c->start();
  }
  drivers::StereoCaptureConfig stereo;
  stereo.max_skew = max_skew;
  rig.stereo = std::make_unique<drivers::StereoCapture>(*rig.left, *rig.right, stereo);
  // The first pairs after a start can be late: a few, discarded.
  for (int i = 0; i < 4; ++i) {
    try {
      rig.stereo->capture();
    } catch (const drivers::DeviceError&) {
    }
  }
}

std::string set_up_sim() {
  try {
    sim::register_backend();
    auto rig = std::make_unique<Rig>();
    const drivers::BackendOptions options = {{"scene", "cylinder"}, {"seed", "7"}};
    rig->left = drivers::open_camera("sim", "left", options);
    rig->right = drivers::open_camera("sim", "right", options);
    rig->laser = std::unique_ptr<sim::SimLaser>(
        dynamic_cast<sim::SimLaser*>(drivers::open_laser("sim:name=bench").release()));
    start_pair(*rig, std::chrono::milliseconds(10));
    g_sim = std::move(rig);
  } catch (const std::exception& e) {
    return e.what();
  }
  return "";
}

std::string laser_state_file() {
  return "/tmp/bench-sim-capture-laser-" + std::to_string(getpid());
}

std::string set_up_gige() {
#if STATION_SIM_WITH_FAKE_GV
  const auto ns = test_support::enter_private_network_namespace({"127.0.0.2/8"});
  if (!ns.ok) return "no private network namespace for two cameras: " + ns.reason;
  try {
    auto rig = std::make_unique<Rig>();
    const std::string state_file = laser_state_file();
    sim::FakeGvServerConfig config;
    config.scene.seed = 7;
    config.laser_state_file = state_file;
    config.address = "127.0.0.1";
    config.serial = "BENCH-L";
    config.camera = "left";
    rig->left_server = std::make_unique<sim::FakeGvServer>(config);
    config.address = "127.0.0.2";
    config.serial = "BENCH-R";
    config.camera = "right";
    rig->right_server = std::make_unique<sim::FakeGvServer>(config);
    rig->left_server->start();
    rig->right_server->start();
    rig->laser =
        std::make_unique<sim::SimLaser>(nullptr, sim::SimLaserOptions{"bench", state_file});
    const drivers::BackendOptions options = {{"packet_socket", "off"}, {"socket_buffer", "auto"}};
    rig->left = drivers::open_camera("aravis", "127.0.0.1", options);
    rig->right = drivers::open_camera("aravis", "127.0.0.2", options);
    // One 10 ms trigger tick of skew is normal here; the frame ids do the pairing.
    start_pair(*rig, std::chrono::milliseconds(50));
    g_gige = std::move(rig);
  } catch (const std::exception& e) {
    return e.what();
  }
  return "";
#else
  return "this build has no Aravis (STATION_WITH_ARAVIS=OFF)";
#endif
}

void measurement_cycles(benchmark::State& state, Rig& rig) {
  std::int64_t failures = 0;
  const auto failed_before = rig.left->statistics().failed + rig.right->statistics().failed;
  for (auto _ : state) {
    try {
      const auto frames = drivers::capture_measurement(*rig.stereo, *rig.laser);
      benchmark::DoNotOptimize(frames.lit.left.image.data);
    } catch (const drivers::DeviceError&) {
      ++failures;  // Counted, not fatal: a loaded host can slip a trigger tick.
    }
  }
  state.counters["cycles_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
  state.counters["MB_per_s"] = benchmark::Counter(
      static_cast<double>(state.iterations()) * 4 * 1280 * 1024 / 1e6, benchmark::Counter::kIsRate);
  state.counters["failed_cycles"] = static_cast<double>(failures);
  state.counters["worst_skew_ms"] =
      static_cast<double>(rig.stereo->statistics().worst_skew_ns) / 1e6;
  state.counters["failed_frames"] = static_cast<double>(
      rig.left->statistics().failed + rig.right->statistics().failed - failed_before);
}

void BM_SimBackendCycle(benchmark::State& state) { measurement_cycles(state, *g_sim); }
void BM_FakeGigECycle(benchmark::State& state) { measurement_cycles(state, *g_gige); }

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  // The namespace must be entered while this process has one thread: the GigE rig first.
  const std::string gige_problem = set_up_gige();
  const std::string sim_problem = set_up_sim();
  if (gige_problem.empty()) {
    benchmark::RegisterBenchmark("FakeGigEStereoCycle/1280x1024/Mono8", BM_FakeGigECycle)
        ->Unit(benchmark::kMillisecond)
        ->MinTime(3.0)
        ->UseRealTime();
  } else {
    std::printf("bench_sim_capture: fake GigE cameras skipped: %s\n", gige_problem.c_str());
  }
  if (sim_problem.empty()) {
    benchmark::RegisterBenchmark("SimBackendStereoCycle/1280x1024/Mono8", BM_SimBackendCycle)
        ->Unit(benchmark::kMillisecond)
        ->MinTime(3.0)
        ->UseRealTime();
  } else {
    std::printf("bench_sim_capture: sim backend skipped: %s\n", sim_problem.c_str());
  }
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  // Cameras before their servers: a client closes its stream while the camera still answers.
  g_sim.reset();
  g_gige.reset();
  unlink(laser_state_file().c_str());
  return 0;
}
