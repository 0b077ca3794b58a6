#pragma once
// 2-D convolution and transposed convolution on the GPU (f32, f64), forward and backward, mirroring
// kernels/cpu/conv.h (same shapes, weight layouts, geometry struct and output conventions).
//
// The products run in w's dtype. Every other tensor (x, bias, out, grad_out and the gradients) has
// x's dtype, which is w's, or f32 with a bf16 w: BF16 autocast (autograd/autocast.h), where im2col
// writes bf16 columns straight from f32 x, grad_out is cast once, and the products accumulate in f32
// into f32 results (grad_w included, so the f32 master weights get f32 gradients).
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
