#pragma once
// Layer normalization over the last dim on the GPU, mirroring kernels/cpu/layer_norm.h (same
// shapes, formulas and two-pass statistics in double). All tensors are cuda tensors.
//   forward: one block per row.
//   backward: dx one block per row; dw/db as column sums over rows in two fixed passes (row
//   chunks of kRowChunk rows -> [chunks, C] partials in double, then each column's partials summed
//   in chunk order): deterministic, no atomics.
#include "tensor/tensor.h"

namespace vigt::cuda {

void layer_norm_forward(const Tensor& x, const Tensor& weight, const Tensor& bias, double eps, const Tensor& y,
                        const Tensor& mean, const Tensor& rstd);
void layer_norm_backward(const Tensor& grad_y, const Tensor& x, const Tensor& weight, const Tensor& mean,
                         const Tensor& rstd, const Tensor& grad_x, const Tensor& grad_weight, const Tensor& grad_bias);

}  // namespace vigt::cuda
