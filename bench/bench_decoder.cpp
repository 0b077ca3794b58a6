// The implicit decoder's ResNet-FC stack (autograd/ops/residual_fc_stack.h): the fused op against its
// composed definition (linear, relu, narrow and add ops, each through the engine's kernels) in the same
// run, as the decoder calls it: f32 leaves that require grad, forward or forward + backward with a
// fixed upstream gradient.
//
// Names: <vigt|composed>/residual_fc_stack/<fwd|fwd_bwd>/<M>x<W>xK<K>/threads:<t>, e.g.
// vigt/residual_fc_stack/fwd_bwd/8192x32xK5/threads:2 (the tiny config's 8192 training points; the
// paper's 300K points x 32 wide is the same per row). Counters: GFLOPS counting the forward's
// 2 M W (2 K W + O) and 3x that for fwd_bwd (the backward's two products per layer), wall_ms,
// peak_frac against peak/fma on as many threads. Command and figures: bench/NOTES.md.
#include <benchmark/benchmark.h>
#include <omp.h>

#include <cstdio>
#include <string>

#include "autograd/ops/ops.h"
#include "fma_peak.h"
#include "tensor/random.h"

namespace {

using namespace vigt;

using vigt::bench::bench_peak;
using vigt::bench::set_counters;

Tensor composed_stack(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1, const Tensor& w2, const Tensor& b2,
                      const Tensor& wh, const Tensor& bh) {
  const int64_t W = w1.size(1), K = w1.size(0) / W;
  Tensor net = x0;
  for (int64_t k = 0; k < K; ++k) {
    Tensor r = relu(net + narrow(adds, -1, k * W, W));
    Tensor a = relu(linear(r, narrow(w1, 0, k * W, W), narrow(b1, 0, k * W, W)));
    net = r + linear(a, narrow(w2, 0, k * W, W), narrow(b2, 0, k * W, W));
  }
  return linear(relu(net), wh, bh);
}

void bench_stack(benchmark::State& state, bool fused, bool with_backward, int64_t rows, int64_t W, int64_t K, int threads) {
  omp_set_num_threads(threads);
  manual_seed(5);
  auto leaf = [&](Shape s, double scale) { return uniform(s, -scale, scale).set_requires_grad(with_backward); };
  Tensor x0 = leaf({rows, W}, 1), adds = leaf({rows, K * W}, 1);
  Tensor w1 = leaf({K * W, W}, 0.25), b1 = leaf({K * W}, 0.25), w2 = leaf({K * W, W}, 0.25), b2 = leaf({K * W}, 0.25);
  Tensor wh = leaf({1, W}, 0.5), bh = leaf({1}, 0.5);
  const Tensor gy = uniform({rows, 1}, -1, 1);
  auto step = [&] {
    Tensor y = fused ? residual_fc_stack(x0, adds, w1, b1, w2, b2, wh, bh, true) : composed_stack(x0, adds, w1, b1, w2, b2, wh, bh);
    if (with_backward) {
      backward(y, gy);
      for (const Tensor* t : {&x0, &adds, &w1, &b1, &w2, &b2, &wh, &bh}) t->set_grad(Tensor());
    }
    benchmark::DoNotOptimize(y.raw_data());
  };
  step();  // warm-up: the caching pool reaches its size
  const double t0 = omp_get_wtime();
  for (auto _ : state) step();
  const double fwd_flops = 2.0 * double(rows) * double(W) * double(2 * K * W + 1);
  set_counters(state, with_backward ? 3.0 * fwd_flops : fwd_flops, threads, omp_get_wtime() - t0);
}

void register_all() {
  for (int t : {1, 2})
    benchmark::RegisterBenchmark(("peak/fma/threads:" + std::to_string(t)).c_str(), [t](benchmark::State& s) { bench_peak(s, t); })
        ->Unit(benchmark::kMillisecond);
  const int64_t rows = 8192, W = 32, K = 5;
  for (bool bwd : {true, false})
    for (int t : {1, 2})
      for (bool fused : {true, false}) {
        const std::string name = std::string(fused ? "vigt" : "composed") + "/residual_fc_stack/" + (bwd ? "fwd_bwd/" : "fwd/") +
                                 std::to_string(rows) + "x" + std::to_string(W) + "xK" + std::to_string(K) + "/threads:" + std::to_string(t);
        benchmark::RegisterBenchmark(name.c_str(), [=](benchmark::State& s) { bench_stack(s, fused, bwd, rows, W, K, t); })
            ->Unit(benchmark::kMillisecond);
      }
}

}  // namespace

int main(int argc, char** argv) { return vigt::bench::run_benchmarks(argc, argv, "bench_decoder", register_all); }
