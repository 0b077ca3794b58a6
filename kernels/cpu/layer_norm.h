#pragma once
// Layer normalization over the last dim (CPU, f32/f64), forward and backward.
//
// Shapes: x [R..., C] (any strides), weight [C] and bias [C] optional (undefined Tensor = absent,
// any stride), y of x's shape, mean and rstd of shape [R...] (contiguous, x's dtype; row r of the
// row-major outer index is element r).
//   forward (PyTorch's biased variance):
//     mu = sum_c x_c / C;  var = sum_c (x_c - mu)^2 / C  (two passes: no cancellation of E[x^2] - mu^2)
//     rstd = 1 / sqrt(var + eps);  xhat_c = (x_c - mu) * rstd;  y_c = xhat_c * w_c + b_c
//   backward (llm.c layernorm_backward): with dxhat_c = g_c * w_c,
//     dx_c = rstd * (dxhat_c - mean_c(dxhat) - xhat_c * mean_c(dxhat * xhat))
//     dw_c = sum_rows g_c * xhat_c;  db_c = sum_rows g_c
// Row sums accumulate in double. dx is parallel over rows; dw/db are parallel over blocks of
// columns with each column summed over all rows in row order, so no thread ever shares an
// accumulator: bitwise the same result at any thread count, no per-thread scratch.
#include "tensor/tensor.h"

namespace vigt::cpu {

void layer_norm_forward(const Tensor& x, const Tensor& weight, const Tensor& bias, double eps, const Tensor& y,
                        const Tensor& mean, const Tensor& rstd);

// grad_y: x's shape, any strides (stride 0 allowed). grad_x: x's shape. grad_weight / grad_bias:
// [C] outputs, each undefined when not wanted (they are overwritten, not accumulated).
void layer_norm_backward(const Tensor& grad_y, const Tensor& x, const Tensor& weight, const Tensor& mean,
                         const Tensor& rstd, const Tensor& grad_x, const Tensor& grad_weight, const Tensor& grad_bias);

}  // namespace vigt::cpu
