// AVX-512 tile primitives of the fused attention (contracts in flash_attention_internal.h).
// Built with -mavx512f -mavx512bw -mavx512vl -mavx512dq -mfma (kernels/cpu/CMakeLists.txt); called only
// when active_isa() is avx512.
//
// The tile products use the GEMM's no-pack register tile (gemm_microkernel_avx512.cpp, direct_tile):
// 12 rows x 32 columns = 24 zmm accumulators, A broadcast through its strides, B rows loaded with masks.
// Per k step: 24 FMAs (12 cycles on Zen 5's two FMA pipes) against 2 loads + 12 broadcasts, and 24
// independent chains hide the FMA latency. Packing would cost as much as the math at these sizes
// (k = 48..128), so nothing is packed here except K^T / V^T once per head (by the driver).
// GCC 12 flags its own intrinsics (_mm512_max_ps, roundscale, scalef start from an undefined vector) as
// maybe-uninitialized when inlined here: a known false positive, silenced for this file only.
// Derivation: docs/derivations/attention.md
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <limits>

#include "kernels/cpu/flash_attention_internal.h"
#include "kernels/cpu/simd_avx512.h"

namespace vigt::cpu::flash_detail {
namespace {

using avx512::exp_ps;
using avx512::lane_mask;
using avx512::transpose16;

constexpr int kMR = 12;
constexpr int kNR = 32;

// ROWS x (16*NV) tile: C = (acc ? C : 0) + A B over k, masks m0/m1 for the two column vectors.
// One explicit statement per accumulator and everything in locals: otherwise GCC keeps acc in memory.
template <int ROWS, int NV, bool A_CONTIG_K>
void tile(int64_t k, const float* a, int64_t rs_a, int64_t cs_a, const float* b, int64_t ldb, float* c, int64_t ldc,
          bool accumulate, __mmask16 m0, __mmask16 m1) {
  __m512 acc[ROWS][NV];
  if (accumulate) {
#pragma GCC unroll 12
    for (int i = 0; i < ROWS; ++i) {
      acc[i][0] = _mm512_maskz_loadu_ps(m0, c + i * ldc);
      if constexpr (NV == 2) acc[i][NV - 1] = _mm512_maskz_loadu_ps(m1, c + i * ldc + 16);
    }
  } else {
#pragma GCC unroll 12
    for (int i = 0; i < ROWS; ++i) {
      acc[i][0] = _mm512_setzero_ps();
      if constexpr (NV == 2) acc[i][NV - 1] = _mm512_setzero_ps();
    }
  }
  for (int64_t p = 0; p < k; ++p) {
    const __m512 b0 = _mm512_maskz_loadu_ps(m0, b);
    const __m512 b1 = NV == 2 ? _mm512_maskz_loadu_ps(m1, b + 16) : b0;
#pragma GCC unroll 12
    for (int i = 0; i < ROWS; ++i) {
      const __m512 ai = _mm512_set1_ps(A_CONTIG_K ? a[i * rs_a + p] : a[i * rs_a + p * cs_a]);
      acc[i][0] = _mm512_fmadd_ps(ai, b0, acc[i][0]);
      if constexpr (NV == 2) acc[i][NV - 1] = _mm512_fmadd_ps(ai, b1, acc[i][NV - 1]);
    }
    b += ldb;
  }
  const bool full = m0 == 0xFFFF && (NV == 1 || m1 == 0xFFFF);
#pragma GCC unroll 12
  for (int i = 0; i < ROWS; ++i) {
    if (full) {
      _mm512_storeu_ps(c + i * ldc, acc[i][0]);
      if constexpr (NV == 2) _mm512_storeu_ps(c + i * ldc + 16, acc[i][NV - 1]);
    } else {
      _mm512_mask_storeu_ps(c + i * ldc, m0, acc[i][0]);
      if constexpr (NV == 2) _mm512_mask_storeu_ps(c + i * ldc + 16, m1, acc[i][NV - 1]);
    }
  }
}

template <int NV, bool A_CONTIG_K>
void tile_rows(int rows, int64_t k, const float* a, int64_t rs_a, int64_t cs_a, const float* b, int64_t ldb, float* c,
               int64_t ldc, bool accumulate, __mmask16 m0, __mmask16 m1) {
#define VIGT_FLASH_TILE(R) \
  case R: return tile<R, NV, A_CONTIG_K>(k, a, rs_a, cs_a, b, ldb, c, ldc, accumulate, m0, m1)
  switch (rows) {
    VIGT_FLASH_TILE(12); VIGT_FLASH_TILE(11); VIGT_FLASH_TILE(10); VIGT_FLASH_TILE(9);
    VIGT_FLASH_TILE(8); VIGT_FLASH_TILE(7); VIGT_FLASH_TILE(6); VIGT_FLASH_TILE(5);
    VIGT_FLASH_TILE(4); VIGT_FLASH_TILE(3); VIGT_FLASH_TILE(2);
    default: return tile<1, NV, A_CONTIG_K>(k, a, rs_a, cs_a, b, ldb, c, ldc, accumulate, m0, m1);
  }
#undef VIGT_FLASH_TILE
}

template <bool A_CONTIG_K>
void gemm_range(int64_t m, int64_t n, int64_t k, const float* a, int64_t rs_a, int64_t cs_a, const float* b,
                int64_t ldb, float* c, int64_t ldc, bool accumulate) {
  // Row tiles outer, column strips inner: the 12 x k strip of A comes from L1 for every strip after the first.
  for (int64_t i0 = 0; i0 < m; i0 += kMR) {
    const int rows = int(std::min<int64_t>(kMR, m - i0));
    const float* ai = a + i0 * rs_a;
    float* ci = c + i0 * ldc;
    for (int64_t j0 = 0; j0 < n; j0 += kNR) {
      const int64_t nv = std::min<int64_t>(kNR, n - j0);
      const __mmask16 m0 = lane_mask(nv), m1 = lane_mask(nv - 16);
      if (nv > 16)
        tile_rows<2, A_CONTIG_K>(rows, k, ai, rs_a, cs_a, b + j0, ldb, ci + j0, ldc, accumulate, m0, m1);
      else
        tile_rows<1, A_CONTIG_K>(rows, k, ai, rs_a, cs_a, b + j0, ldb, ci + j0, ldc, accumulate, m0, m1);
    }
  }
}

void gemm_avx512(int64_t m, int64_t n, int64_t k, const float* a, int64_t rs_a, int64_t cs_a, const float* b,
                 int64_t ldb, float* c, int64_t ldc, bool accumulate) {
  if (cs_a == 1)
    gemm_range<true>(m, n, k, a, rs_a, cs_a, b, ldb, c, ldc, accumulate);
  else
    gemm_range<false>(m, n, k, a, rs_a, cs_a, b, ldb, c, ldc, accumulate);
}

constexpr int64_t kMaxVecs = 64;  // score tiles are at most 1024 columns wide

// Valid-lane masks of the tile's column vectors: in range and not padding.
inline int64_t column_masks(int64_t cols, const uint8_t* pad, __mmask16* valid) {
  const int64_t nvec = (cols + 15) / 16;
  for (int64_t v = 0; v < nvec; ++v) {
    __mmask16 in = lane_mask(cols - 16 * v);
    if (pad) {
      const __m128i bytes = _mm_maskz_loadu_epi8(in, pad + 16 * v);
      in = __mmask16(in & ~_mm_test_epi8_mask(bytes, bytes));
    }
    valid[v] = in;
  }
  return nvec;
}

void softmax_step_avx512(int64_t rows, int64_t cols, float* s, int64_t lds, const uint8_t* pad, float scale,
                         float* row_max, double* row_sum, float* out, int64_t ld_out, int64_t dv) {
  __mmask16 valid[kMaxVecs];
  const int64_t nvec = column_masks(cols, pad, valid);
  const __m512 vscale = _mm512_set1_ps(scale), ninf = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
  for (int64_t i = 0; i < rows; ++i) {
    float* sr = s + i * lds;
    __m512 vmax = ninf;
    for (int64_t v = 0; v < nvec; ++v)
      vmax = _mm512_mask_max_ps(vmax, valid[v], vmax, _mm512_mul_ps(_mm512_loadu_ps(sr + 16 * v), vscale));
    const float m_old = row_max[i];
    const float m_new = std::max(m_old, _mm512_reduce_max_ps(vmax));
    if (m_new == -std::numeric_limits<float>::infinity()) {  // no valid key yet: P = 0, state unchanged
      for (int64_t v = 0; v < nvec; ++v) _mm512_storeu_ps(sr + 16 * v, _mm512_setzero_ps());
      continue;
    }
    const __m512 vm = _mm512_set1_ps(m_new);
    __m512 vsum = _mm512_setzero_ps();
    for (int64_t v = 0; v < nvec; ++v) {
      const __m512 x = _mm512_fmsub_ps(_mm512_loadu_ps(sr + 16 * v), vscale, vm);
      const __m512 e = _mm512_maskz_mov_ps(valid[v], exp_ps(x));
      vsum = _mm512_add_ps(vsum, e);
      _mm512_storeu_ps(sr + 16 * v, e);
    }
    // m_old = -inf: alpha = 0, and the partial output (all zeros) stays zero.
    const float alpha = m_old == m_new ? 1.0f : std::exp(m_old - m_new);
    row_sum[i] = row_sum[i] * double(alpha) + double(_mm512_reduce_add_ps(vsum));
    row_max[i] = m_new;
    if (alpha != 1.0f) {
      const __m512 va = _mm512_set1_ps(alpha);
      float* orow = out + i * ld_out;
      for (int64_t c = 0; c < dv; c += 16) {
        const __mmask16 mc = lane_mask(dv - c);
        _mm512_mask_storeu_ps(orow + c, mc, _mm512_mul_ps(va, _mm512_maskz_loadu_ps(mc, orow + c)));
      }
    }
  }
}

void softmax_grad_avx512(int64_t rows, int64_t cols, float* s, int64_t lds, float* dp, int64_t lddp, const uint8_t* pad,
                         float scale, const float* lse, const float* di) {
  __mmask16 valid[kMaxVecs];
  const int64_t nvec = column_masks(cols, pad, valid);
  const __m512 vscale = _mm512_set1_ps(scale);
  for (int64_t i = 0; i < rows; ++i) {
    float* sr = s + i * lds;
    float* dr = dp + i * lddp;
    const __m512 vl = _mm512_set1_ps(lse[i]), vd = _mm512_set1_ps(di[i]);
    for (int64_t v = 0; v < nvec; ++v) {
      const __m512 p = _mm512_maskz_mov_ps(valid[v], exp_ps(_mm512_fmsub_ps(_mm512_loadu_ps(sr + 16 * v), vscale, vl)));
      _mm512_storeu_ps(sr + 16 * v, p);
      // maskz: the tail columns of dp were never written (and 0 * NaN would not be 0).
      const __m512 ds = _mm512_maskz_mul_ps(valid[v], _mm512_mul_ps(p, _mm512_sub_ps(_mm512_loadu_ps(dr + 16 * v), vd)), vscale);
      _mm512_storeu_ps(dr + 16 * v, ds);
    }
  }
}

void pack_transposed_avx512(const float* x, int64_t rs, int64_t lk, int64_t w, float* dst, int64_t block) {
  const int64_t nkb = (lk + block - 1) / block;
  for (int64_t jb = 0; jb < nkb; ++jb) {
    float* blk = dst + jb * w * block;
    const int64_t j0 = jb * block, cols = std::min(block, lk - j0);
    for (int64_t j16 = 0; j16 < cols; j16 += 16) {
      const int64_t nrows = std::min<int64_t>(16, cols - j16);
      const float* src = x + (j0 + j16) * rs;
      for (int64_t c16 = 0; c16 < w; c16 += 16) {
        const __mmask16 mc = lane_mask(w - c16);
        __m512 r[16];
        if (nrows == 16) {
#pragma GCC unroll 16
          for (int t = 0; t < 16; ++t) r[t] = _mm512_maskz_loadu_ps(mc, src + t * rs + c16);
        } else {
#pragma GCC unroll 16
          for (int t = 0; t < 16; ++t) r[t] = t < nrows ? _mm512_maskz_loadu_ps(mc, src + t * rs + c16) : _mm512_setzero_ps();
        }
        transpose16(r);
        const int64_t nc = std::min<int64_t>(16, w - c16);
#pragma GCC unroll 16
        for (int t = 0; t < 16; ++t)
          if (t < nc) _mm512_storeu_ps(blk + (c16 + t) * block + j16, r[t]);
      }
    }
  }
}

}  // namespace

TileOps<float> tile_ops_avx512() { return {gemm_avx512, softmax_step_avx512, pack_transposed_avx512, softmax_grad_avx512}; }

}  // namespace vigt::cpu::flash_detail
