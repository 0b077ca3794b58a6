#pragma once
// The fused ResNet-FC stack on the GPU, mirroring kernels/cpu/residual_fc_stack.h (same operands,
// formulas and contiguity rules; f32 and f64 CUDA tensors, W <= 64).
//   forward: one thread a row, the stack's weights in shared memory.
//   backward: one thread a row recomputes its row's forward and runs the chain rule back; the block's
//   rows meet in shared memory for the weight gradients, which each block sums over its own fixed rows;
//   the per-block partials are then added in block order: deterministic, no atomics.
#include "tensor/tensor.h"

namespace vigt::cuda {

void residual_fc_stack_forward(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1,
                               const Tensor& w2, const Tensor& b2, const Tensor& head_w, const Tensor& head_b,
                               bool relu_head, const Tensor& y);
void residual_fc_stack_backward(const Tensor& gy, const Tensor& x0, const Tensor& adds, const Tensor& w1,
                                const Tensor& b1, const Tensor& w2, const Tensor& b2, const Tensor& head_w,
                                const Tensor& head_b, bool relu_head, const Tensor& g_x0, const Tensor& g_adds,
                                const Tensor& g_w1, const Tensor& g_b1, const Tensor& g_w2, const Tensor& g_b2,
                                const Tensor& g_head_w, const Tensor& g_head_b);

}  // namespace vigt::cuda
