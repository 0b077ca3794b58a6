// CUDA GEMM (kernels/cuda/gemm.h): every variant of the ladder against a CPU float64 reference on
// random data, for all four layouts, ragged sizes, batches (strided and broadcast), alpha/beta and the
// fused epilogues. Without a GPU (CI) the device cases say they skipped and pass; argument checks
// run everywhere.
//
// Tolerance, per element, against the f64 value v of the same (already rounded) inputs, with
// S = |alpha| * sum_k |a_ik b_kj| (the classic dot-product error bound, Higham's gamma_K):
//   exact f32 (CUDA-core variants, cuBLAS pedantic): (K + 8) u S, u = 2^-24: any summation order stays
//     under (K-1) u S; the +8 covers alpha, bias, residual and beta roundings.
//   bf16 inputs on tensor cores: (K + 8) 8u S. bf16 products are exact in f32; the factor 8 covers the
//     tensor cores' f32 accumulation, which does not round like IEEE adds (it aligns and truncates).
//   tf32: 2^-10 S + the bf16 term: each input is rounded to a 10-bit mantissa (relative error 2^-11
//     each, 2^-10 for the product).
//   plus 4u |v| (+ 2^-8 |v| when C is bf16: one round-to-nearest to 8 bits is 2^-9 |v|), plus 4u times
//   |bias|, |residual| and |beta C| (each added once). GELU multiplies the error before it by at most 1.13
//   (max of its derivative), bounded by 1.2 here.
// A wrong index or a missed tile gives errors of order S itself, 100x or more above every bound here.
#include <doctest/doctest.h>

#include <cuda_runtime.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "kernels/cuda/gemm.h"
#include "kernels/cuda/runtime.h"

using namespace vigt;
using cuda::GemmEpilogue;
using cuda::GemmParams;
using cuda::GemmVariant;

namespace {

uint16_t to_bf16(float f) {
  uint32_t u;
  std::memcpy(&u, &f, 4);
  u += 0x7FFF + ((u >> 16) & 1);  // round to nearest even (finite inputs only)
  return uint16_t(u >> 16);
}
float from_bf16(uint16_t h) {
  const uint32_t u = uint32_t(h) << 16;
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

struct DeviceBuffer {
  void* ptr = nullptr;
  explicit DeviceBuffer(size_t bytes) { VIGT_CUDA_CHECK(cudaMalloc(&ptr, std::max<size_t>(bytes, 16))); }
  ~DeviceBuffer() { cudaFree(ptr); }
  DeviceBuffer(const DeviceBuffer&) = delete;
  DeviceBuffer& operator=(const DeviceBuffer&) = delete;
};

// Host values (already representable in `t`) and their device copy in `t`.
struct Array {
  std::vector<float> host;
  DType type;
  DeviceBuffer dev;
  Array(std::vector<float> v, DType t) : host(std::move(v)), type(t), dev(host.size() * dtype_size(t)) { upload(); }
  void upload() {
    if (type == DType::bf16) {
      std::vector<uint16_t> h(host.size());
      for (size_t i = 0; i < host.size(); ++i) h[i] = to_bf16(host[i]);
      VIGT_CUDA_CHECK(cudaMemcpy(dev.ptr, h.data(), h.size() * 2, cudaMemcpyHostToDevice));
    } else {
      VIGT_CUDA_CHECK(cudaMemcpy(dev.ptr, host.data(), host.size() * 4, cudaMemcpyHostToDevice));
    }
  }
  std::vector<float> download() const {
    std::vector<float> out(host.size());
    if (type == DType::bf16) {
      std::vector<uint16_t> h(host.size());
      VIGT_CUDA_CHECK(cudaMemcpy(h.data(), dev.ptr, h.size() * 2, cudaMemcpyDeviceToHost));
      for (size_t i = 0; i < h.size(); ++i) out[i] = from_bf16(h[i]);
    } else {
      VIGT_CUDA_CHECK(cudaMemcpy(out.data(), dev.ptr, out.size() * 4, cudaMemcpyDeviceToHost));
    }
    return out;
  }
};

std::vector<float> random_values(size_t n, DType t, std::mt19937& rng) {
  std::uniform_real_distribution<float> dist(-1.0f, 1.0f);
  std::vector<float> v(n);
  for (float& x : v) {
    x = dist(rng);
    if (t == DType::bf16) x = from_bf16(to_bf16(x));
  }
  return v;
}

int64_t round_up(int64_t x, int64_t q) { return (x + q - 1) / q * q; }

struct Case {
  int64_t m, n, k, batch = 1;
  bool ta = false, tb = false;
  DType in = DType::f32, out = DType::f32;
  float alpha = 1.0f, beta = 0.0f;
  GemmEpilogue epilogue = GemmEpilogue::none;
  bool broadcast_b = false;  // stride_b = 0: one B for every batch entry
  bool odd_ld = false;       // leading dimensions not multiples of 16 bytes
  bool allow_tf32 = false;
  int split_k = 0;  // GemmParams::split_k
};

std::string describe(const Case& c, GemmVariant v) {
  return std::string(cuda::gemm_variant_name(v)) + " " + dtype_name(c.in) + "->" + dtype_name(c.out) + " " +
         (c.ta ? "T" : "N") + (c.tb ? "T" : "N") + " " + std::to_string(c.m) + "x" + std::to_string(c.n) + "x" +
         std::to_string(c.k) + " batch " + std::to_string(c.batch) + (c.broadcast_b ? " (B broadcast)" : "") +
         " alpha " + std::to_string(c.alpha) + " beta " + std::to_string(c.beta) + " epilogue " +
         std::to_string(int(c.epilogue)) + (c.odd_ld ? " odd ld" : "") +
         (c.split_k ? " split_k " + std::to_string(c.split_k) : "");
}

enum class Math { exact, bf16_tc, tf32 };

Math math_of(GemmVariant v, const Case& c) {
  if (v == GemmVariant::best) v = c.in == DType::bf16 ? GemmVariant::mma_bf16 : (c.allow_tf32 ? GemmVariant::mma_tf32 : GemmVariant::naive);
  switch (v) {
    case GemmVariant::mma_tf32: return Math::tf32;
    case GemmVariant::mma_bf16:
    case GemmVariant::wgmma_bf16: return Math::bf16_tc;
    case GemmVariant::cublas:
      return c.in == DType::bf16 ? Math::bf16_tc : (c.allow_tf32 ? Math::tf32 : Math::exact);
    default: return Math::exact;
  }
}

// Runs one product on the GPU and checks every element of C against the f64 reference, that the
// padding of C (columns n..ldc) is untouched, and that no element is left unwritten (NaN-poisoned C
// when beta == 0). Returns the worst error / bound ratio (< 1 passes).
double run_case(const Case& c, GemmVariant v, uint32_t seed) {
  std::mt19937 rng(seed);
  const int64_t align = c.odd_ld ? 1 : 8;
  const int64_t a_rows = c.ta ? c.k : c.m, a_cols = c.ta ? c.m : c.k;
  const int64_t b_rows = c.tb ? c.n : c.k, b_cols = c.tb ? c.k : c.n;
  const int64_t lda = round_up(a_cols, align) + (c.odd_ld ? 1 : 8), ldb = round_up(b_cols, align) + (c.odd_ld ? 3 : 16);
  const int64_t ldc = c.n + 3, ldr = c.n + 5;
  const int64_t sa = round_up(a_rows * lda + 8, 8), sb = c.broadcast_b ? 0 : round_up(b_rows * ldb + 8, 8);
  const int64_t sc = c.m * ldc + 7, sr = c.m * ldr + 1;
  const int64_t nb_b = c.broadcast_b ? 1 : c.batch;
  Array a(random_values(size_t(sa * c.batch), c.in, rng), c.in);
  Array b(random_values(size_t(std::max<int64_t>(sb, b_rows * ldb + 8) * nb_b), c.in, rng), c.in);
  const bool has_bias = c.epilogue == GemmEpilogue::bias || c.epilogue == GemmEpilogue::bias_gelu ||
                        c.epilogue == GemmEpilogue::bias_residual;
  const bool has_res = c.epilogue == GemmEpilogue::residual || c.epilogue == GemmEpilogue::bias_residual;
  Array bias(random_values(size_t(c.n + 1), c.out, rng), c.out);
  Array res(random_values(size_t(sr * c.batch + 1), c.out, rng), c.out);
  std::vector<float> c0 = random_values(size_t(sc * c.batch), c.out, rng);
  const float sentinel = 1536.0f;  // exact in bf16 and f32 (1.5 * 2^10)
  for (int64_t bt = 0; bt < c.batch; ++bt)
    for (int64_t i = 0; i < c.m; ++i)
      for (int64_t j = 0; j < ldc; ++j) {
        float& x = c0[size_t(bt * sc + i * ldc + j)];
        if (j >= c.n) x = sentinel;
        else if (c.beta == 0.0f) x = NAN;  // must be overwritten without being read
      }
  Array cm(c0, c.out);

  GemmParams p;
  p.m = c.m, p.n = c.n, p.k = c.k;
  p.a = a.dev.ptr, p.lda = lda, p.trans_a = c.ta;
  p.b = b.dev.ptr, p.ldb = ldb, p.trans_b = c.tb;
  p.c = cm.dev.ptr, p.ldc = ldc;
  p.alpha = c.alpha, p.beta = c.beta;
  p.a_type = p.b_type = c.in;
  p.c_type = c.out;
  p.allow_tf32 = c.allow_tf32;
  p.batch = c.batch, p.stride_a = sa, p.stride_b = sb, p.stride_c = sc;
  p.epilogue = c.epilogue;
  p.bias = has_bias ? bias.dev.ptr : nullptr;
  p.bias_type = c.out;
  p.residual = has_res ? res.dev.ptr : nullptr;
  p.ld_residual = ldr, p.stride_residual = sr;
  p.split_k = c.split_k;
  cuda::gemm(p, v);
  VIGT_CUDA_CHECK(cudaDeviceSynchronize());
  const std::vector<float> got = cm.download();

  const double u = std::ldexp(1.0, -24);
  const Math math = math_of(v, c);
  const double rel = math == Math::exact ? (c.k + 8) * u
                     : math == Math::bf16_tc ? (c.k + 8) * 8 * u
                                             : std::ldexp(1.0, -10) + (c.k + 8) * 8 * u;
  const double out_rel = 4 * u + (c.out == DType::bf16 ? std::ldexp(1.0, -8) : 0.0);
  double worst = 0.0;
  int64_t bad_count = 0;
  for (int64_t bt = 0; bt < c.batch; ++bt) {
    const float* ab = a.host.data() + bt * sa;
    const float* bb = b.host.data() + (c.broadcast_b ? 0 : bt * sb);
    for (int64_t i = 0; i < c.m; ++i) {
      for (int64_t j = 0; j < ldc; ++j) {
        const float g = got[size_t(bt * sc + i * ldc + j)];
        if (j >= c.n) {
          if (g != sentinel) ++bad_count;
          continue;
        }
        double dot = 0.0, mag = 0.0;
        for (int64_t kk = 0; kk < c.k; ++kk) {
          const double x = c.ta ? ab[kk * lda + i] : ab[i * lda + kk];
          const double y = c.tb ? bb[j * ldb + kk] : bb[kk * ldb + j];
          dot += x * y;
          mag += std::fabs(x * y);
        }
        double vref = double(c.alpha) * dot;
        double err_in = rel * std::fabs(double(c.alpha)) * mag, added = 0.0;
        if (has_bias) {
          vref += bias.host[size_t(j)];
          added += std::fabs(bias.host[size_t(j)]);
        }
        if (c.epilogue == GemmEpilogue::bias_gelu) {
          vref = 0.5 * vref * (1.0 + std::erf(vref / std::sqrt(2.0)));
          err_in *= 1.2;
        }
        if (has_res) {
          const double r = res.host[size_t(bt * sr + i * ldr + j)];
          vref += r;
          added += std::fabs(r);
        }
        if (c.beta != 0.0f) {
          const double old = double(c.beta) * c0[size_t(bt * sc + i * ldc + j)];
          vref += old;
          added += std::fabs(old);
        }
        const double bound = err_in + out_rel * std::fabs(vref) + 4 * u * added + 1e-30;
        const double err = std::fabs(double(g) - vref);
        if (!(err <= bound)) {  // NaN (unwritten) fails too
          if (bad_count < 5)
            MESSAGE(describe(c, v) << ": C[" << bt << "," << i << "," << j << "] = " << g << ", want " << vref
                                   << " (bound " << bound << ")");
          ++bad_count;
        }
        worst = std::max(worst, std::isnan(err) ? 1e30 : err / bound);
      }
    }
  }
  INFO(describe(c, v), " worst err/bound ", worst);
  CHECK(bad_count == 0);
  return worst;
}

bool skip_without_gpu() {
  if (cuda::available()) return false;
  MESSAGE("skipped: no CUDA device on this machine");
  return true;
}

// Whether `v` takes case c's inputs on this device (wgmma needs sm_90a; cuBLAS may be absent).
bool runnable(const Case& c, GemmVariant v) {
  GemmParams p;
  p.a_type = p.b_type = c.in;
  p.c_type = c.out;
  p.epilogue = c.epilogue;
  p.allow_tf32 = c.allow_tf32;
  alignas(16) static float dummy[4];
  p.a = p.b = dummy;
  p.lda = p.ldb = 8;
  p.stride_a = p.stride_b = 8;
  p.k = 1;
  return cuda::gemm_supports(p, v);
}

std::vector<GemmVariant> variants_for(DType in) {
  if (in == DType::bf16)
    return {GemmVariant::naive, GemmVariant::smem_tiled, GemmVariant::register_tiled, GemmVariant::mma_bf16,
            GemmVariant::wgmma_bf16, GemmVariant::best, GemmVariant::cublas};
  return {GemmVariant::naive, GemmVariant::smem_tiled, GemmVariant::register_tiled, GemmVariant::mma_tf32,
          GemmVariant::best, GemmVariant::cublas};
}

// Sizes that are multiples of no tile, single elements, one tile exactly, and several tiles in each
// dimension with a K tail.
const int64_t kShapes[][3] = {{1, 1, 1}, {37, 53, 29}, {128, 128, 64}, {130, 257, 100}, {263, 140, 333}};

void ladder(DType in, DType out, bool allow_tf32) {
  uint32_t seed = 1;
  for (GemmVariant v : variants_for(in)) {
    Case probe;
    probe.in = in, probe.out = out, probe.allow_tf32 = allow_tf32;
    if (!runnable(probe, v)) {
      MESSAGE("variant " << cuda::gemm_variant_name(v) << " not available here (" << dtype_name(in) << "), skipped");
      continue;
    }
    for (const auto& s : kShapes)
      for (int layout = 0; layout < 4; ++layout) {
        Case c = probe;
        c.m = s[0], c.n = s[1], c.k = s[2];
        c.ta = layout & 2, c.tb = layout & 1;
        c.batch = (s[0] == 130) ? 3 : 1;
        if (s[0] == 37) c.alpha = -0.75f, c.beta = 0.5f;
        run_case(c, v, seed++);
      }
  }
}

}  // namespace

TEST_CASE("cuda/gemm/ladder f32 exact, all layouts, ragged, batched") {
  if (skip_without_gpu()) return;
  ladder(DType::f32, DType::f32, false);
}

TEST_CASE("cuda/gemm/ladder f32 with tf32 allowed") {
  if (skip_without_gpu()) return;
  ladder(DType::f32, DType::f32, true);
}

TEST_CASE("cuda/gemm/ladder bf16 inputs, f32 and bf16 outputs") {
  if (skip_without_gpu()) return;
  ladder(DType::bf16, DType::f32, false);
  ladder(DType::bf16, DType::bf16, false);
}

TEST_CASE("cuda/gemm/epilogues bias, bias+gelu, residual, bias+residual, alpha/beta") {
  if (skip_without_gpu()) return;
  uint32_t seed = 1000;
  for (DType in : {DType::f32, DType::bf16})
    for (DType out : {DType::f32, DType::bf16})
      for (GemmVariant v : variants_for(in)) {
        if (v == GemmVariant::cublas) continue;  // plain products only
        for (GemmEpilogue ep : {GemmEpilogue::bias, GemmEpilogue::bias_gelu, GemmEpilogue::residual, GemmEpilogue::bias_residual}) {
          Case c;
          c.in = in, c.out = out, c.epilogue = ep, c.allow_tf32 = true;
          if (!runnable(c, v)) continue;
          c.m = 150, c.n = 136, c.k = 72, c.batch = 2;
          c.ta = seed & 1, c.tb = seed & 2;
          c.alpha = 1.5f, c.beta = ep == GemmEpilogue::residual ? 0.25f : 0.0f;
          run_case(c, v, seed++);
        }
      }
}

// More output tiles than the GPU has SMs (several waves; a persistent kernel walks several tiles a
// block, with its stage ring wrapping inside tiles at k = 520 and across them at k = 72), over a batch.
TEST_CASE("cuda/gemm/more tiles than SMs, every layout, batched, with an epilogue") {
  if (skip_without_gpu()) return;
  uint32_t seed = 1500;
  for (GemmVariant v : variants_for(DType::bf16)) {
    if (v == GemmVariant::naive || v == GemmVariant::smem_tiled) continue;
    for (int layout = 0; layout < 4; ++layout)
      for (const auto& [m, n, k, batch] : {std::array<int64_t, 4>{1030, 1100, 72, 2}, std::array<int64_t, 4>{1600, 1400, 520, 1}}) {
        Case c;
        c.in = DType::bf16, c.out = layout % 2 ? DType::bf16 : DType::f32;
        c.m = m, c.n = n, c.k = k, c.batch = batch;
        c.ta = layout & 2, c.tb = layout & 1;
        c.epilogue = k == 72 ? GemmEpilogue::bias_residual : GemmEpilogue::none;
        c.alpha = k == 72 ? 1.5f : 1.0f;
        if (!runnable(c, v)) continue;
        run_case(c, v, seed++);
      }
  }
}

TEST_CASE("cuda/gemm/long K keeps the argued accumulation error") {
  if (skip_without_gpu()) return;
  uint32_t seed = 2000;
  for (DType in : {DType::f32, DType::bf16})
    for (GemmVariant v : variants_for(in)) {
      Case c;
      c.in = in, c.out = DType::f32, c.allow_tf32 = true;
      if (!runnable(c, v) || v == GemmVariant::naive || v == GemmVariant::smem_tiled) continue;
      c.m = 200, c.n = 136, c.k = 4096;
      run_case(c, v, seed++);
    }
}

// Split-K (GemmParams::split_k): chunk sums in order, the epilogue applied once after them. A Linear's
// weight gradient over many points (32 x 32 outputs, K = 150001: one output tile, and a K that is no
// multiple of the chunk, so the remainder chunk runs too) by shape; forced splits with alpha, beta and
// each epilogue; the bound is the same (k + 8) u as unsplit, since any order of summation stays in it.
TEST_CASE("cuda/gemm/split-K: few output tiles and a long K, by shape and forced, every epilogue") {
  if (skip_without_gpu()) return;
  uint32_t seed = 3000;
  for (DType in : {DType::f32, DType::bf16})
    for (GemmVariant v : {GemmVariant::best, GemmVariant::register_tiled, in == DType::bf16 ? GemmVariant::mma_bf16 : GemmVariant::mma_tf32}) {
      Case c;
      c.in = in, c.out = DType::f32, c.allow_tf32 = v != GemmVariant::register_tiled;
      if (!runnable(c, v)) continue;
      c.m = 32, c.n = 32, c.k = 150001, c.ta = true;  // dW = g^T x
      run_case(c, v, seed++);
      for (GemmEpilogue ep : {GemmEpilogue::none, GemmEpilogue::bias_gelu, GemmEpilogue::bias_residual}) {
        Case f = c;
        f.m = 37, f.n = 53, f.k = 2000, f.ta = false, f.tb = true, f.split_k = 3, f.epilogue = ep;
        f.alpha = -0.75f, f.beta = 0.5f, f.out = ep == GemmEpilogue::none ? DType::f32 : in;
        run_case(f, v, seed++);
      }
    }
}

TEST_CASE("cuda/gemm/split-K is deterministic and refuses a negative split_k") {
  if (skip_without_gpu()) return;
  const int64_t m = 48, n = 40, k = 60000;
  std::mt19937 rng(7);
  Array a(random_values(size_t(k * m), DType::f32, rng), DType::f32), b(random_values(size_t(k * n), DType::f32, rng), DType::f32);
  Array c1(std::vector<float>(size_t(m * n), 0.0f), DType::f32), c2(std::vector<float>(size_t(m * n), 0.0f), DType::f32);
  GemmParams p;
  p.m = m, p.n = n, p.k = k;
  p.a = a.dev.ptr, p.lda = m, p.trans_a = true;
  p.b = b.dev.ptr, p.ldb = n;
  p.c = c1.dev.ptr, p.ldc = n;
  cuda::gemm(p);
  p.c = c2.dev.ptr;
  cuda::gemm(p);
  VIGT_CUDA_CHECK(cudaDeviceSynchronize());
  CHECK(c1.download() == c2.download());
  p.split_k = -1;
  CHECK_THROWS_WITH_AS(cuda::gemm(p), doctest::Contains("split_k"), std::invalid_argument);
}

TEST_CASE("cuda/gemm/broadcast B (stride 0) over a batch") {
  if (skip_without_gpu()) return;
  uint32_t seed = 3000;
  for (DType in : {DType::f32, DType::bf16})
    for (GemmVariant v : variants_for(in)) {
      Case c;
      c.in = in, c.out = in, c.allow_tf32 = true;
      if (!runnable(c, v)) continue;
      c.m = 70, c.n = 96, c.k = 40, c.batch = 4, c.broadcast_b = true, c.tb = true;
      run_case(c, v, seed++);
    }
}

TEST_CASE("cuda/gemm/misaligned leading dimensions fall back under best") {
  if (skip_without_gpu()) return;
  for (DType in : {DType::f32, DType::bf16}) {
    Case c;
    c.in = in, c.out = DType::f32, c.odd_ld = true, c.allow_tf32 = true;
    c.m = 65, c.n = 33, c.k = 47;
    run_case(c, GemmVariant::best, 4000 + int(in));
    run_case(c, GemmVariant::register_tiled, 4100 + int(in));
  }
}

TEST_CASE("cuda/gemm/bad arguments are refused with the field named") {
  alignas(16) static float buf[64];
  GemmParams p;
  p.m = 4, p.n = 4, p.k = 4;
  p.a = p.b = buf;
  p.c = buf;
  p.lda = p.ldb = p.ldc = 4;
  auto fails_with = [&](GemmParams q, GemmVariant v, const char* what) {
    CHECK_THROWS_WITH_AS(cuda::gemm(q, v), doctest::Contains(what), std::invalid_argument);
  };
  {
    GemmParams q = p;
    q.lda = 3;
    fails_with(q, GemmVariant::naive, "lda 3");
  }
  {
    GemmParams q = p;
    q.n = 8, q.ldc = 8;
    fails_with(q, GemmVariant::naive, "ldb 4 < stored width 8");
  }
  {
    GemmParams q = p;
    q.b_type = DType::bf16;
    fails_with(q, GemmVariant::naive, "b_type");
  }
  {
    GemmParams q = p;
    q.epilogue = GemmEpilogue::bias_gelu;
    fails_with(q, GemmVariant::naive, "needs a bias");
  }
  {
    GemmParams q = p;
    q.batch = 2, q.stride_a = q.stride_b = 16;
    fails_with(q, GemmVariant::naive, "stride_c == 0");
  }
  {
    GemmParams q = p;
    q.m = -1;
    fails_with(q, GemmVariant::naive, "negative size");
  }
  fails_with(p, GemmVariant::mma_bf16, "mma_bf16 cannot run");
  {
    GemmParams q = p;
    q.a_type = q.b_type = DType::bf16;
    fails_with(q, GemmVariant::mma_tf32, "mma_tf32 cannot run");
  }
}
