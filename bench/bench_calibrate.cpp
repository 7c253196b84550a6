// Calibration and triangulation speed on the paper's rig: 120 points per camera.
#include <benchmark/benchmark.h>

#include "calib/stereo.h"
#include "calib/triangulate.h"
#include "sim/synthetic_points.h"

namespace {

using namespace station;

const sim::StereoCorrespondences& data() {
  static const sim::StereoCorrespondences c =
      sim::observe_target(calib::paper_rig(), calib::paper_target(), 0.1, 1);
  return c;
}

// The whole chain for a stereo pair: validation, DLT, decomposition, Ceres refinement with
// covariance, for both cameras, and the rig.
void BM_CalibrateStereo120(benchmark::State& state) {
  calib::RefineOptions o;
  o.model = state.range(0) == 0 ? calib::DistortionModel::kPaper : calib::DistortionModel::kBrown;
  const auto& c = data();
  for (auto _ : state) {
    auto s = calib::calibrate_stereo(c.world, c.left, c.right, {1280, 1024}, {1280, 1024}, o);
    benchmark::DoNotOptimize(s);
  }
  state.SetLabel(o.model == calib::DistortionModel::kPaper ? "paper k1 k2" : "brown k1 k2");
}
BENCHMARK(BM_CalibrateStereo120)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);

void BM_Dlt120(benchmark::State& state) {
  const auto& c = data();
  for (auto _ : state) {
    auto P = calib::estimate_projection_dlt(c.world, c.left);
    benchmark::DoNotOptimize(P);
  }
}
BENCHMARK(BM_Dlt120)->Unit(benchmark::kMicrosecond);

void BM_TriangulatePoint(benchmark::State& state) {
  const auto rig = calib::paper_rig();
  const auto& c = data();
  const auto method =
      state.range(0) == 0 ? calib::TriangulationMethod::kLinear : calib::TriangulationMethod::kOptimal;
  size_t i = 0;
  for (auto _ : state) {
    auto t = calib::triangulate(rig.left, rig.right, c.left[i], c.right[i], method);
    benchmark::DoNotOptimize(t);
    i = (i + 1) % c.world.size();
  }
  state.SetLabel(method == calib::TriangulationMethod::kLinear ? "linear" : "optimal");
}
BENCHMARK(BM_TriangulatePoint)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

}  // namespace

BENCHMARK_MAIN();
