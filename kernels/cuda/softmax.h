#pragma once
// Softmax and log-softmax over one dim on the GPU, mirroring kernels/cpu/softmax.h (same
// signatures, formulas, NaN and all -inf rules; row sums in double). Every tensor is a cuda
// tensor of one shape, any strides; `dim` is already wrapped.
#include "tensor/tensor.h"

namespace vigt::cuda {

void softmax_forward(const Tensor& x, int64_t dim, const Tensor& y);
void log_softmax_forward(const Tensor& x, int64_t dim, const Tensor& y);
void softmax_backward(const Tensor& grad_y, const Tensor& y, int64_t dim, const Tensor& grad_x);
void log_softmax_backward(const Tensor& grad_y, const Tensor& y, int64_t dim, const Tensor& grad_x);

}  // namespace vigt::cuda
