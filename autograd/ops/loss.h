#pragma once
// Differentiable losses (kernels: kernels/cpu/loss.h).
#include "tensor/tensor.h"

namespace vigt {

enum class Reduction { none, mean, sum };

// torch.nn.functional.binary_cross_entropy_with_logits without weights:
//   logits, targets: one shape, one float dtype, any strides; targets in [0, 1] (soft labels allowed).
//   l = max(x, 0) - x t + log1p(exp(-|x|)) per element (stable: finite for any finite logit);
//   none -> l (logits' shape), sum -> sum(l) ([]), mean -> sum(l) / N ([]; NaN when N == 0, as torch).
// Gradient: only w.r.t. the logits, (sigmoid(x) - t) * g (/ N for mean). The targets get NO gradient
// even if they require one (they are labels in this model); the sums run in f64 in a fixed order.
Tensor binary_cross_entropy_with_logits(const Tensor& logits, const Tensor& targets, Reduction reduction = Reduction::mean);

}  // namespace vigt
