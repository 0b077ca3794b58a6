#pragma once
// The AdamW update for one parameter tensor, fused into one pass over memory.
#include "tensor/tensor.h"

namespace vigt::cpu {

struct AdamWStep {
  double lr, beta1, beta2, eps, weight_decay;
  int64_t step;  // 1 for the first update (bias corrections use it)
};

// param, grad, exp_avg, exp_avg_sq: f32, contiguous, one shape. Updates param, exp_avg and
// exp_avg_sq in place with exactly the float32 operation sequence of torch.optim.AdamW's
// single-tensor path (torch 1.13 - 2.x, foreach=False), so results match PyTorch to rounding:
//   p  = p * f(1 - lr*wd)
//   m  = m * f(b1) + f(1 - b1) * g
//   v  = v * f(b2) + f(1 - b2) * g * g
//   p  = p + f(-lr / (1 - b1^t)) * m / (sqrt(v) / f(sqrt(1 - b2^t)) + f(eps))
// where f() rounds a double scalar to float, as PyTorch does when a Python float meets a float tensor.
void adamw_update(const AdamWStep& s, const Tensor& param, const Tensor& grad, const Tensor& exp_avg, const Tensor& exp_avg_sq);

}  // namespace vigt::cpu
