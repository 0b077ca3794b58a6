#pragma once
// The implicit decoder's ResNet-FC stack as one differentiable op: K residual blocks of width W, each
// adding its own columns of `adds`, then a linear head. The formulas, shapes and the determinism
// argument are those of kernels/cpu/residual_fc_stack.h; CUDA tensors run kernels/cuda/residual_fc_stack.h.
// It equals, to rounding, the composed definition (tested against it forward and backward):
//   net = x0
//   for k: r = relu(net + adds[..., kW:(k+1)W]);
//          net = r + linear(relu(linear(r, w1[kW:(k+1)W], b1[kW:(k+1)W])), w2[kW:(k+1)W], b2[kW:(k+1)W])
//   y = linear(relu_head ? relu(net) : net, head_w, head_b)
// x0 [..., W]; adds [..., K*W] or undefined; w1, w2 [K*W, W]; b1, b2 [K*W]; head_w [O, W]; head_b [O] or
// undefined -> y [..., O]. f32 or f64; under BF16 autocast it stays f32 (its products are W wide: too
// narrow to gain from tensor cores, and the activations never leave the kernel). The backward recomputes
// the forward from x0 and adds (saved: the inputs only); it is not itself differentiable.
#include "tensor/tensor.h"

namespace vigt {

Tensor residual_fc_stack(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1, const Tensor& w2,
                         const Tensor& b2, const Tensor& head_w, const Tensor& head_b, bool relu_head);

}  // namespace vigt
