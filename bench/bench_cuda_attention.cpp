// CUDA fused attention (kernels/cuda/attention.h) against our composed attention on the GPU (matmul +
// softmax + matmul through the autograd ops, attention_composed) measured in the same run, forward +
// backward, at the shapes (B, H, Lq, Lk, D) = (6, 16, 313, 313, 64) (ViT self-attention) and
// (1, 16, 1024, 1878, 64) (projector cross-attention).
//
// Names: fused/<variant>/<dtype>/<fwd|fwdbwd>/<shape>  the kernels called directly (variant simt or mma;
//          dtype f32 = exact f32 FMA, bf16 = bf16 in and out, tf32 = f32 in and out, operands rounded
//          to TF32 on the tensor cores; f32 accumulation throughout);
//        op_fused/f32/fwdbwd/<shape>                   attention_fused + backward() through autograd;
//        composed/f32/fwdbwd/<shape>                   attention_composed + backward() through autograd.
// Timing: CUDA events around one forward (+ backward) per iteration, kWarmup untimed runs first; run with
// --benchmark_repetitions=N --benchmark_report_aggregates_only=true and read the medians. Inputs uniform
// random in [-1, 1]. Counter TFLOPS counts the products a flash backward does: forward 4 B H Lq Lk D,
// backward 2.5x that (S recomputed, dV, dP, dK, dQ), so fwd+bwd = 14 B H Lq Lk D. The ops' versions
// include the autograd overhead and their allocations (from the caching pool, no cudaMalloc after warm-up).
// torch's scaled_dot_product_attention, the baseline, is timed by bench/torch_sdpa_attention.py
// in the same device call. Without a GPU every case reports an error and nothing is timed.
#include <benchmark/benchmark.h>
#include <cuda_runtime.h>

#include <cmath>
#include <string>
#include <vector>

#include "autograd/ops/ops.h"
#include "kernels/cuda/attention.h"
#include "cuda_timing.h"
#include "kernels/cuda/runtime.h"
#include "tensor/random.h"

namespace {

using namespace vigt;
using cuda::AttentionVariant;

constexpr int kWarmup = 3;

struct Dims {
  int64_t b, h, lq, lk, d;
  std::string name() const {
    return std::to_string(b) + "x" + std::to_string(h) + "x" + std::to_string(lq) + "x" + std::to_string(lk) + "x" + std::to_string(d);
  }
};

using bench::gpu_ready;

// Times `body` (enqueues GPU work) with events, one call per iteration.
template <typename F>
void time_loop(benchmark::State& state, F body) {
  bench::time_cuda(state, kWarmup, body);
}

void set_flops(benchmark::State& state, const Dims& s, bool bwd) {
  const double fwd = 4.0 * double(s.b * s.h) * double(s.lq) * double(s.lk) * double(s.d);
  state.counters["TFLOPS"] = benchmark::Counter((bwd ? 3.5 : 1.0) * fwd * 1e-12, benchmark::Counter::kIsIterationInvariantRate);
}

Tensor dev_uniform(const vigt::Shape& shape, DType t, Generator& gen) {
  return to_device(cast(uniform(shape, -1, 1, DType::f32, gen), t), Device::cuda);
}

void fused(benchmark::State& state, Dims s, DType t, AttentionVariant v, bool bwd) {
  if (!gpu_ready(state)) return;
  Generator gen(11);
  const Tensor q = dev_uniform({s.b, s.h, s.lq, s.d}, t, gen), k = dev_uniform({s.b, s.h, s.lk, s.d}, t, gen);
  const Tensor v_ = dev_uniform({s.b, s.h, s.lk, s.d}, t, gen), w = dev_uniform({s.b, s.h, s.lq, s.d}, t, gen);
  const Tensor out = empty({s.b, s.h, s.lq, s.d}, t, Device::cuda), lse = empty({s.b, s.h, s.lq}, DType::f32, Device::cuda);
  const Tensor dq = empty_like(q), dk = empty_like(k), dv = empty_like(v_);
  cuda::AttentionParams a;
  a.dtype = t;
  a.batch = s.b, a.heads = s.h, a.lq = s.lq, a.lk = s.lk, a.d = a.dv = s.d;
  auto strides = [](const Tensor& x, int64_t* st) { st[0] = x.stride(0), st[1] = x.stride(1), st[2] = x.stride(2); };
  a.q = q.raw_data(), strides(q, &a.q_batch_stride);
  a.k = k.raw_data(), strides(k, &a.k_batch_stride);
  a.v = v_.raw_data(), strides(v_, &a.v_batch_stride);
  a.scale = 1.0 / std::sqrt(double(s.d));
  a.out = out.raw_data(), strides(out, &a.out_batch_stride);
  a.lse = lse.raw_data();
  if (!cuda::attention_supports(a, v)) {
    state.SkipWithError("variant cannot run these parameters");
    return;
  }
  cuda::AttentionGradParams g;
  g.fwd = a;
  g.d_out = w.raw_data(), strides(w, &g.d_out_batch_stride);
  g.d_q = dq.raw_data(), strides(dq, &g.d_q_batch_stride);
  g.d_k = dk.raw_data(), strides(dk, &g.d_k_batch_stride);
  g.d_v = dv.raw_data(), strides(dv, &g.d_v_batch_stride);
  time_loop(state, [&] {
    cuda::attention_forward(a, v);
    if (bwd) cuda::attention_backward(g, v);
  });
  set_flops(state, s, bwd);
}

// Through autograd: fn = attention_fused or attention_composed, f32.
template <typename Fn>
void through_ops(benchmark::State& state, Dims s, Fn fn) {
  if (!gpu_ready(state)) return;
  Generator gen(12);
  Tensor q = dev_uniform({s.b, s.h, s.lq, s.d}, DType::f32, gen), k = dev_uniform({s.b, s.h, s.lk, s.d}, DType::f32, gen);
  Tensor v = dev_uniform({s.b, s.h, s.lk, s.d}, DType::f32, gen);
  const Tensor w = dev_uniform({s.b, s.h, s.lq, s.d}, DType::f32, gen);
  q.set_requires_grad(), k.set_requires_grad(), v.set_requires_grad();
  time_loop(state, [&] {
    q.set_grad(Tensor()), k.set_grad(Tensor()), v.set_grad(Tensor());  // a fresh gradient each step, as a training step
    Tensor out = fn(q, k, v);
    backward(out, w);
  });
  set_flops(state, s, true);
}

int register_all() {
  const Dims shapes[] = {{6, 16, 313, 313, 64}, {1, 16, 1024, 1878, 64}};
  for (const Dims& s : shapes) {
    for (bool bwd : {false, true}) {
      const std::string pass = bwd ? "fwdbwd" : "fwd";
      struct V {
        const char* name;
        DType t;
        AttentionVariant v;
      };
      for (const V& v : {V{"simt/f32", DType::f32, AttentionVariant::simt}, V{"simt/bf16", DType::bf16, AttentionVariant::simt},
                         V{"mma/bf16", DType::bf16, AttentionVariant::mma}, V{"mma/tf32", DType::f32, AttentionVariant::mma}}) {
        const std::string name = std::string("fused/") + v.name + "/" + pass + "/" + s.name();
        benchmark::RegisterBenchmark(name.c_str(), [=](benchmark::State& st) { fused(st, s, v.t, v.v, bwd); })
            ->UseManualTime()
            ->Iterations(bwd ? 20 : 40)
            ->Unit(benchmark::kMicrosecond);
      }
    }
    benchmark::RegisterBenchmark(("op_fused/f32/fwdbwd/" + s.name()).c_str(),
                                 [=](benchmark::State& st) {
                                   through_ops(st, s, [](const Tensor& q, const Tensor& k, const Tensor& v) { return attention_fused(q, k, v); });
                                 })
        ->UseManualTime()
        ->Iterations(20)
        ->Unit(benchmark::kMicrosecond);
    benchmark::RegisterBenchmark(("composed/f32/fwdbwd/" + s.name()).c_str(),
                                 [=](benchmark::State& st) {
                                   through_ops(st, s, [](const Tensor& q, const Tensor& k, const Tensor& v) { return attention_composed(q, k, v); });
                                 })
        ->UseManualTime()
        ->Iterations(20)
        ->Unit(benchmark::kMicrosecond);
  }
  return 0;
}

const int registered = register_all();

}  // namespace

BENCHMARK_MAIN();
