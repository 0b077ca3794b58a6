#pragma once
// 2-D convolution and transposed convolution on the CPU (f32, f64), forward and backward, as
// im2col + GEMM (kernels/cpu/gemm.h). No autograd here: autograd/ops/conv.cpp wraps these.
//
// Shapes (groups = 1, dilation = 1, PyTorch's conventions and weight layouts):
//   conv2d:            x [N, C, H, W], w [O, C, kh, kw], bias [O] or undefined, out [N, O, Ho, Wo]
//                      Ho = (H + 2 ph - kh) / sh + 1 (floor), likewise Wo.
//   conv_transpose2d:  x [N, C, H, W], w [C, O, kh, kw], bias [O] or undefined, out [N, O, Ho, Wo]
//                      Ho = (H - 1) sh - 2 ph + kh + oph, likewise Wo (output_padding < stride).
// Inputs (x, w, bias, grad_out) may have any strides; outputs and gradients are written into
// contiguous tensors the caller allocated with the shapes above.
//
// Layout choice, NCHW: the GEMM of image n is out[n] [O, Ho*Wo] = W [O, C*kh*kw] x col [C*kh*kw, Ho*Wo],
// so in NCHW both the weight (PyTorch's [O, C, kh, kw] is already that [O, K] matrix) and the
// output (rows = channels, columns = pixels) are plain row-major operands: no repacking of weights
// and no transpose of the result, and the fixtures and checkpoints are NCHW. NHWC would let a 1x1
// conv skip im2col for any stride and vectorise over channels in the gather, but every other layer
// here (LayerNorm over channels is done on token rows, bilinear resize and grid_sample per plane)
// is written for NCHW planes, and the 1x1 stride-1 case - the common one - skips im2col in NCHW too
// (col is x[n] itself).
#include <cstdint>

#include "tensor/tensor.h"

namespace vigt::cpu {

struct Conv2dGeometry {
  int64_t kh = 1, kw = 1;  // kernel size
  int64_t sh = 1, sw = 1;  // stride
  int64_t ph = 0, pw = 0;  // zero padding on each side
};

// Output spatial size of a conv2d over an [H, W] plane; throws (naming `op`) when the kernel does
// not fit the padded input or a size is non-positive.
void conv2d_output_size(const Conv2dGeometry& g, int64_t h, int64_t w, int64_t& ho, int64_t& wo, const char* op);

// out = conv2d(x, w) + bias. Column buffer: one [C*kh*kw, Ho*Wo] workspace reused for every image.
void conv2d_forward(const Tensor& x, const Tensor& w, const Tensor& bias, const Conv2dGeometry& g, const Tensor& out);

// Gradients of conv2d given grad_out [N, O, Ho, Wo]. Each of grad_x [N,C,H,W], grad_w [O,C,kh,kw],
// grad_bias [O] may be undefined (not wanted). grad_w sums the images in order n = 0, 1, ... and
// col2im runs one channel plane per thread, so results do not depend on the thread count.
void conv2d_backward(const Tensor& grad_out, const Tensor& x, const Tensor& w, const Conv2dGeometry& g,
                     const Tensor& grad_x, const Tensor& grad_w, const Tensor& grad_bias);

// out = conv_transpose2d(x, w) + bias (out sized by the caller, see above). It is the adjoint of
// conv2d: col [O*kh*kw, H*W] = W^T x[n], then col2im into out[n].
void conv_transpose2d_forward(const Tensor& x, const Tensor& w, const Tensor& bias, const Conv2dGeometry& g,
                              const Tensor& out);

// Gradients of conv_transpose2d given grad_out [N, O, Ho, Wo]; any of the three may be undefined.
void conv_transpose2d_backward(const Tensor& grad_out, const Tensor& x, const Tensor& w, const Conv2dGeometry& g,
                               const Tensor& grad_x, const Tensor& grad_w, const Tensor& grad_bias);

}  // namespace vigt::cpu
