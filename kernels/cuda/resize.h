#pragma once
// Bilinear / bicubic / antialiased-bilinear resizing of NCHW planes on the GPU, mirroring
// kernels/cpu/resize.h (same signatures, PyTorch's index rules).
//
// Every resize here is separable and linear: out[n, c] = Ay x[n, c] Ax^T with one [out, in] matrix
// per axis. The matrices are built once per (mode, axis, dtype) by running the CPU kernel on
// identity planes - so they hold exactly the CPU's weights, clamped taps already summed, with no
// second copy of the index rules - and kept on the device as bands: each row's nonzero run (2
// weights a row for bilinear, 4 for bicubic, more for antialiased downscaling). A resize is then two
// memory-bound passes, W then H, each output the sum of its row's band in order. The backward is the
// adjoint, grad_x = Ay^T grad_out Ax, with the bands of the transposed matrices: a gather,
// deterministic, no atomics. (Until session 18 the matrices were applied as two dense batched GEMMs:
// in x out multiply-adds a row where a band spends 2-4, 2.7 ms of the paper forward's kernel time;
// and a NaN spread to its whole rows through 0 * NaN. A band reads only its taps, so a NaN reaches
// the outputs whose taps include it, as on the CPU.)
#include "kernels/cpu/resize.h"
#include "tensor/tensor.h"

namespace vigt::cuda {

using cpu::ResizeAxis;
using cpu::ResizeMode;

void resize_forward(ResizeMode mode, const Tensor& x, const ResizeAxis& ah, const ResizeAxis& aw, const Tensor& out);
void resize_backward(ResizeMode mode, const Tensor& grad_out, const ResizeAxis& ah, const ResizeAxis& aw, const Tensor& grad_x);
void resize_bilinear_antialias_forward(const Tensor& x, int64_t out_h, int64_t out_w, const Tensor& out);
void resize_bilinear_antialias_backward(const Tensor& grad_out, const Tensor& grad_x);

}  // namespace vigt::cuda
