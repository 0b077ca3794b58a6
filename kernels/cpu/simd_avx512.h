#pragma once
// AVX-512 building blocks shared by the *_avx512.cpp kernels: lane masks, the 16 x 16 transpose of
// the packing routines, and exp for 16 floats.
//
// Only the *_avx512.cpp files include this (kernels/cpu/CMakeLists.txt builds exactly those with
// -mavx512f ...): an inline function compiled once with and once without AVX-512 in two translation
// units would be one symbol to the linker, and either copy could be kept.
#if !defined(__AVX512F__)
#error "kernels/cpu/simd_avx512.h is for the *_avx512.cpp files, built with -mavx512f"
#endif
#include <immintrin.h>

#include <cstdint>

namespace vigt::cpu::avx512 {

// The first `valid` of 16 lanes (valid may be <= 0 or >= 16).
inline __mmask16 lane_mask(int64_t valid) {
  if (valid >= 16) return __mmask16(0xFFFF);
  if (valid <= 0) return __mmask16(0);
  return __mmask16((1u << valid) - 1u);
}

// r[j] becomes column j of the 16 x 16 block whose row i was r[i]: three shuffle stages, 64 shuffles per
// 256 floats (pairs of rows interleaved, then 4-float groups, then 128-bit lanes), instead of gathering
// one float at a time.
inline void transpose16(__m512 (&r)[16]) {
  __m512 t[16];
#pragma GCC unroll 8
  for (int i = 0; i < 8; ++i) {
    t[2 * i] = _mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
    t[2 * i + 1] = _mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
  }
  // u[4g + c], 128-bit lane L = rows 4g..4g+3 of column 4L + c.
  __m512 u[16];
#pragma GCC unroll 4
  for (int g = 0; g < 4; ++g) {
    u[4 * g + 0] = _mm512_shuffle_ps(t[4 * g], t[4 * g + 2], 0x44);
    u[4 * g + 1] = _mm512_shuffle_ps(t[4 * g], t[4 * g + 2], 0xEE);
    u[4 * g + 2] = _mm512_shuffle_ps(t[4 * g + 1], t[4 * g + 3], 0x44);
    u[4 * g + 3] = _mm512_shuffle_ps(t[4 * g + 1], t[4 * g + 3], 0xEE);
  }
  // 4 x 4 transpose of 128-bit lanes for each c.
#pragma GCC unroll 4
  for (int c = 0; c < 4; ++c) {
    const __m512 v0 = _mm512_shuffle_f32x4(u[c], u[4 + c], 0x44);
    const __m512 v1 = _mm512_shuffle_f32x4(u[c], u[4 + c], 0xEE);
    const __m512 v2 = _mm512_shuffle_f32x4(u[8 + c], u[12 + c], 0x44);
    const __m512 v3 = _mm512_shuffle_f32x4(u[8 + c], u[12 + c], 0xEE);
    r[c] = _mm512_shuffle_f32x4(v0, v2, 0x88);
    r[4 + c] = _mm512_shuffle_f32x4(v0, v2, 0xDD);
    r[8 + c] = _mm512_shuffle_f32x4(v1, v3, 0x88);
    r[12 + c] = _mm512_shuffle_f32x4(v1, v3, 0xDD);
  }
}

// exp for 16 floats. x = n ln2 + r with n = round(x / ln2) and |r| <= ln2/2 (Cody-Waite: ln2 split in a
// high part of 15 significant bits, 22713 / 2^15, so n ln2_hi is exact for |n| < 2^9 - here |n| <= 151 -
// and x - n ln2_hi is exact, and a low part), exp(r) by its degree-7 Taylor polynomial (truncation r^8/8!
// < 5e-9 relative), times 2^n by scalef. x below -104 (and -inf, and NaN: max returns its second operand) gives 0 (2^-150 underflows);
// x above 88.7 overflows to inf as expf does.
namespace exp_detail {
constexpr float kLog2e = 1.44269504088896341f, kLn2Hi = 0.693145751953125f, kLn2Lo = 1.428606765330187045e-06f;

inline __m512 round_to_int(__m512 x) { return _mm512_roundscale_ps(x, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC); }

// exp(r) 2^n for |r| <= ln2/2.
inline __m512 taylor7_times_pow2(__m512 r, __m512 n) {
  __m512 y = _mm512_set1_ps(1.0f / 5040.0f);
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f / 720.0f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f / 120.0f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f / 24.0f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f / 6.0f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(0.5f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f));
  return _mm512_scalef_ps(y, n);
}
}  // namespace exp_detail

inline __m512 exp_ps(__m512 x) {
  using namespace exp_detail;
  x = _mm512_max_ps(x, _mm512_set1_ps(-104.0f));
  const __m512 n = round_to_int(_mm512_mul_ps(x, _mm512_set1_ps(kLog2e)));
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(kLn2Hi), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(kLn2Lo), r);
  return taylor7_times_pow2(r, n);
}

// exp(hi + lo) for |lo| << |hi| (a sum split exactly by an FMA): n = round((hi + lo) / ln2),
// r = (hi - n ln2_hi) + lo - n ln2_lo, so a large hi loses no bits to the rounding of hi + lo.
inline __m512 exp_split(__m512 hi, __m512 lo) {
  using namespace exp_detail;
  hi = _mm512_max_ps(hi, _mm512_set1_ps(-104.0f));
  const __m512 n = round_to_int(_mm512_mul_ps(_mm512_add_ps(hi, lo), _mm512_set1_ps(kLog2e)));
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(kLn2Hi), hi);
  r = _mm512_add_ps(r, lo);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(kLn2Lo), r);
  return taylor7_times_pow2(r, n);
}

}  // namespace vigt::cpu::avx512
