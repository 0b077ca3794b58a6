#pragma once
// Softmax and log-softmax over one dim (CPU, f32/f64), forward and backward.
//
// Every tensor argument has the same shape; any strides (a transposed or sliced view is read in
// place). `dim` is already wrapped into [0, ndim). Each row along `dim` is computed by one thread:
//   forward:  m = max_i x_i;  s = sum_i exp(x_i - m)  (max-subtracted: exp never overflows)
//             softmax y_i = exp(x_i - m) / s;  log_softmax y_i = (x_i - m) - log s
//   backward (y is the saved forward output, g = dL/dy):
//             softmax      gx_i = y_i * (g_i - sum_j g_j y_j)      (Jacobian diag(y) - y y^T)
//             log_softmax  gx_i = g_i - exp(y_i) * sum_j g_j       (Jacobian I - 1 softmax^T)
// Sums of f32 rows accumulate in double, in index order, so results do not depend on threads.
// A row that is all -inf gives NaN (0/0), as PyTorch does; a NaN anywhere in a row makes the row NaN.
#include "tensor/tensor.h"

namespace vigt::cpu {

// x: input of any shape/strides; y: output, same shape (any strides, usually fresh contiguous).
void softmax_forward(const Tensor& x, int64_t dim, const Tensor& y);
void log_softmax_forward(const Tensor& x, int64_t dim, const Tensor& y);
// grad_y: incoming gradient (any strides, stride 0 allowed); y: forward output; grad_x: result.
void softmax_backward(const Tensor& grad_y, const Tensor& y, int64_t dim, const Tensor& grad_x);
void log_softmax_backward(const Tensor& grad_y, const Tensor& y, int64_t dim, const Tensor& grad_x);

}  // namespace vigt::cpu
