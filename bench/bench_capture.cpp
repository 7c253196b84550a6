// Stereo measurement cycles per second over loopback GigE Vision, 1280 x 1024 Mono8, against
// two arv-fake-gv-camera-0.8 processes in a private network namespace.
//
// The fake camera answers software triggers on its 25 Hz trigger clock, so it caps a cycle (two
// pairs) at 12.5/s: the figure measures the driver stack's overhead against that ceiling (and the
// CPU time per cycle), not a real camera's speed. The skews of the pairs (median and worst) are
// figures here, not limits in tests/drivers/test_aravis_fake.cpp, since a loaded host stretches
// them: the skew limit is wide so that they are measured, not cut off by desyncs (counted).
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <string>
#include <vector>

#include "drivers/recording_laser.h"
#include "drivers/registry.h"
#include "drivers/stereo_capture.h"
#include "tests/support/private_netns.h"
#if STATION_DRIVERS_WITH_ARAVIS
#include "tests/support/fake_gv_camera.h"
#endif

namespace {

using namespace station::drivers;

#if STATION_DRIVERS_WITH_ARAVIS
struct Rig {
  std::unique_ptr<station::test_support::FakeGvCamera> left_fake, right_fake;
  std::unique_ptr<Camera> left, right;
  std::unique_ptr<StereoCapture> stereo;
};

std::unique_ptr<Rig> g_rig;  // Benchmark fixture state; this program's only global.

std::string set_up_rig() {
  const auto ns = station::test_support::enter_private_network_namespace({"127.0.0.2/8"});
  if (!ns.ok) return "no private network namespace for two cameras: " + ns.reason;
  auto rig = std::make_unique<Rig>();
  try {
    rig->left_fake = std::make_unique<station::test_support::FakeGvCamera>("127.0.0.1", "BENCHL");
    rig->right_fake = std::make_unique<station::test_support::FakeGvCamera>("127.0.0.2", "BENCHR");
    const BackendOptions options = {{"packet_socket", "off"}, {"socket_buffer", "auto"}};
    CameraConfig config;
    config.roi = {0, 0, 1280, 1024};
    config.exposure_us = 1000;
    rig->left = open_camera("aravis", "127.0.0.1", options);
    rig->right = open_camera("aravis", "127.0.0.2", options);
    for (Camera* c : {rig->left.get(), rig->right.get()}) {
      c->configure(config);
      c->start();
    }
    StereoCaptureConfig stereo;
    stereo.max_skew = std::chrono::milliseconds(500);
    rig->stereo = std::make_unique<StereoCapture>(*rig->left, *rig->right, stereo);
  } catch (const std::exception& e) {
    return e.what();
  }
  g_rig = std::move(rig);
  return "";
}

void BM_StereoMeasurementCycle(benchmark::State& state) {
  RecordingLaser laser("bench");
  std::int64_t failures = 0;
  std::vector<std::int64_t> skews_ns;
  const std::uint64_t desyncs_before = g_rig->stereo->statistics().desyncs;
  for (auto _ : state) {
    try {
      const MeasurementFrames frames = capture_measurement(*g_rig->stereo, laser);
      benchmark::DoNotOptimize(frames.lit.left.image.data);
      skews_ns.push_back(std::abs(frames.lit.skew_ns));
      skews_ns.push_back(std::abs(frames.dark.skew_ns));
    } catch (const DeviceError&) {
      ++failures;  // Counted, not fatal: loopback under load can lose a frame.
    }
  }
  const auto& s = g_rig->stereo->statistics();
  state.counters["cycles_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
  state.counters["MB_per_s"] = benchmark::Counter(
      static_cast<double>(state.iterations()) * 4 * 1280 * 1024 / 1e6, benchmark::Counter::kIsRate);
  state.counters["failed_cycles"] = static_cast<double>(failures);
  state.counters["worst_skew_ms"] = static_cast<double>(s.worst_skew_ns) / 1e6;
  if (!skews_ns.empty()) {
    std::nth_element(skews_ns.begin(), skews_ns.begin() + skews_ns.size() / 2, skews_ns.end());
    state.counters["median_skew_ms"] = static_cast<double>(skews_ns[skews_ns.size() / 2]) / 1e6;
  }
  state.counters["desyncs"] = static_cast<double>(s.desyncs - desyncs_before);
  state.counters["left_missing_packets"] =
      static_cast<double>(g_rig->left->statistics().missing_packets);
}
#endif

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
#if STATION_DRIVERS_WITH_ARAVIS
  // The namespace must be entered before any thread exists, so before the benchmarks run.
  const std::string problem = set_up_rig();
  if (!problem.empty()) {
    std::printf("bench_capture: skipped, the fake cameras could not be set up: %s\n",
                problem.c_str());
    return 0;
  }
  benchmark::RegisterBenchmark("StereoMeasurementCycle/1280x1024/Mono8", BM_StereoMeasurementCycle)
      ->Unit(benchmark::kMillisecond)
      ->MinTime(3.0)
      ->UseRealTime();
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  g_rig.reset();
#else
  std::printf("bench_capture: skipped, this build has no aravis backend\n");
#endif
  return 0;
}
