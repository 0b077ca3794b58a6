#pragma once
// AVX-512 row pieces of the layer norm (layer_norm.cpp dispatches to them for f32 rows with unit
// strides when active_isa() is avx512). Same formulas as layer_norm.h, sums in double.
#include <cstdint>

namespace vigt::cpu::layer_norm_detail {

// One row of n contiguous floats: y = (x - mu) * rstd * w + b (w, b contiguous [n], either may be null);
// writes *mean = mu, *rstd.
void forward_row_avx512(const float* x, int64_t n, const float* w, const float* b, double eps, float* y, float* mean,
                        float* rstd);
// One row: gx = rstd * (d - mean(d) - xhat * mean(d * xhat)), d = g * w (w null: d = g), xhat = (x - mu) * rstd.
void backward_row_avx512(const float* g, const float* x, int64_t n, const float* w, float mu, float rstd, float* gx);
// Columns [c0, c1) (c1 - c0 <= 64) of dw = sum_rows g * xhat and db = sum_rows g, rows in order, in double;
// row r of g and x starts at g + r * ldg, x + r * ldx. gw / gb (indexed by column) may be null.
void weight_grads_avx512(int64_t rows, int64_t c0, int64_t c1, const float* g, int64_t ldg, const float* x, int64_t ldx,
                         const float* mean, const float* rstd, float* gw, float* gb);

}  // namespace vigt::cpu::layer_norm_detail
