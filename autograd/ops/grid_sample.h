#pragma once
// Differentiable 2-D grid_sample (torch.nn.functional.grid_sample, mode="bilinear"), with
// gradients w.r.t. the input AND the sampling grid. Conventions: kernels/cpu/grid_sample.h.
#include "tensor/tensor.h"

namespace vigt {

enum class GridSamplePadding { zeros, border };

// x [N, C, H, W]; grid [N, Ho, Wo, 2] with (x, y) in [-1, 1], x indexing W; same dtype (f32/f64).
// Returns [N, C, Ho, Wo]. Under border padding the coordinate is clamped, so the grid gradient is
// 0 where it was clamped (as PyTorch).
Tensor grid_sample(const Tensor& x, const Tensor& grid, GridSamplePadding padding = GridSamplePadding::zeros, bool align_corners = false);

}  // namespace vigt
