#pragma once
// Differentiable layer normalization over the last dim (kernels: kernels/cpu/layer_norm.h).
#include "tensor/tensor.h"

namespace vigt {

// x: [..., C] f32/f64, any strides. weight, bias: [C] or undefined Tensor() (absent: scale 1,
// shift 0). eps is added to the biased variance, as torch.nn.functional.layer_norm (the model
// uses both 1e-6 and 1e-5). Returns a new contiguous tensor of x's shape. Saves x, mean, rstd.
Tensor layer_norm(const Tensor& x, const Tensor& weight, const Tensor& bias, double eps);

}  // namespace vigt
