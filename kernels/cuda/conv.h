#pragma once
// 2-D convolution and transposed convolution on the GPU (f32, f64), forward and backward, mirroring
// kernels/cpu/conv.h (same shapes, weight layouts, geometry struct and output conventions).
//
// This first version is explicit im2col + the batched GEMM (kernels/cuda/linalg.h), over groups of
// images sized so the column buffer stays under 256 MiB; implicit GEMM (no column buffer) is the
// planned faster path. col2im is a gather - each input pixel sums the (ky, kx) taps that reach it,
// in tap order - so nothing needs atomics and results are deterministic. grad_w sums the images in
// order n = 0, 1, ... (one accumulating GEMM per image), as the CPU.
#include "kernels/cpu/conv.h"
#include "tensor/tensor.h"

namespace vigt::cuda {

using cpu::Conv2dGeometry;

void conv2d_forward(const Tensor& x, const Tensor& w, const Tensor& bias, const Conv2dGeometry& g, const Tensor& out);
void conv2d_backward(const Tensor& grad_out, const Tensor& x, const Tensor& w, const Conv2dGeometry& g, const Tensor& grad_x,
                     const Tensor& grad_w, const Tensor& grad_bias);
void conv_transpose2d_forward(const Tensor& x, const Tensor& w, const Tensor& bias, const Conv2dGeometry& g, const Tensor& out);
void conv_transpose2d_backward(const Tensor& grad_out, const Tensor& x, const Tensor& w, const Conv2dGeometry& g, const Tensor& grad_x,
                               const Tensor& grad_w, const Tensor& grad_bias);

}  // namespace vigt::cuda
