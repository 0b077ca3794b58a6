#pragma once
// Differentiable image resizing of NCHW tensors, following torch.nn.functional.interpolate
// (recompute_scale_factor None/False) exactly: see kernels/cpu/resize.h for the source-index rules.
//
// x [N, C, H, W] f32/f64, any strides. The `size` forms return [N, C, size[0], size[1]]; the
// `_scale` forms return [N, C, floor(H * scale[0]), floor(W * scale[1])] and use the given scale
// (not the in/out ratio) in the source index when align_corners is false.
#include <array>
#include <cstdint>

#include "tensor/tensor.h"

namespace vigt {

// mode="bilinear"; gradient w.r.t. x.
Tensor interpolate_bilinear(const Tensor& x, std::array<int64_t, 2> size, bool align_corners);
Tensor interpolate_bilinear_scale(const Tensor& x, std::array<double, 2> scale_factor, bool align_corners);

// mode="bicubic" (A = -0.75, taps clamped to the border, no antialias); gradient w.r.t. x. The ViT
// pos-embed resample is interpolate_bicubic_scale(grid, {(h0 + 0.1) / M, (w0 + 0.1) / M}, false).
Tensor interpolate_bicubic(const Tensor& x, std::array<int64_t, 2> size, bool align_corners);
Tensor interpolate_bicubic_scale(const Tensor& x, std::array<double, 2> scale_factor, bool align_corners);

// mode="bilinear", antialias=True, align_corners=False (the backbone's image resize); gradient
// w.r.t. x (the adjoint filter), so gradients reach the input images.
Tensor interpolate_bilinear_antialias(const Tensor& x, std::array<int64_t, 2> size);

}  // namespace vigt
