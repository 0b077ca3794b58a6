// AVX2 + FMA packed microkernel, 6 x 16 floats (BLIS haswell's sgemm tile): 12 ymm accumulators + 2 B
// vectors + 1 broadcast of the 16 registers; 12 FMAs per k step on two FMA pipes = 6 cycles against
// 2 loads + 6 broadcasts. Built with -mavx2 -mfma, called only when active_isa() >= avx2.
#include <immintrin.h>

#include "kernels/cpu/gemm_internal.h"

namespace vigt::cpu::gemm_detail {
namespace {

constexpr int kMR = 6;
constexpr int kNR = 16;

// rows x 16 tile of C = alpha * acc + beta * C (beta == 0: C not read), full-width vectors. Unrolled
// with constant indices: a runtime index into acc makes GCC keep acc in memory inside the k loop.
__attribute__((always_inline)) inline void store_full(__m256 (&acc)[kMR][2], float alpha, float beta, float* c,
                                                      int64_t ldc, int rows, const float* bias) {
  const __m256 va = _mm256_set1_ps(alpha), vb = _mm256_set1_ps(beta);
#pragma GCC unroll 6
  for (int i = 0; i < kMR; ++i) {
    if (i >= rows) break;
#pragma GCC unroll 2
    for (int v = 0; v < 2; ++v) {
      float* p = c + i * ldc + 8 * v;
      const __m256 scaled = _mm256_mul_ps(va, acc[i][v]);
      const __m256 out = beta == 0.0f ? scaled : _mm256_fmadd_ps(vb, _mm256_loadu_ps(p), scaled);
      _mm256_storeu_ps(p, bias ? _mm256_add_ps(out, _mm256_loadu_ps(bias + 8 * v)) : out);
    }
  }
}

}  // namespace

// Packed 6 x 16 microkernel; arguments as MicroKernel in gemm_internal.h (a: k x 6, b: k x 16).
void sgemm_ukernel_avx2(int64_t k, const float* a, const float* b, float alpha, float beta, float* c,
                        int64_t ldc, int m_valid, int n_valid, const float* bias) {
  __m256 acc[kMR][2];
#pragma GCC unroll 6
  for (int i = 0; i < kMR; ++i) acc[i][0] = acc[i][1] = _mm256_setzero_ps();
  for (int64_t p = 0; p < k; ++p) {
    const __m256 b0 = _mm256_load_ps(b);
    const __m256 b1 = _mm256_load_ps(b + 8);
#pragma GCC unroll 6
    for (int i = 0; i < kMR; ++i) {
      const __m256 ai = _mm256_broadcast_ss(a + i);
      acc[i][0] = _mm256_fmadd_ps(ai, b0, acc[i][0]);
      acc[i][1] = _mm256_fmadd_ps(ai, b1, acc[i][1]);
    }
    a += kMR;
    b += kNR;
  }
  // Edge tiles run the same vector epilogue on a copy of the valid part of C, then copy it back
  // (one store_full call site, so acc stays in registers).
  alignas(32) float tile[kMR * kNR];
  alignas(32) float bias_tile[kNR];  // an edge tile's bias padded to the full 16 lanes
  const bool edge = n_valid != kNR;
  if (edge) {
    if (bias) {
      for (int j = 0; j < kNR; ++j) bias_tile[j] = j < n_valid ? bias[j] : 0.0f;
      bias = bias_tile;
    }
    for (int i = 0; i < kMR * kNR; ++i) tile[i] = 0.0f;
    if (beta != 0.0f)
      for (int i = 0; i < m_valid; ++i)
        for (int j = 0; j < n_valid; ++j) tile[i * kNR + j] = c[i * ldc + j];
  }
  store_full(acc, alpha, beta, edge ? tile : c, edge ? kNR : ldc, m_valid, bias);
  if (edge)
    for (int i = 0; i < m_valid; ++i)
      for (int j = 0; j < n_valid; ++j) c[i * ldc + j] = tile[i * kNR + j];
}

}  // namespace vigt::cpu::gemm_detail
