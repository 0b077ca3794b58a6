// Step 0 of the ladder: one dot product per element of C, read through the operands' strides.
#include "kernels/cpu/gemm_internal.h"

namespace vigt::cpu::gemm_detail {

// g: see GemmArgs (m x n x k, strided A and B, row-major C). Accumulates in T, in k order.
template <typename T>
void gemm_naive(const GemmArgs<T>& g) {
  for (int64_t i = 0; i < g.m; ++i) {
    for (int64_t j = 0; j < g.n; ++j) {
      T acc = 0;
      for (int64_t p = 0; p < g.k; ++p) acc += g.a[i * g.rs_a + p * g.cs_a] * g.b[p * g.rs_b + j * g.cs_b];
      T& out = g.c[i * g.ldc + j];
      out = g.beta == T(0) ? g.alpha * acc : g.alpha * acc + g.beta * out;
      if (g.bias) out += g.bias[j];
    }
  }
}

template void gemm_naive<float>(const GemmArgs<float>&);
template void gemm_naive<double>(const GemmArgs<double>&);

}  // namespace vigt::cpu::gemm_detail
