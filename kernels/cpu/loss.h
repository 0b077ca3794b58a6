#pragma once
// Elementwise loss kernels (CPU, f32/f64).
#include "tensor/tensor.h"

namespace vigt::cpu {

// Binary cross-entropy on logits, per element, in the stable form
//     l = max(x, 0) - x t + log1p(exp(-|x|))
// which equals -[t log sigmoid(x) + (1 - t) log(1 - sigmoid(x))] but never takes the log of a
// rounded-to-zero probability nor overflows exp: finite for every finite x.
// x, t, out: one shape, any strides (t may be an expanded view); out may not alias x or t.
void bce_with_logits(const Tensor& x, const Tensor& t, const Tensor& out);
// gx = (sigmoid(x) - t) * g * scale, the derivative of l w.r.t. x (targets get none).
// g: x's shape, any strides (stride 0 for the gradient of a mean/sum); scale: 1/N for a mean, else 1.
void bce_with_logits_backward(const Tensor& g, const Tensor& x, const Tensor& t, double scale, const Tensor& gx);

}  // namespace vigt::cpu
