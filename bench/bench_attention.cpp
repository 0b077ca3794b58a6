// Attention benchmarks: the fused flash-style CPU kernel (attention(), autograd/ops/attention_fused.h)
// against the composed definition (attention_composed: matmul, softmax, matmul) in the same run, plus the
// FMA peak from a loop in this same binary.
//
// Names: <impl>/attention/<fwd|fwd_bwd>/<B*H>x<Lq>x<Lk>x<D>/threads:<t>, impl = vigt | composed, e.g.
// vigt/attention/fwd_bwd/72x216x216x64/threads:2. Both go through the autograd ops as a model calls them
// (q, k, v f32 leaves requiring grad; fwd_bwd = forward + backward with a fixed upstream gradient).
// Counters: GFLOPS with FlashAttention's count (4 B H Lq Lk D for the forward, 2.5x that for the
// backward, so fwd_bwd = 3.5x), from the wall time of the timed loop; peak_frac = GFLOPS / the FMA peak
// on as many threads (peak/fma/threads:<t>, calibrated at start-up by the same loop); wall_ms.
// See bench/NOTES.md for the command and the figures.
#include <benchmark/benchmark.h>
#include <immintrin.h>
#include <omp.h>

#include <cstdio>
#include <map>
#include <string>

#include "autograd/ops/ops.h"
#include "tensor/random.h"

namespace {

using namespace vigt;

std::map<int, double>& measured_peak() {  // threads -> GFLOP/s of peak/fma in this run
  static std::map<int, double> peak;
  return peak;
}

// Timed here rather than by Google Benchmark's CPU clock: on this shared 2-core machine CPU time hides
// preemption, and UseRealTime() would rename every case.
void set_counters(benchmark::State& state, double flops_per_iter, int threads, double wall_seconds) {
  if (state.iterations() == 0 || wall_seconds <= 0) return;
  const double gflops = double(state.iterations()) * flops_per_iter * 1e-9 / wall_seconds;
  state.counters["GFLOPS"] = gflops;
  state.counters["wall_ms"] = wall_seconds * 1e3 / double(state.iterations());
  auto it = measured_peak().find(threads);
  if (it != measured_peak().end() && it->second > 0) state.counters["peak_frac"] = gflops / it->second;
}

// --- the FMA peak (bench_gemm's loop): 16 independent accumulator chains per thread ---
__attribute__((target("avx512f,fma"))) float fma_chains(int64_t iters) {
  __m512 acc[16];
  for (int i = 0; i < 16; ++i) acc[i] = _mm512_set1_ps(float(i) * 1e-3f);
  const __m512 x = _mm512_set1_ps(0.999f), y = _mm512_set1_ps(1e-3f);
  for (int64_t it = 0; it < iters; ++it) {
#pragma GCC unroll 16
    for (int i = 0; i < 16; ++i) acc[i] = _mm512_fmadd_ps(acc[i], x, y);
  }
  __m512 s = acc[0];
  for (int i = 1; i < 16; ++i) s = _mm512_add_ps(s, acc[i]);
  return _mm512_reduce_add_ps(s);
}

void bench_peak(benchmark::State& state, int threads) {
  if (!__builtin_cpu_supports("avx512f")) {
    state.SkipWithError("peak/fma needs AVX-512");
    return;
  }
  const int64_t iters = 1 << 20;
  omp_set_num_threads(threads);
  float sink = 0;
  const double t0 = omp_get_wtime();
  for (auto _ : state) {
#pragma omp parallel num_threads(threads) reduction(+ : sink)
    sink += fma_chains(iters);
    benchmark::DoNotOptimize(sink);
  }
  set_counters(state, double(iters) * 16 * 16 * 2 * threads, threads, omp_get_wtime() - t0);
}

void calibrate_peak(int threads) {
  if (!__builtin_cpu_supports("avx512f")) return;
  const int64_t iters = 1 << 20;
  float sink = 0;
  double best = 0;
  for (int rep = 0; rep < 7; ++rep) {
    const double t0 = omp_get_wtime();
#pragma omp parallel num_threads(threads) reduction(+ : sink)
    sink += fma_chains(iters);
    best = std::max(best, double(iters) * 16 * 16 * 2 * threads / (omp_get_wtime() - t0) * 1e-9);
  }
  benchmark::DoNotOptimize(sink);
  measured_peak()[threads] = best;
}

// --- attention cases ---

struct Case {
  int64_t b, h, lq, lk, d;
};

enum class Impl { vigt, composed };

void bench_attention(benchmark::State& state, Impl impl, Case cs, bool with_backward, int threads) {
  omp_set_num_threads(threads);
  manual_seed(7);
  Tensor q = uniform({cs.b, cs.h, cs.lq, cs.d}, -1, 1).set_requires_grad(with_backward);
  Tensor k = uniform({cs.b, cs.h, cs.lk, cs.d}, -1, 1).set_requires_grad(with_backward);
  Tensor v = uniform({cs.b, cs.h, cs.lk, cs.d}, -1, 1).set_requires_grad(with_backward);
  Tensor gout = uniform({cs.b, cs.h, cs.lq, cs.d}, -1, 1);
  auto step = [&] {
    Tensor out = impl == Impl::vigt ? attention(q, k, v) : attention_composed(q, k, v);
    if (with_backward) {
      backward(out, gout);
      for (const Tensor* t : {&q, &k, &v}) t->set_grad(Tensor());  // no accumulation across iterations
    }
    benchmark::DoNotOptimize(out.raw_data());
  };
  step();  // warm-up: scratch buffers and the caching pool reach their size
  const double t0 = omp_get_wtime();
  for (auto _ : state) step();
  const double fwd_flops = 4.0 * double(cs.b * cs.h) * double(cs.lq) * double(cs.lk) * double(cs.d);
  set_counters(state, with_backward ? 3.5 * fwd_flops : fwd_flops, threads, omp_get_wtime() - t0);
}

void register_all() {
  for (int t : {1, 2})
    benchmark::RegisterBenchmark(("peak/fma/threads:" + std::to_string(t)).c_str(), [t](benchmark::State& s) { bench_peak(s, t); })
        ->Unit(benchmark::kMillisecond);
  // 72 heads of 216 tokens (the ViT's self-attention; B*H = 72 as 12 x 6 here) and the BEV
  // projector's cross-attention shape (16 heads, 1024 queries over 1296 tokens).
  const Case cases[] = {{12, 6, 216, 216, 64}, {1, 16, 1024, 1296, 64}};
  for (bool bwd : {true, false})
    for (const Case& cs : cases)
      for (int t : {1, 2})
        for (Impl impl : {Impl::vigt, Impl::composed}) {
          const std::string name = std::string(impl == Impl::vigt ? "vigt" : "composed") + "/attention/" + (bwd ? "fwd_bwd/" : "fwd/") +
                                   std::to_string(cs.b * cs.h) + "x" + std::to_string(cs.lq) + "x" + std::to_string(cs.lk) + "x" +
                                   std::to_string(cs.d) + "/threads:" + std::to_string(t);
          benchmark::RegisterBenchmark(name.c_str(), [=](benchmark::State& s) { bench_attention(s, impl, cs, bwd, t); })
              ->Unit(benchmark::kMillisecond);
        }
}

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  for (int t : {1, 2}) calibrate_peak(t);
  for (const auto& [t, gflops] : measured_peak())
    std::fprintf(stderr, "bench_attention: FMA peak calibration %d thread(s): %.1f GFLOP/s\n", t, gflops);
  register_all();
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
