// AVX-512 AdamW update (contract in adamw_internal.h; formula in adamw.h).
// Built with -mavx512f ... -mfma (kernels/cpu/CMakeLists.txt); called only when active_isa() is avx512.
//
// Why: the portable loop does not vectorise (sqrtf may set errno, so GCC keeps it scalar): a scalar
// sqrt and two divisions per element, ~18 ms a step for the tiny model's 5.2M parameters, where a
// memory pass over their 7 x 4 bytes an element takes a few ms (bench/NOTES.md). 16 lanes a vector; one
// rounding per operation, never fused: -mfma is on for this file and GCC contracts a * b + c into an FMA
// even across separate intrinsics, so the file is built with -ffp-contract=off (CMakeLists.txt); the
// tests compare with the portable loop bitwise.
// GCC 12 false positive: the masked loads start from an undefined vector (see layer_norm_avx512.cpp).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include <immintrin.h>

#include "kernels/cpu/adamw_internal.h"

namespace vigt::cpu::adamw_detail {

void update_avx512(const AdamWConstants& c, float* p, const float* g, float* m, float* v, int64_t n) {
  const __m512 decay = _mm512_set1_ps(c.decay), b1 = _mm512_set1_ps(c.b1), omb1 = _mm512_set1_ps(c.one_minus_b1);
  const __m512 b2 = _mm512_set1_ps(c.b2), omb2 = _mm512_set1_ps(c.one_minus_b2);
  const __m512 step = _mm512_set1_ps(c.neg_step_size), bc2 = _mm512_set1_ps(c.bc2_sqrt), eps = _mm512_set1_ps(c.eps);
  for (int64_t i = 0; i < n; i += 16) {
    const __mmask16 k = n - i >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (n - i)) - 1u);
    const __m512 gi = _mm512_maskz_loadu_ps(k, g + i);
    __m512 pi = _mm512_mul_ps(_mm512_maskz_loadu_ps(k, p + i), decay);                          // p * decay
    __m512 mi = _mm512_add_ps(_mm512_mul_ps(_mm512_maskz_loadu_ps(k, m + i), b1), _mm512_mul_ps(omb1, gi));  // m b1 + (1-b1) g
    __m512 vi = _mm512_add_ps(_mm512_mul_ps(_mm512_maskz_loadu_ps(k, v + i), b2), _mm512_mul_ps(_mm512_mul_ps(omb2, gi), gi));  // v b2 + ((1-b2) g) g
    const __m512 denom = _mm512_add_ps(_mm512_div_ps(_mm512_sqrt_ps(vi), bc2), eps);           // sqrt(v) / bc2 + eps
    pi = _mm512_add_ps(pi, _mm512_div_ps(_mm512_mul_ps(step, mi), denom));                       // p + (step m) / denom
    _mm512_mask_storeu_ps(p + i, k, pi);
    _mm512_mask_storeu_ps(m + i, k, mi);
    _mm512_mask_storeu_ps(v + i, k, vi);
  }
}

}  // namespace vigt::cpu::adamw_detail
