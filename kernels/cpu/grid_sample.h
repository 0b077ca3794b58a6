#pragma once
// 2-D grid_sample, bilinear, padding zeros or border, align_corners true/false (CPU, f32/f64),
// forward and backward w.r.t. both the input and the grid, with PyTorch's exact conventions
// (aten/src/ATen/native/GridSampler.h). No autograd here: autograd/ops/grid_sample.cpp wraps it.
//
//   x      [N, C, H, W]      the image / feature map, any strides
//   grid   [N, Ho, Wo, 2]    sample positions; grid[..., 0] = x indexes W, grid[..., 1] = y indexes H,
//                            both in [-1, 1] (-1 and 1 are the outer pixel edges when
//                            align_corners is false, the outer pixel centres when it is true); any strides
//   out    [N, C, Ho, Wo]    contiguous, or channels-last (stored [N, Ho, Wo, C])
//
// Sampling points (a 1 x P grid, the decoder's) reads x channels-last - x itself if its channels are
// contiguous, else a copy made per call - so each tap's C values are one contiguous run; the values and
// their rounding are those of the plane-by-plane path.
//
// Pixel coordinate of a grid value g along an axis of `size` pixels:
//   align_corners:  ix = (g + 1) / 2 * (size - 1)        d ix / d g = (size - 1) / 2
//   otherwise:      ix = ((g + 1) * size - 1) / 2        d ix / d g = size / 2
// border padding clamps ix to [0, size - 1] (the coordinate, not the taps) and its derivative is 0
// where clamped - including exactly at the border, as PyTorch (clip_coordinates_set_grad). zeros
// padding reads 0 for taps outside the image. Then 4-tap bilinear on floor(ix), floor(iy).
#include "tensor/tensor.h"

namespace vigt::cpu {

enum class GridPadding { zeros, border };

// out[n, c, h, w] = bilinear sample of x[n, c] at grid[n, h, w]. Parallel over sample points, each
// point's coordinates computed once for all channels.
void grid_sample_forward(const Tensor& x, const Tensor& grid, GridPadding padding, bool align_corners, const Tensor& out);

// grad_out [N, C, Ho, Wo] any strides. grad_x [N, C, H, W] and grad_grid [N, Ho, Wo, 2] are
// contiguous outputs; either may be undefined (not wanted).
// grad_x is a scatter: its planes are split between threads, each thread walks every sample point
// in order and adds only into its own planes - deterministic, no atomics. grad_grid sums over
// channels per point (accumulated in double, fixed order).
void grid_sample_backward(const Tensor& grad_out, const Tensor& x, const Tensor& grid, GridPadding padding, bool align_corners,
                          const Tensor& grad_x, const Tensor& grad_grid);

}  // namespace vigt::cpu
