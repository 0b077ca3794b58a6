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

#include "fma_peak.h"
#include "autograd/ops/ops.h"
#include "tensor/random.h"

namespace {

using namespace vigt;

using vigt::bench::bench_peak;
using vigt::bench::set_counters;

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

int main(int argc, char** argv) { return vigt::bench::run_benchmarks(argc, argv, "bench_attention", register_all); }
