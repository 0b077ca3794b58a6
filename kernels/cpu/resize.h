#pragma once
// Bilinear and bicubic resizing of NCHW planes (CPU, f32/f64), bit-for-bit the index rules of
// torch.nn.functional.interpolate (recompute_scale_factor None/False), and PyTorch's antialiased
// bilinear downscale (upsample_bilinear2d_aa). No autograd here: autograd/ops/resize.cpp wraps it.
//
// Every function takes x [N, C, H, W] (any strides) and writes a contiguous out [N, C, Ho, Wo]
// (backward: grad_out [N, C, Ho, Wo] any strides -> contiguous grad_x [N, C, H, W]).
//
// Source index of output index i along one axis (PyTorch aten/src/ATen/native/UpSample.h):
//   align_corners:  src = i * (in - 1) / (out - 1)               (0 when out == 1)
//   otherwise:      src = (i + 0.5) * r - 0.5,  r = 1 / scale_factor when a scale factor was
//                   given, else in / out  - the given scale, not the in/out ratio, so
//                   scale_factor (h0 + 0.1) / M moves every source index (vigt-reference.md 2.2);
//                   bilinear clamps src below at 0, bicubic does not (its taps clamp instead).
// r and src are computed in the tensor's dtype (float for f32), as PyTorch's CPU kernels do, so a
// floor() at a boundary goes the same way.
#include <cstdint>
#include <optional>

#include "tensor/tensor.h"

namespace vigt::cpu {

enum class ResizeMode { bilinear, bicubic };

// One axis of a resize.
struct ResizeAxis {
  int64_t in = 1, out = 1;
  bool align_corners = false;
  std::optional<double> scale_factor;  // the user's scale factor, if one was given instead of a size
};

// Output size PyTorch derives from a scale factor: floor(in * scale) (in double, as Python does).
int64_t resize_output_size(int64_t in, double scale_factor);

// bilinear: out = sum over the 2x2 taps of wy * wx * x (equal in and out sizes copy the axis, as
//           PyTorch's CPU kernel does). bicubic: 4x4 taps, Keys' cubic convolution with A = -0.75,
//           tap indices clamped to [0, in - 1].
void resize_forward(ResizeMode mode, const Tensor& x, const ResizeAxis& ah, const ResizeAxis& aw, const Tensor& out);
// The adjoint: grad_x[taps] += weights * grad_out. Planes (n, c) run in parallel, each serially in
// a fixed order: deterministic, no atomics.
void resize_backward(ResizeMode mode, const Tensor& grad_out, const ResizeAxis& ah, const ResizeAxis& aw, const Tensor& grad_x);

// Antialiased bilinear (align_corners false, sizes given): separable triangle filter whose support
// is scaled by in/out when downscaling (PIL's BILINEAR); the W pass runs first, then the H pass,
// through an intermediate [N, C, H, Wo] buffer, as upsample_bilinear2d_aa on the CPU. An axis whose
// size does not change is skipped. Forward only.
void resize_bilinear_antialias_forward(const Tensor& x, int64_t out_h, int64_t out_w, const Tensor& out);
// The adjoint: grad_x [N, C, H, W] (written) from grad_out [N, C, out_h, out_w] (any strides).
void resize_bilinear_antialias_backward(const Tensor& grad_out, const Tensor& grad_x);

}  // namespace vigt::cpu
