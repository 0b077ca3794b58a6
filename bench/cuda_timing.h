#pragma once
// The GPU benchmarks' shared timing: a check that a device exists (each case is skipped with an
// error otherwise, never timed on the CPU), and CUDA events around one call of the work per
// iteration after `warmup` untimed calls (the host time of issuing the work is inside, as a
// caller sees it; read the medians of --benchmark_repetitions). Counter host_ms: the host's wall time
// to return from one call, averaged; near the event time means the host, not the GPU, sets the pace
// (per-op bookkeeping and launches, or a synchronizing copy inside the work).
#include <benchmark/benchmark.h>
#include <cuda_runtime.h>

#include <chrono>

#include "kernels/cuda/runtime.h"

namespace vigt::bench {

inline bool gpu_ready(benchmark::State& state) {
  if (!cuda::available()) {
    state.SkipWithError("no CUDA device on this machine");
    return false;
  }
  cuda::init();
  return true;
}

template <typename F>
void time_cuda(benchmark::State& state, int warmup, F body) {
  for (int w = 0; w < warmup; ++w) body();
  cuda::synchronize();
  cudaEvent_t e0, e1;
  VIGT_CUDA_CHECK(cudaEventCreate(&e0));
  VIGT_CUDA_CHECK(cudaEventCreate(&e1));
  double host_s = 0;
  for (auto _ : state) {
    VIGT_CUDA_CHECK(cudaEventRecord(e0));
    const auto t0 = std::chrono::steady_clock::now();
    body();
    host_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    VIGT_CUDA_CHECK(cudaEventRecord(e1));
    VIGT_CUDA_CHECK(cudaEventSynchronize(e1));
    float ms = 0;
    VIGT_CUDA_CHECK(cudaEventElapsedTime(&ms, e0, e1));
    state.SetIterationTime(double(ms) * 1e-3);
  }
  state.counters["host_ms"] = benchmark::Counter(host_s * 1e3 / double(state.iterations()));
  cudaEventDestroy(e0);
  cudaEventDestroy(e1);
}

}  // namespace vigt::bench
