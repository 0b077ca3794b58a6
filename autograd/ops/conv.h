#pragma once
// Differentiable 2-D convolution and transposed convolution (groups 1, dilation 1), NCHW, with
// PyTorch's argument conventions and weight layouts. Kernels: kernels/cpu/conv.h (im2col + GEMM).
#include <array>
#include <cstdint>

#include "tensor/tensor.h"

namespace vigt {

// x [N, C, H, W]; w [O, C, kh, kw]; bias [O] or an undefined Tensor (no bias);
// stride (sh, sw) >= 1; padding (ph, pw) >= 0 zeros on each side.
// Returns [N, O, (H + 2ph - kh)/sh + 1, (W + 2pw - kw)/sw + 1]. Gradients flow to x, w and bias.
Tensor conv2d(const Tensor& x, const Tensor& w, const Tensor& bias = Tensor(), std::array<int64_t, 2> stride = {1, 1},
              std::array<int64_t, 2> padding = {0, 0});

// x [N, C, H, W]; w [C, O, kh, kw] (PyTorch's ConvTranspose2d layout: in, out, kh, kw); bias [O] or
// undefined; output_padding (oph, opw) < stride adds rows/columns at the bottom/right.
// Returns [N, O, (H-1)sh - 2ph + kh + oph, (W-1)sw - 2pw + kw + opw]: the adjoint of conv2d.
Tensor conv_transpose2d(const Tensor& x, const Tensor& w, const Tensor& bias = Tensor(), std::array<int64_t, 2> stride = {1, 1},
                        std::array<int64_t, 2> padding = {0, 0}, std::array<int64_t, 2> output_padding = {0, 0});

}  // namespace vigt
