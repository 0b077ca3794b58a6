// AVX-512 build of the fused ResNet-FC stack's row blocks (residual_fc_stack_internal.h), for f32 with
// a width W that is a multiple of 16 up to 64. Built with -mavx512f ... (kernels/cpu/CMakeLists.txt);
// called only when active_isa() is avx512.
//
// The product c[p, :] (+)= sum_j a(p, j) * b[j, :] keeps a PB x (W / 16) block of c in zmm registers
// (8 x 2 = 16 accumulators at W = 32) and streams j: one load of b's row per j serves PB broadcast
// FMAs, the 12 x 32 GEMM microkernel's shape cut to the stack's width. Every element of c is summed
// over j in order, as the portable product does (the two differ only by FMA contraction).
#include <immintrin.h>

#include "kernels/cpu/residual_fc_stack_internal.h"

namespace vigt::cpu::residual_fc_stack_detail {
namespace {

template <int V, int PB>
inline void product_tile(int64_t J, int64_t W, const float* a, int64_t sp, int64_t sj, const float* b,
                         const float* bias, bool accumulate, float* c) {
  __m512 acc[PB][V];
#pragma GCC unroll 8
  for (int p = 0; p < PB; ++p)
#pragma GCC unroll 4
    for (int v = 0; v < V; ++v)
      acc[p][v] = accumulate ? _mm512_loadu_ps(c + p * W + 16 * v) : bias ? _mm512_loadu_ps(bias + 16 * v) : _mm512_setzero_ps();
  for (int64_t j = 0; j < J; ++j) {
    __m512 bj[V];
#pragma GCC unroll 4
    for (int v = 0; v < V; ++v) bj[v] = _mm512_loadu_ps(b + j * W + 16 * v);
#pragma GCC unroll 8
    for (int p = 0; p < PB; ++p) {
      const __m512 s = _mm512_set1_ps(a[p * sp + j * sj]);
#pragma GCC unroll 4
      for (int v = 0; v < V; ++v) acc[p][v] = _mm512_fmadd_ps(s, bj[v], acc[p][v]);
    }
  }
#pragma GCC unroll 8
  for (int p = 0; p < PB; ++p)
#pragma GCC unroll 4
    for (int v = 0; v < V; ++v) _mm512_storeu_ps(c + p * W + 16 * v, acc[p][v]);
}

template <int V>
void product_width(int64_t P, int64_t J, int64_t W, const float* a, int64_t sp, int64_t sj, const float* b,
                   const float* bias, bool accumulate, float* c) {
  constexpr int PB = V >= 4 ? 4 : 8;  // PB * V <= 16 accumulators, the rest of the 32 zmm for b and broadcasts
  int64_t p = 0;
  for (; p + PB <= P; p += PB) product_tile<V, PB>(J, W, a + p * sp, sp, sj, b, bias, accumulate, c + p * W);
  for (; p < P; ++p) product_tile<V, 1>(J, W, a + p * sp, sp, sj, b, bias, accumulate, c + p * W);
}

struct Avx512Product {
  static void run(int64_t P, int64_t J, int64_t W, const float* a, int64_t sp, int64_t sj, const float* b,
                  const float* bias, bool accumulate, float* c) {
    switch (W / 16) {
      case 1: return product_width<1>(P, J, W, a, sp, sj, b, bias, accumulate, c);
      case 2: return product_width<2>(P, J, W, a, sp, sj, b, bias, accumulate, c);
      case 3: return product_width<3>(P, J, W, a, sp, sj, b, bias, accumulate, c);
      default: return product_width<4>(P, J, W, a, sp, sj, b, bias, accumulate, c);
    }
  }
};

using Rows = RowBlock<float, Avx512Product>;

}  // namespace

bool avx512_supports_width(int64_t W) { return W > 0 && W % 16 == 0 && W <= 64; }

void forward_rows_avx512(const Operands<float>& o, int64_t r0, int64_t n, float* scratch, float* y) {
  Rows::forward(o, r0, n, scratch, y);
}

void backward_rows_avx512(const Operands<float>& o, const float* gy, int64_t r0, int64_t n, float* scratch,
                          float* g_x0, float* g_adds, float* partial) {
  Rows::backward(o, gy, r0, n, scratch, g_x0, g_adds, partial);
}

}  // namespace vigt::cpu::residual_fc_stack_detail
