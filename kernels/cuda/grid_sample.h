#pragma once
// 2-D bilinear grid_sample on the GPU, forward and backward, mirroring kernels/cpu/grid_sample.h
// (same shapes, padding modes, align_corners rule and gradient conventions).
//
// Determinism without float atomics (grad_x is a scatter: several sample points add into one
// pixel): the backward first lists, for every input pixel, the (point, tap) entries that touch it,
// by a stable radix sort of the 4 taps of every point keyed by pixel (cub::DeviceRadixSort, stable,
// so each pixel's entries stay in increasing point order), then one thread per (image, channel,
// pixel) sums its entries in that order. That is the CPU kernel's order (points in order, each
// adding w * g into the pixel), and the products and sums are rounded one at a time (no FMA), so
// grad_x matches the CPU bit for bit. grad_grid sums over channels per point in double, as the CPU.
#include "kernels/cpu/grid_sample.h"
#include "tensor/tensor.h"

namespace vigt::cuda {

using cpu::GridPadding;

// x [N, C, H, W] any strides, grid [N, Ho, Wo, 2] any strides, out [N, C, Ho, Wo] contiguous or
// channels-last (stored [N, Ho, Wo, C]; then x is read channels-last too, copied so if it is not).
void grid_sample_forward(const Tensor& x, const Tensor& grid, GridPadding padding, bool align_corners, const Tensor& out);
// grad_out [N, C, Ho, Wo] any strides; grad_x [N, C, H, W] and grad_grid [N, Ho, Wo, 2] contiguous
// outputs, either may be undefined.
void grid_sample_backward(const Tensor& grad_out, const Tensor& x, const Tensor& grid, GridPadding padding, bool align_corners,
                          const Tensor& grad_x, const Tensor& grad_grid);

}  // namespace vigt::cuda
