// AVX-512 pieces of the float GEMM: the 12 x 32 packed microkernel and the no-pack path.
// Built with -mavx512f -mavx512bw -mavx512vl -mavx512dq -mfma (kernels/cpu/CMakeLists.txt) and only
// called when active_isa() is avx512.
//
// Why 12 x 32: 24 zmm accumulators (of 32 registers) + 2 B vectors + 1 broadcast. Per k step the tile
// does 24 FMAs = 12 cycles on Zen 5's two 512-bit FMA pipes, against 2 vector loads + 12 broadcasts
// (14 loads, under 2 per cycle), and 24 independent chains hide the 4-cycle FMA latency (8 needed).
#include <immintrin.h>

#include <algorithm>

#include "kernels/cpu/gemm_internal.h"

namespace vigt::cpu::gemm_detail {
namespace {

constexpr int kMR = 12;
constexpr int kNR = 32;

inline __mmask16 lane_mask(int valid) {  // the first `valid` of 16 lanes (valid may be <= 0 or >= 16)
  if (valid >= 16) return __mmask16(0xFFFF);
  if (valid <= 0) return __mmask16(0);
  return __mmask16((1u << valid) - 1u);
}

// C rows [0, rows) = alpha * acc + beta * C, masked to the valid columns. One code path for full and
// edge tiles, so an element's rounding never depends on its position in the grid.
template <int MR, int NV>
inline void store_tile(__m512 (&acc)[MR][NV], float alpha, float beta, float* c, int64_t ldc, int rows,
                       __mmask16 m0, __mmask16 m1) {
  const __m512 va = _mm512_set1_ps(alpha);
  const __mmask16 masks[2] = {m0, m1};
  if (beta == 0.0f) {
#pragma GCC unroll 12
    for (int i = 0; i < MR; ++i) {
      if (i >= rows) break;
#pragma GCC unroll 2
      for (int v = 0; v < NV; ++v) _mm512_mask_storeu_ps(c + i * ldc + 16 * v, masks[v], _mm512_mul_ps(va, acc[i][v]));
    }
    return;
  }
  const __m512 vb = _mm512_set1_ps(beta);
#pragma GCC unroll 12
  for (int i = 0; i < MR; ++i) {
    if (i >= rows) break;
#pragma GCC unroll 2
    for (int v = 0; v < NV; ++v) {
      float* p = c + i * ldc + 16 * v;
      const __m512 old = _mm512_maskz_loadu_ps(masks[v], p);
      _mm512_mask_storeu_ps(p, masks[v], _mm512_fmadd_ps(vb, old, _mm512_mul_ps(va, acc[i][v])));
    }
  }
}

}  // namespace

// Packed 12 x 32 microkernel; arguments as MicroKernel in gemm_internal.h (a: k x 12, b: k x 32).
void sgemm_ukernel_avx512(int64_t k, const float* a, const float* b, float alpha, float beta, float* c,
                          int64_t ldc, int m_valid, int n_valid) {
  // The C tile is touched only after the k loop; fetching its 24 lines now hides their latency.
  for (int i = 0; i < m_valid; ++i) {
    _mm_prefetch(reinterpret_cast<const char*>(c + i * ldc), _MM_HINT_T0);
    _mm_prefetch(reinterpret_cast<const char*>(c + i * ldc + 16), _MM_HINT_T0);
  }
  __m512 acc[kMR][2];
#pragma GCC unroll 12
  for (int i = 0; i < kMR; ++i) acc[i][0] = acc[i][1] = _mm512_setzero_ps();
  for (int64_t p = 0; p < k; ++p) {
    const __m512 b0 = _mm512_load_ps(b);
    const __m512 b1 = _mm512_load_ps(b + 16);
#pragma GCC unroll 12
    for (int i = 0; i < kMR; ++i) {
      const __m512 ai = _mm512_set1_ps(a[i]);
      acc[i][0] = _mm512_fmadd_ps(ai, b0, acc[i][0]);
      acc[i][1] = _mm512_fmadd_ps(ai, b1, acc[i][1]);
    }
    a += kMR;
    b += kNR;
  }
  store_tile<kMR, 2>(acc, alpha, beta, c, ldc, m_valid, lane_mask(n_valid), lane_mask(n_valid - 16));
}

// ---------------------------------------------------------------------------------------------
// No-pack path: for small and skinny products (decoder widths 16-64, per-head attention, 64^3 batches)
// packing costs as much as the math. A is read in place (broadcasts through its strides), B rows are
// read with masked loads, one tile of up to 12 x 32 at a time over the whole k (k <= kDirectMaxK, so
// the k x 32 strip of B stays in L1/L2 while the row tiles pass over it).
namespace {

// ROWS x (16*NV) tile at C(i0, j0). A_CONTIG_K: op(A) rows are contiguous in k (cs_a == 1); otherwise
// columns are (rs_a == 1) or general strides.
template <int ROWS, int NV, bool A_CONTIG_K>
void direct_tile(const GemmArgs<float>& g, int64_t i0, int64_t j0, __mmask16 m0, __mmask16 m1) {
  __m512 acc[ROWS][NV];
#pragma GCC unroll 12
  for (int i = 0; i < ROWS; ++i)
#pragma GCC unroll 2
    for (int v = 0; v < NV; ++v) acc[i][v] = _mm512_setzero_ps();
  const float* a = g.a + i0 * g.rs_a;
  const float* b = g.b + j0;
  const int64_t rs_a = g.rs_a, cs_a = g.cs_a, ldb = g.rs_b;
  for (int64_t p = 0; p < g.k; ++p) {
    __m512 bv[NV];
    bv[0] = _mm512_maskz_loadu_ps(m0, b);
    if constexpr (NV == 2) bv[1] = _mm512_maskz_loadu_ps(m1, b + 16);
#pragma GCC unroll 12
    for (int i = 0; i < ROWS; ++i) {
      const __m512 ai = _mm512_set1_ps(A_CONTIG_K ? a[i * rs_a + p] : a[i * rs_a + p * cs_a]);
#pragma GCC unroll 2
      for (int v = 0; v < NV; ++v) acc[i][v] = _mm512_fmadd_ps(ai, bv[v], acc[i][v]);
    }
    b += ldb;
  }
  store_tile<ROWS, NV>(acc, g.alpha, g.beta, g.c + i0 * g.ldc + j0, g.ldc, ROWS, m0, m1);
}

template <int NV, bool A_CONTIG_K>
void direct_rows(const GemmArgs<float>& g, int rows, int64_t i0, int64_t j0, __mmask16 m0, __mmask16 m1) {
  switch (rows) {
    case 12: return direct_tile<12, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
    case 11: return direct_tile<11, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
    case 10: return direct_tile<10, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
    case 9: return direct_tile<9, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
    case 8: return direct_tile<8, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
    case 7: return direct_tile<7, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
    case 6: return direct_tile<6, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
    case 5: return direct_tile<5, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
    case 4: return direct_tile<4, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
    case 3: return direct_tile<3, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
    case 2: return direct_tile<2, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
    default: return direct_tile<1, NV, A_CONTIG_K>(g, i0, j0, m0, m1);
  }
}

template <bool A_CONTIG_K>
void direct_range(const GemmArgs<float>& g, int64_t m_begin, int64_t m_end) {
  for (int64_t j0 = 0; j0 < g.n; j0 += kNR) {
    const int nv = int(std::min<int64_t>(kNR, g.n - j0));
    const __mmask16 m0 = lane_mask(nv), m1 = lane_mask(nv - 16);
    for (int64_t i0 = m_begin; i0 < m_end; i0 += kMR) {
      const int rows = int(std::min<int64_t>(kMR, m_end - i0));
      if (nv > 16)
        direct_rows<2, A_CONTIG_K>(g, rows, i0, j0, m0, m1);
      else
        direct_rows<1, A_CONTIG_K>(g, rows, i0, j0, m0, m1);
    }
  }
}

}  // namespace

void sgemm_direct_avx512(const GemmArgs<float>& g, int64_t m_begin, int64_t m_end) {
  if (g.cs_a == 1)
    direct_range<true>(g, m_begin, m_end);
  else
    direct_range<false>(g, m_begin, m_end);
}

}  // namespace vigt::cpu::gemm_detail
