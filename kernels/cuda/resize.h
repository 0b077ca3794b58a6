#pragma once
// Bilinear / bicubic / antialiased-bilinear resizing of NCHW planes on the GPU, mirroring
// kernels/cpu/resize.h (same signatures, PyTorch's index rules).
//
// Every resize here is separable and linear: out[n, c] = Ay x[n, c] Ax^T with one [out, in] matrix
// per axis. The matrices are built once per (mode, axis, dtype) by running the CPU kernel on
// identity planes - so they hold exactly the CPU's weights, clamped taps already summed, with no
// second copy of the index rules - and cached on the device (the position-embedding interpolation
// runs at the same sizes every step: after the first call it is two GEMMs). The backward is the
// adjoint, grad_x = Ay^T grad_out Ax: a gather formulation, deterministic, no atomics.
// Cost: a dense matrix spends in x out multiply-adds per row where a tap kernel spends 2 or 4: fine
// for the embedding grids and feature maps of this model (a few ms at most), not for large images.
// A NaN or inf in a plane spreads to every output of its rows (0 * inf), unlike the tap kernel.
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
