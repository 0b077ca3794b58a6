#pragma once
// Differentiable softmax and log_softmax over one dim (kernels: kernels/cpu/softmax.h).
//   x: any shape with at least one dim, any strides, f32/f64; dim may be negative.
//   Returns a new contiguous tensor of x's shape. The backward uses the saved output only.
// A row that is entirely -inf gives NaN, as in PyTorch (attention() handles fully masked rows itself).
#include "tensor/tensor.h"

namespace vigt {

Tensor softmax(const Tensor& x, int64_t dim);
Tensor log_softmax(const Tensor& x, int64_t dim);

}  // namespace vigt
