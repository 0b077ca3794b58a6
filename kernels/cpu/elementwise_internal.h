#pragma once
// Internal SIMD pieces of the elementwise kernels (elementwise.cpp dispatches to them for f32 runs with
// unit strides when active_isa() allows). Not part of the public API in elementwise.h.
#include <cstdint>

namespace vigt::cpu::elementwise_detail {

// Exact (erf) GELU over n contiguous floats: y[i] = x[i] * Phi(x[i]), Phi the standard normal CDF.
// y may alias x. Every lane runs the same arithmetic, so a value never depends on where a run starts.
void gelu_avx512(const float* x, float* y, int64_t n);
// gx[i] = gy[i] * (Phi(x[i]) + x[i] phi(x[i])), phi the standard normal density; gx may alias gy or x.
void gelu_backward_avx512(const float* gy, const float* x, float* gx, int64_t n);

// out[j] = sum over rows of a[i*lda + j] (* b[i*ldb + j] when b is not null) for j in [j0, j1), in
// double, row by row; see column_sums in elementwise.h.
void column_sums_avx512(int64_t rows, int64_t j0, int64_t j1, const float* a, int64_t lda, const float* b, int64_t ldb,
                        float* out);

}  // namespace vigt::cpu::elementwise_detail
