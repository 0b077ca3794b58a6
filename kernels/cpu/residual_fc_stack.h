#pragma once
// The implicit decoder's ResNet-FC stack (vigt-reference.md 2.6) as one kernel: K residual blocks of
// width W with an additive input per block, then a linear head (CPU, f32/f64), forward and backward.
//
//   net = x0                                              x0 [M, W]
//   for k = 0 .. K-1:
//     x   = net + adds[:, kW:(k+1)W]                      adds [M, K*W], optional (absent: 0)
//     r   = relu(x)                                       the official in-place ReLU: the skip carries relu(x)
//     a   = relu(r W1_k^T + b1_k)                         W1_k = w1[kW:(k+1)W, :] [W, W] (out x in), b1 [K*W]
//     net = r + a W2_k^T + b2_k                           W2_k = w2[kW:(k+1)W, :] [W, W], b2 [K*W]
//   y = h Wh^T + bh,  h = relu(net) if relu_head else net Wh [O, W], bh [O] optional; y [M, O]
//
// The decoder's occupancy predictor is this with K = 5 and a 1-wide head (adds = the blocks' feature
// projections), its offset predictor with K = 1, no adds and a 2-wide head without bias or ReLU.
//
// Why one kernel: at W = 32 each layer is an [M, 32] x [32, 32] product, 16 flops per byte of its
// input and output, so as separate ops the stack is ~25 passes of [M, W] activations through memory
// (adds, ReLUs, their masks in backward, gradient sums) for very little arithmetic. Here a block of
// 64 rows stays in L1/L2 through every layer; the backward recomputes the forward per row block
// from x0 and adds (flash-style: nothing is saved but the inputs), then runs the chain rule back:
//   dh = dy Wh;  dnet = relu_head ? dh * [net > 0] : dh
//   per block, last first:  da = dnet W2_k;  du = da * [a > 0];  dr = dnet + du W1_k;  dx = dr * [r > 0]
//     dW2_k += dnet^T a,  db2_k += sum dnet,  dW1_k += du^T r,  db1_k += sum du,  dadds_k = dx,  dnet = dx
//   dx0 = dnet;  dWh += dy^T h,  dbh += sum dy
// Derivation: docs/derivations/residual_fc_stack.md.
//
// Determinism: rows are split into G = min(64, ceil(M / 256)) fixed groups (G depends on M only); a
// group sums its weight gradients over its rows in row order, and the G partial sums are added in group
// order, so the result is bitwise the same at any thread count.
#include "tensor/tensor.h"

namespace vigt::cpu {

struct ResidualFcStackDims {
  int64_t rows = 0, width = 0, blocks = 0, outputs = 0;  // M, W, K, O
};

// The shape rules below, shared with the CUDA kernels: checks every operand's shape, dtype and
// contiguity (not its device) and, where given, every gradient output's and y's; throws naming the
// operand and the expected shape.
ResidualFcStackDims residual_fc_stack_dims(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1,
                                           const Tensor& w2, const Tensor& b2, const Tensor& head_w, const Tensor& head_b);
void residual_fc_stack_check_output(const Tensor& x0, const ResidualFcStackDims& d, const Tensor& y, const char* what);
void residual_fc_stack_check_grads(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1, const Tensor& w2,
                                   const Tensor& b2, const Tensor& head_w, const ResidualFcStackDims& d, const Tensor& g_x0,
                                   const Tensor& g_adds, const Tensor& g_w1, const Tensor& g_b1, const Tensor& g_w2,
                                   const Tensor& g_b2, const Tensor& g_head_w, const Tensor& g_head_b);

// All tensors contiguous, one dtype (f32 or f64); `adds` and `head_b` may be undefined. y [M, O].
void residual_fc_stack_forward(const Tensor& x0, const Tensor& adds, const Tensor& w1, const Tensor& b1,
                               const Tensor& w2, const Tensor& b2, const Tensor& head_w, const Tensor& head_b,
                               bool relu_head, const Tensor& y);

// gy [M, O] contiguous. Every gradient output (the inputs' shapes, contiguous) may be undefined when not
// wanted; the defined ones are overwritten.
void residual_fc_stack_backward(const Tensor& gy, const Tensor& x0, const Tensor& adds, const Tensor& w1,
                                const Tensor& b1, const Tensor& w2, const Tensor& b2, const Tensor& head_w,
                                const Tensor& head_b, bool relu_head, const Tensor& g_x0, const Tensor& g_adds,
                                const Tensor& g_w1, const Tensor& g_b1, const Tensor& g_w2, const Tensor& g_b2,
                                const Tensor& g_head_w, const Tensor& g_head_b);

}  // namespace vigt::cpu
