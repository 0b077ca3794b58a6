// Synthetic-data generator throughput (issue 4 part 5): one tiny-resolution sample (six to seven
// 56-px-short-side cameras, one LiDAR revolution) per iteration, per core. Target: <= 100 ms per
// sample on one core, so the generator never starves a training step.
//
//   synth/generate/tiny/threads:N          scene + rig + images + LiDAR + in-memory Frame (a
//                                          training sample: no ground truth), N threads each
//                                          generating their own samples on one OpenMP thread
//                                          (time = per sample)
//   synth/generate/tiny/omp_threads:N      the same, one sample at a time with its camera rows and
//                                          LiDAR rings split over N OpenMP threads (what the CPU
//                                          trainer does at the start of a step)
//   synth/generate_queries/tiny/threads:N  the same plus the training query sampler (when
//                                          data/query_sampler.h exists)
//   synth/generate_gt/tiny/threads:1       a validation sample (+ Occ3D-style ground truth)
//   synth/part/<scene|images|lidar|gt>     the parts alone, one thread
// Samples cycle over the four rig families (index i -> family i % 4), so each figure is the
// family mix a training run sees.
#include <benchmark/benchmark.h>

#include <omp.h>

#include <atomic>

#include "data/synth/render.h"
#include "data/synth/sample.h"
#if __has_include("data/query_sampler.h")
#include "data/query_sampler.h"
#define VIGT_BENCH_HAVE_QUERIES 1
#endif

using namespace vigt;
using namespace vigt::synth;

namespace {

constexpr uint64_t kSeed = 2024;

SynthConfig tiny(SynthConfig::GroundTruth gt) {
  SynthConfig c;
  c.image_short_side = 56;
  c.ground_truth = gt;
  return c;
}

void generate(benchmark::State& state) {
  const SynthConfig c = tiny(SynthConfig::GroundTruth::never);
  omp_set_num_threads(1);  // per core: the benchmark's threads are the parallelism
  int64_t i = state.thread_index() * 1000;
  for (auto _ : state) {
    SynthSample s = generate_sample(kSeed, i++, c);
    benchmark::DoNotOptimize(s.frame.points.data<float>());
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(generate)->Name("synth/generate/tiny")->Threads(1)->Threads(2)->Unit(benchmark::kMillisecond);

void generate_omp(benchmark::State& state) {
  const SynthConfig c = tiny(SynthConfig::GroundTruth::never);
  const int saved = omp_get_max_threads();
  omp_set_num_threads(int(state.range(0)));
  int64_t i = 0;
  for (auto _ : state) {
    SynthSample s = generate_sample(kSeed, i++, c);
    benchmark::DoNotOptimize(s.frame.points.data<float>());
  }
  omp_set_num_threads(saved);
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(generate_omp)->Name("synth/generate/tiny/omp_threads")->Arg(1)->Arg(2)->UseRealTime()->Unit(benchmark::kMillisecond);

#ifdef VIGT_BENCH_HAVE_QUERIES
void generate_queries(benchmark::State& state) {
  const SynthConfig c = tiny(SynthConfig::GroundTruth::never);
  const data::QuerySamplerConfig q;
  omp_set_num_threads(1);
  int64_t i = state.thread_index() * 1000;
  for (auto _ : state) {
    SynthSample s = generate_sample(kSeed, i, c);
    data::QuerySet qs = data::sample_queries(s.frame.points, s.frame.ray_origins, q, kSeed, uint64_t(i), s.name);
    benchmark::DoNotOptimize(qs.points.data<float>());
    ++i;
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(generate_queries)->Name("synth/generate_queries/tiny")->Threads(1)->Threads(2)->Unit(benchmark::kMillisecond);
#endif

void generate_gt(benchmark::State& state) {
  const SynthConfig c = tiny(SynthConfig::GroundTruth::always);
  omp_set_num_threads(1);
  int64_t i = 0;
  for (auto _ : state) {
    SynthSample s = generate_sample(kSeed, i++, c);
    benchmark::DoNotOptimize(s.gt->semantics.data());
  }
}
BENCHMARK(generate_gt)->Name("synth/generate_gt/tiny")->Threads(1)->Unit(benchmark::kMillisecond);

// Parts, on pre-built scenes of the same samples.
void part(benchmark::State& state) {
  const int which = int(state.range(0));
  omp_set_num_threads(1);
  int64_t i = 0;
  for (auto _ : state) {
    state.PauseTiming();
    const uint64_t seed = sample_seed(kSeed, i);
    const Rig rig = make_rig(family_of(i), seed, 56);
    state.ResumeTiming();
    if (which == 0) {
      Scene sc = generate_scene(seed);
      RayCaster rc(sc);
      benchmark::DoNotOptimize(&rc);
    } else {
      state.PauseTiming();
      Scene sc = generate_scene(seed);
      RayCaster rc(sc);
      std::vector<LidarSweep> sweeps;
      if (which == 3)
        for (size_t l = 0; l < rig.lidars.size(); ++l) sweeps.push_back(simulate_lidar(rc, rig.lidars[l], mix64(seed, 0x1D00 + l)));
      state.ResumeTiming();
      if (which == 1) {
        for (size_t c = 0; c < rig.cameras.size(); ++c) benchmark::DoNotOptimize(render_camera(rc, rig.cameras[c], mix64(seed, 0xC000 + c)).data<uint8_t>());
      } else if (which == 2) {
        for (size_t l = 0; l < rig.lidars.size(); ++l) benchmark::DoNotOptimize(simulate_lidar(rc, rig.lidars[l], mix64(seed, 0x1D00 + l)).points.data());
      } else {
        benchmark::DoNotOptimize(compute_occupancy(rc, rig, sweeps).semantics.data());
      }
    }
    ++i;
  }
}
BENCHMARK(part)->Name("synth/part")->ArgName("scene_images_lidar_gt")->DenseRange(0, 3)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
