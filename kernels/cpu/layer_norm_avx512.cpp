// AVX-512 layer norm rows (contracts in layer_norm_internal.h; formulas in layer_norm.h).
// Built with -mavx512f -mavx512bw -mavx512vl -mavx512dq -mfma (kernels/cpu/CMakeLists.txt); called only
// when active_isa() is avx512.
//
// Why: the portable loops (baseline x86-64, strided indexing, 2 doubles per SSE2 op) ran a ViT block's
// two layer norms (1296 rows x 384) at ~1 element per ns, 4.5 % of the training step, while the row is
// 1.5 KiB in L1. Here a row is 24 vectors; sums are kept in double (two 8-lane halves per vector, as the
// portable code sums in double), so accuracy is the same and only the summation order differs.
// GCC 12 false positive: the cast and reduce intrinsics start from _mm512_undefined_* (initialised with
// itself), which GCC reports as maybe-uninitialized once inlined; silenced for this file only.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>

#include <algorithm>
#include <cmath>

#include "kernels/cpu/layer_norm_internal.h"
#include "kernels/cpu/simd_avx512.h"

namespace vigt::cpu::layer_norm_detail {
namespace {

using avx512::lane_mask;

inline __m512d lo_pd(__m512 v) { return _mm512_cvtps_pd(_mm512_castps512_ps256(v)); }
inline __m512d hi_pd(__m512 v) { return _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(v), 1))); }

}  // namespace

void forward_row_avx512(const float* x, int64_t n, const float* w, const float* b, double eps, float* y, float* mean,
                        float* rstd) {
  __m512d s0 = _mm512_setzero_pd(), s1 = _mm512_setzero_pd();
  for (int64_t i = 0; i < n; i += 16) {
    const __m512 v = _mm512_maskz_loadu_ps(lane_mask(n - i), x + i);
    s0 = _mm512_add_pd(s0, lo_pd(v));
    s1 = _mm512_add_pd(s1, hi_pd(v));
  }
  const double mu = _mm512_reduce_add_pd(_mm512_add_pd(s0, s1)) / double(n);
  const __m512d vmu = _mm512_set1_pd(mu);
  s0 = _mm512_setzero_pd(), s1 = _mm512_setzero_pd();
  for (int64_t i = 0; i < n; i += 16) {
    const __mmask16 m = lane_mask(n - i);
    const __m512 v = _mm512_maskz_loadu_ps(m, x + i);
    // Masked-off lanes load 0, whose (0 - mu)^2 must not count: zero them in double.
    const __m512d d0 = _mm512_maskz_sub_pd(__mmask8(m), lo_pd(v), vmu);
    const __m512d d1 = _mm512_maskz_sub_pd(__mmask8(m >> 8), hi_pd(v), vmu);
    s0 = _mm512_fmadd_pd(d0, d0, s0);
    s1 = _mm512_fmadd_pd(d1, d1, s1);
  }
  const double rs = 1.0 / std::sqrt(_mm512_reduce_add_pd(_mm512_add_pd(s0, s1)) / double(n) + eps);
  *mean = float(mu);
  *rstd = float(rs);
  const __m512 vm = _mm512_set1_ps(float(mu)), vr = _mm512_set1_ps(float(rs));
  for (int64_t i = 0; i < n; i += 16) {
    const __mmask16 m = lane_mask(n - i);
    __m512 v = _mm512_mul_ps(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, x + i), vm), vr);
    if (w) v = _mm512_mul_ps(v, _mm512_maskz_loadu_ps(m, w + i));
    if (b) v = _mm512_add_ps(v, _mm512_maskz_loadu_ps(m, b + i));
    if (m == 0xFFFF)
      _mm512_storeu_ps(y + i, v);
    else
      _mm512_mask_storeu_ps(y + i, m, v);
  }
}

void backward_row_avx512(const float* g, const float* x, int64_t n, const float* w, float mu, float rstd, float* gx) {
  const __m512 vm = _mm512_set1_ps(mu), vr = _mm512_set1_ps(rstd);
  __m512d sd0 = _mm512_setzero_pd(), sd1 = _mm512_setzero_pd(), sx0 = _mm512_setzero_pd(), sx1 = _mm512_setzero_pd();
  for (int64_t i = 0; i < n; i += 16) {
    const __mmask16 m = lane_mask(n - i);
    const __m512 xhat = _mm512_mul_ps(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, x + i), vm), vr);
    __m512 d = _mm512_maskz_loadu_ps(m, g + i);  // masked lanes: d = 0, so they add nothing
    if (w) d = _mm512_mul_ps(d, _mm512_maskz_loadu_ps(m, w + i));
    const __m512d d0 = lo_pd(d), d1 = hi_pd(d);
    sd0 = _mm512_add_pd(sd0, d0);
    sd1 = _mm512_add_pd(sd1, d1);
    sx0 = _mm512_fmadd_pd(d0, lo_pd(xhat), sx0);
    sx1 = _mm512_fmadd_pd(d1, hi_pd(xhat), sx1);
  }
  const __m512 mean_d = _mm512_set1_ps(float(_mm512_reduce_add_pd(_mm512_add_pd(sd0, sd1)) / double(n)));
  const __m512 mean_dx = _mm512_set1_ps(float(_mm512_reduce_add_pd(_mm512_add_pd(sx0, sx1)) / double(n)));
  for (int64_t i = 0; i < n; i += 16) {
    const __mmask16 m = lane_mask(n - i);
    const __m512 xhat = _mm512_mul_ps(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, x + i), vm), vr);
    __m512 d = _mm512_maskz_loadu_ps(m, g + i);
    if (w) d = _mm512_mul_ps(d, _mm512_maskz_loadu_ps(m, w + i));
    const __m512 out = _mm512_mul_ps(vr, _mm512_sub_ps(_mm512_sub_ps(d, mean_d), _mm512_mul_ps(xhat, mean_dx)));
    if (m == 0xFFFF)
      _mm512_storeu_ps(gx + i, out);
    else
      _mm512_mask_storeu_ps(gx + i, m, out);
  }
}

void weight_grads_avx512(int64_t rows, int64_t c0, int64_t c1, const float* g, int64_t ldg, const float* x, int64_t ldx,
                         const float* mean, const float* rstd, float* gw, float* gb) {
  const int64_t width = c1 - c0;
  __mmask16 m[4];
  for (int v = 0; v < 4; ++v) m[v] = lane_mask(width - 16 * v);
  const int nv = int((width + 15) / 16);
  __m512d aw[8], ab[8];
  for (int v = 0; v < 8; ++v) aw[v] = ab[v] = _mm512_setzero_pd();
  for (int64_t r = 0; r < rows; ++r) {
    const float* gr = g + r * ldg + c0;
    const float* xr = x + r * ldx + c0;
    const __m512 vm = _mm512_set1_ps(mean[r]), vr = _mm512_set1_ps(rstd[r]);
#pragma GCC unroll 4
    for (int v = 0; v < 4; ++v) {
      if (v >= nv) break;
      const __m512 gv = _mm512_maskz_loadu_ps(m[v], gr + 16 * v);
      const __m512 xhat = _mm512_mul_ps(_mm512_sub_ps(_mm512_maskz_loadu_ps(m[v], xr + 16 * v), vm), vr);
      aw[2 * v] = _mm512_fmadd_pd(lo_pd(gv), lo_pd(xhat), aw[2 * v]);
      aw[2 * v + 1] = _mm512_fmadd_pd(hi_pd(gv), hi_pd(xhat), aw[2 * v + 1]);
      ab[2 * v] = _mm512_add_pd(ab[2 * v], lo_pd(gv));
      ab[2 * v + 1] = _mm512_add_pd(ab[2 * v + 1], hi_pd(gv));
    }
  }
  for (int v = 0; v < nv; ++v) {
    const __m512 w = _mm512_insertf32x8(_mm512_castps256_ps512(_mm512_cvtpd_ps(aw[2 * v])), _mm512_cvtpd_ps(aw[2 * v + 1]), 1);
    const __m512 bsum = _mm512_insertf32x8(_mm512_castps256_ps512(_mm512_cvtpd_ps(ab[2 * v])), _mm512_cvtpd_ps(ab[2 * v + 1]), 1);
    if (gw) _mm512_mask_storeu_ps(gw + c0 + 16 * v, m[v], w);
    if (gb) _mm512_mask_storeu_ps(gb + c0 + 16 * v, m[v], bsum);
  }
}

}  // namespace vigt::cpu::layer_norm_detail
