// CUDA GEMM benchmarks: vigt's kernels (kernels/cuda/gemm.h, every rung of the ladder) against cuBLAS
// measured in the same run, at the ViT shapes.
//
// Names: vigt/<variant>/<dtype>/<layout>/MxNxK and cublas/<dtype>/<layout>/MxNxK, dtype one of
//   bf16 (bf16 in, bf16 out, f32 accumulation), bf16f32 (bf16 in, f32 out: BF16 autocast's products, NT as
//   a Linear), tf32 (f32 in and out, TF32 tensor cores), f32 (exact f32).
// Timing: CUDA events around kInner back-to-back products (launch gaps amortised, as in a model's
// forward), manual time = elapsed / kInner; warm-up launches before timing; inputs rotate among
// kSets operand sets (larger than the L2 together) drawn from uniform random data; run with
// --benchmark_repetitions=N and read the medians. Counter TFLOPS = 2 m n k / time.
// Counter rel_err = ||C - C_cublas|| / ||C_cublas|| of the last product (a sanity check, not a test);
// host_us = host time to issue one product (if it nears the GPU time, launches are the limit).
// Without a GPU every case reports an error and nothing is timed.
#include <benchmark/benchmark.h>
#include <cuda_runtime.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "kernels/cuda/gemm.h"
#include "kernels/cuda/runtime.h"

namespace {

using vigt::DType;
using vigt::cuda::GemmParams;
using vigt::cuda::GemmVariant;

constexpr int kSets = 4, kInner = 10, kWarmup = 5;
// Random values the operand sets are cut from: more than the largest set (the decoder's 300K x 512
// operand, 154M elements; a smaller pool made its offsets wrap below zero, an illegal address).
constexpr size_t kPoolElems = size_t(160) << 20;

uint16_t to_bf16(float f) {
  uint32_t u;
  std::memcpy(&u, &f, 4);
  u += 0x7FFF + ((u >> 16) & 1);
  return uint16_t(u >> 16);
}
float from_bf16(uint16_t h) {
  const uint32_t u = uint32_t(h) << 16;
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

// One pool of uniform(-1, 1) values per element type, filled once.
const void* pool(DType t) {
  static std::map<DType, void*> pools;
  auto it = pools.find(t);
  if (it != pools.end()) return it->second;
  std::mt19937 rng(42 + int(t));
  std::uniform_real_distribution<float> dist(-1.0f, 1.0f);
  void* dev = nullptr;
  if (t == DType::bf16) {
    std::vector<uint16_t> h(kPoolElems);
    for (auto& x : h) x = to_bf16(dist(rng));
    VIGT_CUDA_CHECK(cudaMalloc(&dev, h.size() * 2));
    VIGT_CUDA_CHECK(cudaMemcpy(dev, h.data(), h.size() * 2, cudaMemcpyHostToDevice));
  } else {
    std::vector<float> h(kPoolElems);
    for (auto& x : h) x = dist(rng);
    VIGT_CUDA_CHECK(cudaMalloc(&dev, h.size() * 4));
    VIGT_CUDA_CHECK(cudaMemcpy(dev, h.data(), h.size() * 4, cudaMemcpyHostToDevice));
  }
  pools[t] = dev;
  return dev;
}

std::vector<double> download(const void* c, DType t, size_t n) {
  std::vector<double> out(n);
  if (t == DType::bf16) {
    std::vector<uint16_t> h(n);
    VIGT_CUDA_CHECK(cudaMemcpy(h.data(), c, n * 2, cudaMemcpyDeviceToHost));
    for (size_t i = 0; i < n; ++i) out[i] = from_bf16(h[i]);
  } else {
    std::vector<float> h(n);
    VIGT_CUDA_CHECK(cudaMemcpy(h.data(), c, n * 4, cudaMemcpyDeviceToHost));
    for (size_t i = 0; i < n; ++i) out[i] = h[i];
  }
  return out;
}

struct Shape {
  int64_t m, n, k;
  bool tn = false;    // A stored k x m (a weight gradient g^T x); B as `nt` says
  int split_k = 0;    // GemmParams::split_k (1: the unsplit baseline)
};

// Operand set s of a product: A, B windows into the pool at different offsets; C its own buffer.
// dtype: "f32", "tf32", "bf16" (bf16 in and out) or "bf16f32" (bf16 operands, f32 result: what BF16
// autocast asks of the GEMM, autograd/autocast.h).
DType operand_type(const std::string& dtype) { return dtype.rfind("bf16", 0) == 0 ? DType::bf16 : DType::f32; }
DType result_type(const std::string& dtype) { return dtype == "bf16" ? DType::bf16 : DType::f32; }

GemmParams params(const Shape& sh, const std::string& dtype, bool nt, int s, void* c) {
  GemmParams p;
  const DType in = operand_type(dtype);
  const size_t es = vigt::dtype_size(in);
  const char* base = static_cast<const char*>(pool(in));
  const size_t a_elems = size_t(sh.m * sh.k), b_elems = size_t(sh.k * sh.n);
  // Disjoint sets: kSets of them together exceed the L2 at the larger shapes.
  const size_t set_elems = (a_elems + b_elems + 1024) / 256 * 256;
  if (set_elems >= kPoolElems) throw std::invalid_argument("bench_cuda_gemm: operands of " + std::to_string(set_elems) + " elements exceed the pool");
  const size_t a_off = (size_t(s) * set_elems) % (kPoolElems - set_elems);
  const size_t b_off = a_off + a_elems + 256;
  p.m = sh.m, p.n = sh.n, p.k = sh.k;
  p.a = base + a_off * es, p.trans_a = sh.tn, p.lda = sh.tn ? sh.m : sh.k;
  p.split_k = sh.split_k;
  p.b = base + b_off * es, p.trans_b = nt, p.ldb = nt ? sh.k : sh.n;
  p.c = c, p.ldc = sh.n;
  p.a_type = p.b_type = in;
  p.c_type = result_type(dtype);
  p.allow_tf32 = dtype == "tf32";
  return p;
}

void run(benchmark::State& state, GemmVariant v, Shape sh, std::string dtype, bool nt) {
  if (!vigt::cuda::available()) {
    state.SkipWithError("no CUDA device on this machine");
    return;
  }
  const DType out = result_type(dtype);
  const size_t c_bytes = size_t(sh.m * sh.n) * vigt::dtype_size(out);
  std::vector<void*> cs(kSets + 1, nullptr);
  for (auto& c : cs) VIGT_CUDA_CHECK(cudaMalloc(&c, c_bytes));
  std::vector<GemmParams> ps;
  try {
    for (int s = 0; s < kSets; ++s) ps.push_back(params(sh, dtype, nt, s, cs[size_t(s)]));
  } catch (const std::exception& e) {
    state.SkipWithError(e.what());
    for (auto c : cs) cudaFree(c);
    return;
  }
  if (!vigt::cuda::gemm_supports(ps[0], v)) {
    state.SkipWithError("variant not available on this build/device");
    for (auto c : cs) cudaFree(c);
    return;
  }
  cudaEvent_t e0, e1;
  VIGT_CUDA_CHECK(cudaEventCreate(&e0));
  VIGT_CUDA_CHECK(cudaEventCreate(&e1));
  for (int w = 0; w < kWarmup; ++w) vigt::cuda::gemm(ps[size_t(w % kSets)], v);
  VIGT_CUDA_CHECK(cudaDeviceSynchronize());
  int s = 0;
  double host_s = 0;
  for (auto _ : state) {
    VIGT_CUDA_CHECK(cudaEventRecord(e0));
    const auto h0 = std::chrono::steady_clock::now();
    for (int r = 0; r < kInner; ++r) {
      vigt::cuda::gemm(ps[size_t(s)], v);
      s = (s + 1) % kSets;
    }
    host_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - h0).count();
    VIGT_CUDA_CHECK(cudaEventRecord(e1));
    VIGT_CUDA_CHECK(cudaEventSynchronize(e1));
    float ms = 0;
    VIGT_CUDA_CHECK(cudaEventElapsedTime(&ms, e0, e1));
    state.SetIterationTime(double(ms) * 1e-3 / kInner);
  }
  // Host time to issue one product: when it reaches the GPU time, the GPU waits for launches.
  state.counters["host_us"] = host_s * 1e6 / double(state.iterations() * kInner);
  state.counters["TFLOPS"] = benchmark::Counter(2.0 * double(sh.m) * double(sh.n) * double(sh.k) * 1e-12,
                                                benchmark::Counter::kIsIterationInvariantRate);
  if (v != GemmVariant::cublas && vigt::cuda::gemm_have_cublas()) {
    GemmParams ref = ps[0];
    ref.c = cs[kSets];
    vigt::cuda::gemm(ps[0], v);
    vigt::cuda::gemm(ref, GemmVariant::cublas);
    VIGT_CUDA_CHECK(cudaDeviceSynchronize());
    const auto got = download(ps[0].c, out, size_t(sh.m * sh.n)), want = download(ref.c, out, size_t(sh.m * sh.n));
    double num = 0, den = 0;
    for (size_t i = 0; i < got.size(); ++i) {
      num += (got[i] - want[i]) * (got[i] - want[i]);
      den += want[i] * want[i];
    }
    state.counters["rel_err"] = std::sqrt(num / den);
  }
  cudaEventDestroy(e0);
  cudaEventDestroy(e1);
  for (auto c : cs) cudaFree(c);
}

std::string shape_name(const Shape& s) {
  return std::to_string(s.m) + "x" + std::to_string(s.n) + "x" + std::to_string(s.k);
}

void reg(GemmVariant v, const Shape& sh, const std::string& dtype, bool nt, int iterations) {
  const std::string name = (v == GemmVariant::cublas ? std::string("cublas")
                                                      : std::string("vigt/") + vigt::cuda::gemm_variant_name(v)) +
                           (sh.split_k == 1 ? "-nosplit" : "") + "/" + dtype + "/" + (sh.tn ? "T" : "N") + (nt ? "T" : "N") +
                           "/" + shape_name(sh);
  benchmark::RegisterBenchmark(name.c_str(), [=](benchmark::State& st) { run(st, v, sh, dtype, nt); })
      ->UseManualTime()
      ->Iterations(iterations)
      ->Unit(benchmark::kMicrosecond);
}

int register_all() {
  const Shape shapes[] = {{1878, 3072, 1024}, {1878, 4096, 1024}, {1878, 1024, 4096}, {1024, 1024, 1024}};
  for (const Shape& sh : shapes) {
    for (bool nt : {false, true}) {
      reg(GemmVariant::cublas, sh, "bf16", nt, 50);
      reg(GemmVariant::wgmma_bf16, sh, "bf16", nt, 50);
      reg(GemmVariant::mma_bf16, sh, "bf16", nt, 50);
    }
    reg(GemmVariant::cublas, sh, "bf16f32", true, 50);
    reg(GemmVariant::wgmma_bf16, sh, "bf16f32", true, 50);
    reg(GemmVariant::cublas, sh, "tf32", false, 50);
    reg(GemmVariant::mma_tf32, sh, "tf32", false, 50);
    reg(GemmVariant::cublas, sh, "f32", false, 10);
    reg(GemmVariant::register_tiled, sh, "f32", false, 10);
    reg(GemmVariant::register_tiled, sh, "bf16", false, 10);
  }
  // The decoder's Linears under autocast: 300K points through 32 -> 32 (the residual blocks) and the five
  // feature projections as one 512 -> 160 product. Memory-bound: ~20 us and ~0.11 ms to read and write once.
  for (const Shape& sh : {Shape{300000, 32, 32}, Shape{300000, 160, 512}}) {
    reg(GemmVariant::cublas, sh, "bf16f32", true, 20);
    reg(GemmVariant::wgmma_bf16, sh, "bf16f32", true, 20);
  }
  // Split-K (GemmParams::split_k): the decoder's Linear weight gradient over 150K points (32 x 32 outputs:
  // one tile) and a DPT 3x3 convolution's weight gradient over a 128^2 image (256 x 2304, K = 16384),
  // each by shape and unsplit, with cuBLAS.
  for (const Shape& base : {Shape{32, 32, 150000, true}, Shape{256, 2304, 16384, false}}) {
    const bool nt = !base.tn;
    for (const std::string dtype : {"tf32", "bf16"}) {
      const GemmVariant v = dtype == "bf16" ? GemmVariant::best : GemmVariant::mma_tf32;
      Shape unsplit = base;
      unsplit.split_k = 1;
      reg(GemmVariant::cublas, base, dtype, nt, 20);
      reg(v, base, dtype, nt, 20);
      reg(v, unsplit, dtype, nt, 20);
    }
  }
  const Shape small{1024, 1024, 1024};
  reg(GemmVariant::smem_tiled, small, "f32", false, 3);
  reg(GemmVariant::naive, small, "f32", false, 3);
  return 0;
}
const int registered = register_all();

}  // namespace

int main(int argc, char** argv) {
  (void)registered;
  if (vigt::cuda::available()) {
    benchmark::AddCustomContext("gpu", vigt::cuda::device_name());
    int v = 0;
    cudaRuntimeGetVersion(&v);
    benchmark::AddCustomContext("cuda_runtime", std::to_string(v));
  }
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
