#pragma once
// Shared by the benchmark binaries: the FMA peak measured in the same binary (peak/fma/threads:N and
// a start-up calibration), and the GFLOPS / wall_ms / peak_frac counters every case reports.
#include <benchmark/benchmark.h>
#include <immintrin.h>
#include <omp.h>

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <initializer_list>
#include <map>

namespace vigt::bench {

inline std::map<int, double>& measured_peak() {  // threads -> GFLOP/s of peak/fma in this run
  static std::map<int, double> peak;
  return peak;
}

// GFLOPS from the wall time of the timed loop. Google Benchmark's own kIsRate would divide by the
// calling thread's CPU time unless UseRealTime() is set, and UseRealTime() appends "/real_time" to every
// name; on this shared 2-core machine CPU time also hides preemption. So the loop is timed here.
inline void set_counters(benchmark::State& state, double flops_per_iter, int threads, double wall_seconds) {
  if (state.iterations() == 0 || wall_seconds <= 0) return;
  const double gflops = double(state.iterations()) * flops_per_iter * 1e-9 / wall_seconds;
  state.counters["GFLOPS"] = gflops;
  state.counters["wall_ms"] = wall_seconds * 1e3 / double(state.iterations());
  auto it = measured_peak().find(threads);
  if (it != measured_peak().end() && it->second > 0) state.counters["peak_frac"] = gflops / it->second;
}

// --- the FMA peak: 16 independent accumulator chains per thread (4-cycle latency x 2 pipes needs 8) ---
__attribute__((target("avx512f,fma"))) inline float fma_chains(int64_t iters) {
  __m512 acc[16];
  for (int i = 0; i < 16; ++i) acc[i] = _mm512_set1_ps(float(i) * 1e-3f);
  const __m512 x = _mm512_set1_ps(0.999f), y = _mm512_set1_ps(1e-3f);
  for (int64_t it = 0; it < iters; ++it) {
#pragma GCC unroll 16
    for (int i = 0; i < 16; ++i) acc[i] = _mm512_fmadd_ps(acc[i], x, y);
  }
  __m512 s = acc[0];
  for (int i = 1; i < 16; ++i) s = _mm512_add_ps(s, acc[i]);
  // Summed through memory: GCC 12's _mm512_reduce_add_ps starts from an undefined vector and warns
  // (-Wuninitialized) in every binary that includes this header.
  alignas(64) float lanes[16];
  _mm512_store_ps(lanes, s);
  float total = 0;
  for (float x : lanes) total += x;
  return total;
}

inline void bench_peak(benchmark::State& state, int threads) {
  if (!__builtin_cpu_supports("avx512f")) {
    state.SkipWithError("peak/fma needs AVX-512");
    return;
  }
  const int64_t iters = 1 << 20;  // 16 * 16 * 2 * 2^20 = 537 MFLOP per thread per iteration
  omp_set_num_threads(threads);
  float sink = 0;
  const double t0 = omp_get_wtime();
  for (auto _ : state) {
#pragma omp parallel num_threads(threads) reduction(+ : sink)
    sink += fma_chains(iters);
    benchmark::DoNotOptimize(sink);
  }
  const double wall = omp_get_wtime() - t0;
  set_counters(state, double(iters) * 16 * 16 * 2 * threads, threads, wall);
}

// Google Benchmark computes rates only when reporting, so for peak_frac the peak is also taken at start-up
// from a short timed run of the same loop (best of 7).
inline void calibrate_peak(int threads) {
  if (!__builtin_cpu_supports("avx512f")) return;
  const int64_t iters = 1 << 20;
  float sink = 0;
  double best = 0;
  for (int rep = 0; rep < 7; ++rep) {
    const double t0 = omp_get_wtime();
#pragma omp parallel num_threads(threads) reduction(+ : sink)
    sink += fma_chains(iters);
    const double dt = omp_get_wtime() - t0;
    best = std::max(best, double(iters) * 16 * 16 * 2 * threads / dt * 1e-9);
  }
  benchmark::DoNotOptimize(sink);
  measured_peak()[threads] = best;
}

// The main() of the CPU benchmark binaries: flags, a note per baseline that was not found at configure
// time (its cases are skipped, never faked), the peak calibration on 1 and 2 threads, then the cases.
inline int run_benchmarks(int argc, char** argv, const char* binary, void (*register_cases)(),
                          std::initializer_list<const char*> skipped = {}) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  for (const char* note : skipped) std::fprintf(stderr, "%s: %s\n", binary, note);
  for (int t : {1, 2}) calibrate_peak(t);
  for (const auto& [t, gflops] : measured_peak())
    std::fprintf(stderr, "%s: FMA peak calibration %d thread(s): %.1f GFLOP/s\n", binary, t, gflops);
  register_cases();
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}

}  // namespace vigt::bench
