#pragma once
// Elementwise loss kernels on the GPU, mirroring kernels/cpu/loss.h (same stable formulas).
#include "tensor/tensor.h"

namespace vigt::cuda {

// l = max(x, 0) - x t + log1p(exp(-|x|)); x, t, out: cuda tensors of one shape, any strides.
void bce_with_logits(const Tensor& x, const Tensor& t, const Tensor& out);
// gx = (sigmoid(x) - t) * g * scale; g any strides (stride 0 for the gradient of a mean/sum).
void bce_with_logits_backward(const Tensor& g, const Tensor& x, const Tensor& t, double scale, const Tensor& gx);

}  // namespace vigt::cuda
