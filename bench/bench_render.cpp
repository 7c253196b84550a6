// Scene renderer speed on the paper rig: ray cache, clean render and exposure, per camera.
#include <algorithm>

#include <benchmark/benchmark.h>
#include <opencv2/core.hpp>

#include "calib/target.h"
#include "sim/camera_rays.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/scene_target.h"

namespace {

using namespace station;

// Arg 0: camera (0 left, 1 right). The goal's budget is 1 s per 1280 x 1024 render on one
// core, so OpenCV's own threads are switched off.
const sim::SimCamera& camera(int k) {
  static const sim::SimRig rig = sim::default_rig();
  return k == 0 ? rig.left : rig.right;
}

const sim::CameraRays& rays(int k) {
  static const sim::CameraRays left(camera(0).camera);
  static const sim::CameraRays right(camera(1).camera);
  return k == 0 ? left : right;
}

const sim::Scene& scene(bool cylinder) {
  static const sim::TargetScene target(calib::paper_target(calib::TargetFeature::kDots));
  static const sim::CylinderScene part(sim::default_cylinder_scene());
  return cylinder ? static_cast<const sim::Scene&>(part) : target;
}

const char* label(int k, bool cylinder) {
  static const char* labels[4] = {"left, target (dots)", "right, target (dots)",
                                  "left, cylinder + laser", "right, cylinder + laser"};
  return labels[k + (cylinder ? 2 : 0)];
}

void BM_CameraRays(benchmark::State& state) {
  cv::setNumThreads(0);
  const int k = static_cast<int>(state.range(0));
  for (auto _ : state) {
    sim::CameraRays r(camera(k).camera);
    benchmark::DoNotOptimize(r);
  }
  state.SetLabel(k == 0 ? "left" : "right");
}
BENCHMARK(BM_CameraRays)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);

// range(0): the camera; range(1), where given: threads of OpenCV's pool for the render's row
// loops (1: sequential, cv::setNumThreads(0)); wall time is reported.
void render_clean(benchmark::State& state, bool cylinder) {
  const int threads = state.range(1) > 1 ? static_cast<int>(state.range(1)) : 0;
  cv::setNumThreads(threads);
  const int k = static_cast<int>(state.range(0));
  sim::RenderStats stats;
  for (auto _ : state) {
    const sim::RenderedScene r = sim::render_clean(rays(k), camera(k).sensor, scene(cylinder), 1);
    stats = r.stats;
    benchmark::DoNotOptimize(r.ambient.data);
  }
  state.counters["edge_px"] = stats.edge_pixels;
  state.counters["laser_px"] = stats.laser_pixels;
  state.counters["rays"] = static_cast<double>(stats.rays);
  state.counters["threads"] = std::max(threads, 1);
  state.SetLabel(label(k, cylinder));
  cv::setNumThreads(0);
}

void BM_RenderCleanTarget(benchmark::State& state) { render_clean(state, false); }
void BM_RenderCleanCylinder(benchmark::State& state) { render_clean(state, true); }
BENCHMARK(BM_RenderCleanTarget)->Args({0, 1})->Args({1, 1})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_RenderCleanCylinder)
    ->ArgNames({"camera", "threads"})
    ->Args({0, 1})
    ->Args({1, 1})
    ->Args({0, 2})
    ->Args({1, 2})
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

void expose(benchmark::State& state, bool cylinder) {
  cv::setNumThreads(0);
  const int k = static_cast<int>(state.range(0));
  const sim::RenderedScene r = sim::render_clean(rays(k), camera(k).sensor, scene(cylinder), 1);
  std::uint64_t seed = 1;
  for (auto _ : state) {
    const cv::Mat frame = sim::expose(r, ++seed);
    benchmark::DoNotOptimize(frame.data);
  }
  state.SetLabel(label(k, cylinder));
}

void BM_ExposeTarget(benchmark::State& state) { expose(state, false); }
void BM_ExposeCylinder(benchmark::State& state) { expose(state, true); }
BENCHMARK(BM_ExposeTarget)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ExposeCylinder)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
