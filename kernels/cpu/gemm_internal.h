#pragma once
// Internal pieces of the CPU GEMM shared by gemm*.cpp (not part of the public API in gemm.h).
#include <cstddef>
#include <cstdint>

#include "kernels/cpu/gemm_block_sizes.h"

namespace vigt::cpu::gemm_detail {

// One product with the transposes folded into strides: op(A)(i, p) = a[i*rs_a + p*cs_a],
// op(B)(p, j) = b[p*rs_b + j*cs_b], C(i, j) = c[i*ldc + j]; m x n x k as in gemm.h.
template <typename T>
struct GemmArgs {
  int64_t m = 0, n = 0, k = 0;
  T alpha = 1;
  const T* a = nullptr;
  int64_t rs_a = 0, cs_a = 0;
  const T* b = nullptr;
  int64_t rs_b = 0, cs_b = 0;
  T beta = 0;
  T* c = nullptr;
  int64_t ldc = 0;
  // Optional [n] row vector added to every row of C once (the linear layer's bias, fused into the
  // first K block's epilogue instead of a separate pass over C): C = alpha A B + beta C + 1 bias^T.
  const T* bias = nullptr;
  // Optional hint: memory the caller reads next (a batch's next B), fetched into L2 one line per k step
  // by the no-pack path while this product computes; the packed path ignores it. Null: none.
  const void* prefetch_next = nullptr;
  int64_t prefetch_next_bytes = 0;
};

// A microkernel: C[0:m_valid, 0:n_valid] = alpha * A_panel * B_panel + beta * C (+ bias[j]), where
//   a: packed A micropanel, k x MR (for each p, MR consecutive row values, rows >= m_valid zero),
//   b: packed B micropanel, k x NR (for each p, NR consecutive column values, zero padded),
//   c: row-major with row stride ldc; beta == 0 means C is not read;
//   bias: null, or the n_valid values added to each row of the tile (bias[j] for column j).
// Full and edge tiles go through the same arithmetic, so a C element's value never depends on
// where the tile grid or the thread split put it.
template <typename T>
using MicroKernel = void (*)(int64_t k, const T* a, const T* b, T alpha, T beta, T* c, int64_t ldc, int m_valid,
                             int n_valid, const T* bias);

// Packs one micropanel. A: rows [r0, r0 + rv) of op(A) over k in [p0, p0 + kc) into dst[p*MR + i];
// B: columns [r0, r0 + rv) of op(B) into dst[p*NR + j]. Lanes past rv are zero-filled.
template <typename T>
using PackPanel = void (*)(const GemmArgs<T>& g, int64_t r0, int64_t rv, int64_t p0, int64_t kc, T* dst);

// What the packed driver needs from one ISA: the microkernel, its tile and cache blocks, and optional
// packing routines (null: the portable ones for bs.mr / bs.nr).
template <typename T>
struct PackedKernel {
  MicroKernel<T> kernel = nullptr;
  GemmBlockSizes bs;
  PackPanel<T> pack_a = nullptr;
  PackPanel<T> pack_b = nullptr;
};

void sgemm_ukernel_avx512(int64_t k, const float* a, const float* b, float alpha, float beta, float* c,
                          int64_t ldc, int m_valid, int n_valid, const float* bias);  // 12 x 32
// Floats a packing routine may write past the end of its panel (full-vector stores); buffers keep this
// much slack after the last panel.
inline constexpr int64_t kPackSlack = 16;
void sgemm_pack_a_avx512(const GemmArgs<float>& g, int64_t r0, int64_t rv, int64_t p0, int64_t kc, float* dst);
void sgemm_pack_b_avx512(const GemmArgs<float>& g, int64_t r0, int64_t rv, int64_t p0, int64_t kc, float* dst);
void dgemm_ukernel_avx512(int64_t k, const double* a, const double* b, double alpha, double beta, double* c,
                          int64_t ldc, int m_valid, int n_valid, const double* bias);  // 12 x 16
void sgemm_ukernel_avx2(int64_t k, const float* a, const float* b, float alpha, float beta, float* c,
                        int64_t ldc, int m_valid, int n_valid, const float* bias);  // 6 x 16
void sgemm_ukernel_portable(int64_t k, const float* a, const float* b, float alpha, float beta, float* c,
                            int64_t ldc, int m_valid, int n_valid, const float* bias);  // 4 x 8
void dgemm_ukernel_portable(int64_t k, const double* a, const double* b, double alpha, double beta, double* c,
                            int64_t ldc, int m_valid, int n_valid, const double* bias);  // 4 x 4

// Rows [m_begin, m_end) of C through the no-pack AVX-512 path (k <= kDirectMaxK): A is read in place
// through its strides (any of them). B is read in place when b_panels is null (needs cs_b == 1), else
// from b_panels: all of op(B) packed by sgemm_pack_b_avx512 into ceil(n/32) panels of k x 32 (how a
// transposed B is read without gathers). Each element is one FMA chain over the whole k, then alpha/beta.
inline constexpr int64_t kDirectMaxK = 512;
void sgemm_direct_avx512(const GemmArgs<float>& g, int64_t m_begin, int64_t m_end, const float* b_panels);

// The three teaching variants below the SIMD one (single-threaded).
template <typename T>
void gemm_naive(const GemmArgs<T>& g);
template <typename T>
void gemm_blocked(const GemmArgs<T>& g, const GemmBlockSizes& bs);

// BLIS's five loops with packing around pk.kernel (whose tile is pk.bs.mr x pk.bs.nr), on `threads`
// OpenMP threads (1 = no parallel region). Splits over M (sharing the packed B panel) or over N,
// never over K, so the result is bitwise independent of `threads`.
template <typename T>
void gemm_packed(const GemmArgs<T>& g, const PackedKernel<T>& pk, int threads);

// Per-thread scratch reused across calls (grown, never shrunk): packing buffers and the transposed B
// of the no-pack path. 64-byte aligned.
enum class Scratch { a_panel = 0, b_panel = 1, b_transposed = 2 };
void* thread_scratch(Scratch which, size_t bytes);

}  // namespace vigt::cpu::gemm_detail
