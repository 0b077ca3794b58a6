// AVX-512 GELU (exact, erf form) forward and backward, 16 floats per step.
// Built with -mavx512f -mavx512bw -mavx512vl -mavx512dq -mfma (kernels/cpu/CMakeLists.txt); called only
// when active_isa() is avx512. Contracts in elementwise_internal.h.
//
// Why not libm: erff + expf per element cost ~10 ns each (the GELU and its backward were 16 % of a ViT
// block's training step); 16 lanes of the polynomial below cost ~2 ns per 16.
//
// Phi(x) = erfc(-x / sqrt2) / 2. With z = |x| / sqrt2, erfc(z) is taken from Numerical Recipes' erfcc
// (Chebyshev fit, relative error < 1.2e-7 for every z >= 0):
//   t = 1 / (1 + z/2),  erfc(z) = t exp(-z^2 + P(t)),  P a degree-9 polynomial,
// so Phi = 1 - erfc/2 for x >= 0 and erfc/2 for x < 0: the negative tail keeps its relative accuracy
// (1 + erf(x) would cancel to nothing below x ~ -4). z^2 is split exactly into hi + lo (FMA), and the
// exp reduction subtracts n ln2 from hi before adding lo, so the large argument loses no bits.
// phi(x) = exp(-z^2) / sqrt(2 pi) for the backward, from the same split.
// GCC 12 flags its own intrinsics (roundscale, scalef start from an undefined vector) as
// maybe-uninitialized when inlined: a known false positive, silenced for this file only.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include <immintrin.h>

#include <algorithm>

#include "kernels/cpu/elementwise_internal.h"
#include "kernels/cpu/simd_avx512.h"

namespace vigt::cpu::elementwise_detail {
namespace {

using avx512::exp_split;
using avx512::lane_mask;

// erfcc's exponent polynomial P(t) (Numerical Recipes 2nd ed., 6.2), Horner in t.
inline __m512 erfc_poly(__m512 t) {
  __m512 p = _mm512_set1_ps(0.17087277f);
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(-0.82215223f));
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(1.48851587f));
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(-1.13520398f));
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(0.27886807f));
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(-0.18628806f));
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(0.09678418f));
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(0.37409196f));
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(1.00002368f));
  return _mm512_fmadd_ps(p, t, _mm512_set1_ps(-1.26551223f));
}

struct Gauss {
  __m512 phi_cdf;  // Phi(x)
  __m512 e;        // exp(-x^2 / 2) (only filled when asked)
};

template <bool WITH_DENSITY>
inline Gauss gauss(__m512 x) {
  // z capped at 20 (erfc(20) ~ 1e-176 is 0 in float) so that x = +-inf gives no inf - inf in the split.
  const __m512 z = _mm512_min_ps(_mm512_mul_ps(_mm512_abs_ps(x), _mm512_set1_ps(0.70710678118654752f)), _mm512_set1_ps(20.0f));
  const __m512 t = _mm512_div_ps(_mm512_set1_ps(1.0f), _mm512_fmadd_ps(z, _mm512_set1_ps(0.5f), _mm512_set1_ps(1.0f)));
  // z^2 = x^2 / 2 = zz + zz_lo exactly, from x itself: squaring the rounded z instead would carry its
  // 6e-8 relative error into exp(-z^2) as 1.2e-7 z^2 (1e-5 at x = -12).
  const __m512 xc = _mm512_min_ps(_mm512_abs_ps(x), _mm512_set1_ps(28.0f));
  const __m512 xx = _mm512_mul_ps(xc, xc);
  const __m512 zz = _mm512_mul_ps(xx, _mm512_set1_ps(0.5f));
  const __m512 zz_lo = _mm512_mul_ps(_mm512_fmsub_ps(xc, xc, xx), _mm512_set1_ps(0.5f));
  const __m512 neg_zz = _mm512_sub_ps(_mm512_setzero_ps(), zz);
  Gauss g;
  __m512 half_erfc;
  if constexpr (WITH_DENSITY) {
    g.e = exp_split(neg_zz, _mm512_sub_ps(_mm512_setzero_ps(), zz_lo));
    // erfc = t e^{-z^2} e^{P}: the density's exponential reused, P in [-1.27, 0.1] needs no split.
    half_erfc = _mm512_mul_ps(_mm512_mul_ps(_mm512_mul_ps(t, _mm512_set1_ps(0.5f)), g.e),
                              exp_split(erfc_poly(t), _mm512_setzero_ps()));
  } else {
    g.e = _mm512_setzero_ps();
    half_erfc = _mm512_mul_ps(_mm512_mul_ps(t, _mm512_set1_ps(0.5f)), exp_split(neg_zz, _mm512_sub_ps(erfc_poly(t), zz_lo)));
  }
  const __mmask16 positive = _mm512_cmp_ps_mask(x, _mm512_setzero_ps(), _CMP_GE_OQ);
  g.phi_cdf = _mm512_mask_sub_ps(half_erfc, positive, _mm512_set1_ps(1.0f), half_erfc);
  return g;
}

}  // namespace

// Full vectors use plain loads and stores (masked stores are slow on Zen), the tail masked ones; the
// arithmetic is the same.
void gelu_avx512(const float* x, float* y, int64_t n) {
  int64_t i = 0;
  for (; i + 16 <= n; i += 16) {
    const __m512 v = _mm512_loadu_ps(x + i);
    _mm512_storeu_ps(y + i, _mm512_mul_ps(v, gauss<false>(v).phi_cdf));
  }
  if (i < n) {
    const __mmask16 m = lane_mask(n - i);
    const __m512 v = _mm512_maskz_loadu_ps(m, x + i);
    _mm512_mask_storeu_ps(y + i, m, _mm512_mul_ps(v, gauss<false>(v).phi_cdf));
  }
}

void gelu_backward_avx512(const float* gy, const float* x, float* gx, int64_t n) {
  auto derivative = [](__m512 v) {
    const Gauss g = gauss<true>(v);
    return _mm512_fmadd_ps(_mm512_mul_ps(v, _mm512_set1_ps(0.39894228040143268f)), g.e, g.phi_cdf);
  };
  int64_t i = 0;
  for (; i + 16 <= n; i += 16)
    _mm512_storeu_ps(gx + i, _mm512_mul_ps(_mm512_loadu_ps(gy + i), derivative(_mm512_loadu_ps(x + i))));
  if (i < n) {
    const __mmask16 m = lane_mask(n - i);
    const __m512 d = derivative(_mm512_maskz_loadu_ps(m, x + i));
    _mm512_mask_storeu_ps(gx + i, m, _mm512_mul_ps(_mm512_maskz_loadu_ps(m, gy + i), d));
  }
}

// 64 columns per pass: 8 double accumulators (8 independent add chains cover the add latency on two
// pipes), 4 float loads per row; a row's 256 bytes are 4 cache lines, which the hardware prefetcher
// follows down the rows. Products are formed in double (exact), as the sums are.
void column_sums_avx512(int64_t rows, int64_t j0, int64_t j1, const float* a, int64_t lda, const float* b, int64_t ldb,
                        float* out) {
  for (int64_t j = j0; j < j1; j += 64) {
    const int64_t w = std::min<int64_t>(64, j1 - j);
    __mmask16 m[4];
    for (int v = 0; v < 4; ++v) m[v] = lane_mask(w - 16 * v);
    __m512d acc[8];
    for (int v = 0; v < 8; ++v) acc[v] = _mm512_setzero_pd();
    for (int64_t i = 0; i < rows; ++i) {
      const float* ar = a + i * lda + j;
#pragma GCC unroll 4
      for (int v = 0; v < 4; ++v) {
        const __m512 x = _mm512_maskz_loadu_ps(m[v], ar + 16 * v);
        const __m512d lo = _mm512_cvtps_pd(_mm512_castps512_ps256(x));
        const __m512d hi = _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(x), 1)));
        if (b) {
          const __m512 y = _mm512_maskz_loadu_ps(m[v], b + i * ldb + j + 16 * v);
          acc[2 * v] = _mm512_fmadd_pd(lo, _mm512_cvtps_pd(_mm512_castps512_ps256(y)), acc[2 * v]);
          acc[2 * v + 1] = _mm512_fmadd_pd(hi, _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(y), 1))), acc[2 * v + 1]);
        } else {
          acc[2 * v] = _mm512_add_pd(acc[2 * v], lo);
          acc[2 * v + 1] = _mm512_add_pd(acc[2 * v + 1], hi);
        }
      }
    }
    for (int v = 0; v < 4; ++v) {
      const __m256 lo = _mm512_cvtpd_ps(acc[2 * v]), hi = _mm512_cvtpd_ps(acc[2 * v + 1]);
      const __m512 s = _mm512_insertf32x8(_mm512_castps256_ps512(lo), hi, 1);
      _mm512_mask_storeu_ps(out + j + 16 * v, m[v], s);
    }
  }
}

}  // namespace vigt::cpu::elementwise_detail
