// Entry points of the CPU GEMM: argument checks, variant and ISA dispatch, thread count, batching.
#include "kernels/cpu/gemm.h"

#include <omp.h>

#include <algorithm>
#include <cstdlib>
#include <stdexcept>
#include <string>

#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/gemm_internal.h"

namespace vigt::cpu {
namespace {

using gemm_detail::GemmArgs;

[[noreturn]] void fail(const char* fn, const std::string& what) {
  throw std::invalid_argument(std::string("kernels/cpu/gemm.cpp: ") + fn + ": " + what);
}

void check_args(const char* fn, Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, const void* a, int64_t lda,
                const void* b, int64_t ldb, const void* c, int64_t ldc) {
  if (m < 0 || n < 0 || k < 0)
    fail(fn, "negative size m=" + std::to_string(m) + " n=" + std::to_string(n) + " k=" + std::to_string(k));
  const int64_t a_cols = ta == Trans::no ? k : m;
  const int64_t b_cols = tb == Trans::no ? n : k;
  if (m > 0 && k > 0 && lda < a_cols)
    fail(fn, "lda=" + std::to_string(lda) + " is smaller than the stored width " + std::to_string(a_cols));
  if (k > 0 && n > 0 && ldb < b_cols)
    fail(fn, "ldb=" + std::to_string(ldb) + " is smaller than the stored width " + std::to_string(b_cols));
  if (m > 0 && n > 0 && ldc < n) fail(fn, "ldc=" + std::to_string(ldc) + " is smaller than n=" + std::to_string(n));
  if (m > 0 && n > 0 && c == nullptr) fail(fn, "C is null");
  if (m > 0 && n > 0 && k > 0 && (a == nullptr || b == nullptr)) fail(fn, "A or B is null");
}

template <typename T>
GemmArgs<T> make_args(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, T alpha, const T* a, int64_t lda,
                      const T* b, int64_t ldb, T beta, T* c, int64_t ldc) {
  GemmArgs<T> g;
  g.m = m, g.n = n, g.k = k, g.alpha = alpha, g.beta = beta, g.c = c, g.ldc = ldc;
  g.a = a, g.rs_a = ta == Trans::no ? lda : 1, g.cs_a = ta == Trans::no ? 1 : lda;
  g.b = b, g.rs_b = tb == Trans::no ? ldb : 1, g.cs_b = tb == Trans::no ? 1 : ldb;
  return g;
}

// C = beta * C (+ bias) for the degenerate products (k == 0 or alpha == 0), where A and B are not read.
template <typename T>
void scale_c(const GemmArgs<T>& g) {
  for (int64_t i = 0; i < g.m; ++i) {
    T* row = g.c + i * g.ldc;
    for (int64_t j = 0; j < g.n; ++j) row[j] = (g.beta == T(0) ? T(0) : g.beta * row[j]) + (g.bias ? g.bias[j] : T(0));
  }
}

// Below this many flops one thread wins: an OpenMP fork/join costs a few microseconds, which at
// ~200 GFLOP/s is ~1 MFLOP of work (BLIS PR #942 adds the same kind of cutoff).
constexpr double kParallelMinFlops = 4.0e6;
// Each extra thread should get at least this much work.
constexpr double kFlopsPerThread = 2.0e6;
// ... and this many output tiles (12 x 32, the AVX-512 sgemm tile). Threads split the tiles, never K,
// so every element's sum is the same at any thread count; but a product of few tiles gains nothing
// from a second thread except the barriers of every K block: a Linear's weight gradient 32 x 32 over
// 8192 points (3 tiles, TN) took 134 us on 1 thread and 308 us on 2 (Zen 5, quiet); 32 x 256 (24
// tiles) 1267 and 620 us.
constexpr int64_t kTilesPerThread = 8;

int gemm_threads(int64_t m, int64_t n, int64_t k) {
  if (omp_in_parallel()) return 1;
  const double flops = 2.0 * double(m) * double(n) * double(k);
  if (flops < kParallelMinFlops) return 1;
  const int64_t tiles = ((m + 11) / 12) * ((n + 31) / 32);
  const int64_t by_tiles = std::max<int64_t>(1, tiles / kTilesPerThread);
  const int max_threads = omp_get_max_threads();
  return int(std::max<int64_t>(1, std::min<int64_t>({int64_t(max_threads), int64_t(flops / kFlopsPerThread), by_tiles})));
}

// The no-pack path pays off when packing would cost a sizeable share of the math: few columns (each A
// element is used only n times) or an A small enough to stay in L2 while it is re-read once per
// 32-column strip. k is bounded so a k x 32 strip of B stays in L1/L2. But a strip of an unpacked B
// is k rows ldb apart: past ~1024 columns each row sits on its own 4 KiB page, the prefetcher loses
// the stream and the strip reads at page-walk speed (32x288 by 288x16384, the tiny model's 3x3
// 32 -> 32 conv at 128^2, ran at 24 GFLOP/s here), while packing B costs only 1/(2m) of the math.
bool use_direct(const GemmArgs<float>& g) {
  if (active_isa() != Isa::avx512) return false;
  if (g.k > gemm_detail::kDirectMaxK) return false;
  return g.n <= 64 || (g.m * g.k <= 64 * 1024 && g.n <= 1024);
}

// Columns [j0, j1) of the product as a product of its own (B, C and the bias start at column j0).
GemmArgs<float> column_range(const GemmArgs<float>& g, int64_t j0, int64_t j1) {
  GemmArgs<float> sub = g;
  sub.n = j1 - j0;
  sub.b = g.b + j0 * g.cs_b;
  sub.c = g.c + j0;
  sub.bias = g.bias ? g.bias + j0 : nullptr;
  return sub;
}

// B stored n x k is packed (small here: k <= 512) instead of gathered in the kernel; null when B is
// read in place. The panels live in the calling thread's scratch.
const float* pack_b_for_direct(const GemmArgs<float>& g) {
  if (g.cs_b == 1) return nullptr;
  const int64_t strips = (g.n + 31) / 32;
  float* panels = static_cast<float*>(gemm_detail::thread_scratch(
      gemm_detail::Scratch::b_transposed, sizeof(float) * size_t(strips * 32 * g.k + gemm_detail::kPackSlack)));
  for (int64_t s = 0; s < strips; ++s)
    gemm_detail::sgemm_pack_b_avx512(g, s * 32, std::min<int64_t>(32, g.n - s * 32), 0, g.k, panels + s * 32 * g.k);
  return panels;
}

void sgemm_direct(const GemmArgs<float>& g, int threads) {
  const int64_t row_tiles = (g.m + 11) / 12, strips = (g.n + 31) / 32;
  if (threads <= 1 || (row_tiles < 2 && strips < 2)) {
    gemm_detail::sgemm_direct_avx512(g, 0, g.m, pack_b_for_direct(g));
    return;
  }
  // A B that must be packed, or too few row tiles to share: the threads split the column strips and
  // each packs only the panels it reads. Splitting the rows would pack all of B on one thread first
  // (a Linear's transposed weight): at 21 x 576 x 192 that serial pack made 2 threads slower than 1.
  // Strips start at multiples of 32 and rows at multiples of 12 either way, so every element is the
  // same FMA chain at any thread count.
  if (strips >= 2 && (g.cs_b != 1 || row_tiles < 2 * threads)) {
#pragma omp parallel num_threads(threads)
    {
      const int rank = omp_get_thread_num(), team = omp_get_num_threads();
      const int64_t s0 = strips * rank / team, s1 = strips * (rank + 1) / team;
      if (s1 > s0) {
        const GemmArgs<float> sub = column_range(g, s0 * 32, std::min(g.n, s1 * 32));
        gemm_detail::sgemm_direct_avx512(sub, 0, sub.m, pack_b_for_direct(sub));
      }
    }
    return;
  }
  const float* b_panels = pack_b_for_direct(g);
#pragma omp parallel num_threads(threads)
  {
    const int rank = omp_get_thread_num(), team = omp_get_num_threads();
    const int64_t t0 = row_tiles * rank / team, t1 = row_tiles * (rank + 1) / team;
    if (t1 > t0) gemm_detail::sgemm_direct_avx512(g, t0 * 12, std::min(g.m, t1 * 12), b_panels);
  }
}

gemm_detail::PackedKernel<float> portable_kernel() {
  gemm_detail::PackedKernel<float> pk;
  pk.kernel = gemm_detail::sgemm_ukernel_portable;
  pk.bs = sgemm_portable_block_sizes();
  return pk;
}

void sgemm_simd(const GemmArgs<float>& g, int threads) {
  const Isa isa = active_isa();
  gemm_detail::PackedKernel<float> pk = portable_kernel();
  if (isa == Isa::avx512) {
    pk.kernel = gemm_detail::sgemm_ukernel_avx512;
    pk.pack_a = gemm_detail::sgemm_pack_a_avx512;
    pk.pack_b = gemm_detail::sgemm_pack_b_avx512;
    pk.bs = sgemm_block_sizes(isa);
  } else if (isa == Isa::avx2) {
    pk.kernel = gemm_detail::sgemm_ukernel_avx2;
    pk.bs = sgemm_block_sizes(isa);
  }
  gemm_detail::gemm_packed(g, pk, threads);
}

void sgemm_run(const GemmArgs<float>& g, GemmVariant variant) {
  if (g.m == 0 || g.n == 0) return;
  if (g.k == 0 || g.alpha == 0.0f) return scale_c(g);
  switch (variant) {
    case GemmVariant::naive: return gemm_detail::gemm_naive(g);
    case GemmVariant::blocked: return gemm_detail::gemm_blocked(g, sgemm_portable_block_sizes());
    case GemmVariant::packed: return gemm_detail::gemm_packed(g, portable_kernel(), gemm_threads(g.m, g.n, g.k));
    case GemmVariant::simd: return sgemm_simd(g, gemm_threads(g.m, g.n, g.k));
    case GemmVariant::best:
      if (use_direct(g)) return sgemm_direct(g, gemm_threads(g.m, g.n, g.k));
      return sgemm_simd(g, gemm_threads(g.m, g.n, g.k));
  }
  fail("sgemm", "unknown GemmVariant " + std::to_string(int(variant)));
}

void dgemm_run(const GemmArgs<double>& g) {
  if (g.m == 0 || g.n == 0) return;
  if (g.k == 0 || g.alpha == 0.0) return scale_c(g);
  gemm_detail::PackedKernel<double> pk;
  const Isa isa = active_isa();
  pk.kernel = isa == Isa::avx512 ? gemm_detail::dgemm_ukernel_avx512 : gemm_detail::dgemm_ukernel_portable;
  pk.bs = dgemm_block_sizes(isa);
  gemm_detail::gemm_packed(g, pk, gemm_threads(g.m, g.n, g.k));
}

// Batched outputs must not overlap, or products would race (and the result would depend on order).
void check_batch(const char* fn, int64_t m, int64_t n, int64_t ldc, int64_t stride_c, int64_t batch) {
  if (batch < 0) fail(fn, "negative batch " + std::to_string(batch));
  if (batch > 1 && m > 0 && n > 0 && std::llabs(stride_c) < (m - 1) * ldc + n)
    fail(fn, "stride_c=" + std::to_string(stride_c) + " makes the " + std::to_string(m) + "x" + std::to_string(n) +
                 " outputs overlap");
}

// Many small products: one per thread at a time beats splitting each (no barriers, no shared panels).
bool batch_parallel(int64_t m, int64_t n, int64_t k, int64_t batch) {
  if (omp_in_parallel() || batch < 2 || omp_get_max_threads() < 2) return false;
  const double flops = 2.0 * double(m) * double(n) * double(k);
  return flops < 6.4e7 && flops * double(batch) >= kParallelMinFlops;
}

}  // namespace

void sgemm(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, float alpha, const float* a, int64_t lda,
           const float* b, int64_t ldb, float beta, float* c, int64_t ldc, GemmVariant variant) {
  check_args("sgemm", ta, tb, m, n, k, a, lda, b, ldb, c, ldc);
  sgemm_run(make_args(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc), variant);
}

void dgemm(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, double alpha, const double* a, int64_t lda,
           const double* b, int64_t ldb, double beta, double* c, int64_t ldc) {
  check_args("dgemm", ta, tb, m, n, k, a, lda, b, ldb, c, ldc);
  dgemm_run(make_args(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc));
}

void sgemm_bias(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, float alpha, const float* a, int64_t lda,
                const float* b, int64_t ldb, float beta, float* c, int64_t ldc, const float* bias, GemmVariant variant) {
  check_args("sgemm_bias", ta, tb, m, n, k, a, lda, b, ldb, c, ldc);
  if (m > 0 && n > 0 && bias == nullptr) fail("sgemm_bias", "bias is null");
  GemmArgs<float> g = make_args(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
  g.bias = bias;
  sgemm_run(g, variant);
}

void dgemm_bias(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, double alpha, const double* a, int64_t lda,
                const double* b, int64_t ldb, double beta, double* c, int64_t ldc, const double* bias) {
  check_args("dgemm_bias", ta, tb, m, n, k, a, lda, b, ldb, c, ldc);
  if (m > 0 && n > 0 && bias == nullptr) fail("dgemm_bias", "bias is null");
  GemmArgs<double> g = make_args(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
  g.bias = bias;
  dgemm_run(g);
}

void sgemm_batched(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, float alpha, const float* a, int64_t lda,
                   int64_t stride_a, const float* b, int64_t ldb, int64_t stride_b, float beta, float* c, int64_t ldc,
                   int64_t stride_c, int64_t batch, GemmVariant variant) {
  check_args("sgemm_batched", ta, tb, m, n, k, a, lda, b, ldb, c, ldc);
  check_batch("sgemm_batched", m, n, ldc, stride_c, batch);
  const GemmArgs<float> g0 = make_args(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
  // op(B)'s storage: k rows of B (or n rows of B^T), ldb apart.
  const int64_t b_rows = tb == Trans::no ? k : n, b_cols = tb == Trans::no ? n : k;
  const int64_t b_bytes = int64_t(sizeof(float)) * ((b_rows - 1) * ldb + b_cols);
  auto one = [&](int64_t i) {
    GemmArgs<float> g = g0;
    g.a = a + i * stride_a, g.b = b + i * stride_b, g.c = c + i * stride_c;
    if (stride_b != 0 && i + 1 < batch && k > 0 && n > 0) {  // a hint for the no-pack path (gemm_internal.h)
      g.prefetch_next = b + (i + 1) * stride_b;
      g.prefetch_next_bytes = b_bytes;
    }
    sgemm_run(g, variant);
  };
  if (batch_parallel(m, n, k, batch)) {
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < batch; ++i) one(i);
  } else {
    for (int64_t i = 0; i < batch; ++i) one(i);
  }
}

void dgemm_batched(Trans ta, Trans tb, int64_t m, int64_t n, int64_t k, double alpha, const double* a, int64_t lda,
                   int64_t stride_a, const double* b, int64_t ldb, int64_t stride_b, double beta, double* c,
                   int64_t ldc, int64_t stride_c, int64_t batch) {
  check_args("dgemm_batched", ta, tb, m, n, k, a, lda, b, ldb, c, ldc);
  check_batch("dgemm_batched", m, n, ldc, stride_c, batch);
  const GemmArgs<double> g0 = make_args(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
  auto one = [&](int64_t i) {
    GemmArgs<double> g = g0;
    g.a = a + i * stride_a, g.b = b + i * stride_b, g.c = c + i * stride_c;
    dgemm_run(g);
  };
  if (batch_parallel(m, n, k, batch)) {
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < batch; ++i) one(i);
  } else {
    for (int64_t i = 0; i < batch; ++i) one(i);
  }
}

}  // namespace vigt::cpu
