// Step 1a of the ladder: BLIS's cache blocking (JC -> PC -> IC) without packing. The operands are
// read in place through their strides, so the inner loop is fast only when B rows are contiguous
// (NN, TN); the packed variant removes that dependence on layout.
#include <algorithm>

#include "kernels/cpu/gemm_internal.h"

namespace vigt::cpu::gemm_detail {

// g: see GemmArgs. bs: only kc, mc, nc are used. C is scaled by beta (and gets the bias) once, then each KC block adds
// alpha * (its partial product), accumulated axpy-style along the rows of C.
template <typename T>
void gemm_blocked(const GemmArgs<T>& g, const GemmBlockSizes& bs) {
  for (int64_t i = 0; i < g.m; ++i) {
    T* row = g.c + i * g.ldc;
    for (int64_t j = 0; j < g.n; ++j) row[j] = (g.beta == T(0) ? T(0) : g.beta * row[j]) + (g.bias ? g.bias[j] : T(0));
  }
  for (int64_t jc = 0; jc < g.n; jc += bs.nc) {
    const int64_t nc = std::min(bs.nc, g.n - jc);
    for (int64_t pc = 0; pc < g.k; pc += bs.kc) {
      const int64_t kc = std::min(bs.kc, g.k - pc);
      for (int64_t ic = 0; ic < g.m; ic += bs.mc) {
        const int64_t mc = std::min(bs.mc, g.m - ic);
        for (int64_t i = ic; i < ic + mc; ++i) {
          T* crow = g.c + i * g.ldc + jc;
          for (int64_t p = pc; p < pc + kc; ++p) {
            const T a = g.alpha * g.a[i * g.rs_a + p * g.cs_a];
            const T* brow = g.b + p * g.rs_b + jc * g.cs_b;
            for (int64_t j = 0; j < nc; ++j) crow[j] += a * brow[j * g.cs_b];
          }
        }
      }
    }
  }
}

template void gemm_blocked<float>(const GemmArgs<float>&, const GemmBlockSizes&);
template void gemm_blocked<double>(const GemmArgs<double>&, const GemmBlockSizes&);

}  // namespace vigt::cpu::gemm_detail
