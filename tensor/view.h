#pragma once
// Raw views: new shape/strides/offset over the same storage, never a copy, no autograd history.
// autograd/ops/view_ops.h wraps each one into a differentiable op; kernels use these directly.
#include <optional>

#include "tensor/tensor.h"

namespace vigt::view {

Tensor as_strided(const Tensor& t, const Shape& shape, const Shape& strides, int64_t offset);

// Resolves one -1 in `shape` against numel; throws when the sizes do not match.
Shape infer_shape(const Shape& shape, int64_t numel, const char* op);
// The strides that let `t` be seen with `shape` without copying, if any (PyTorch's rule: each
// run of merged dims must be contiguous with itself).
std::optional<Shape> view_strides(const Tensor& t, const Shape& shape);
// A view when the strides allow it (always for contiguous tensors); throws otherwise.
Tensor reshape_view(const Tensor& t, const Shape& shape);

Tensor permute(const Tensor& t, const std::vector<int64_t>& dims);
Tensor transpose(const Tensor& t, int64_t d0, int64_t d1);
// Elements [start, end) of `dim` taking every `step`-th; start/end clamp like Python slices.
Tensor slice(const Tensor& t, int64_t dim, int64_t start, int64_t end, int64_t step = 1);
Tensor narrow(const Tensor& t, int64_t dim, int64_t start, int64_t length);
Tensor select(const Tensor& t, int64_t dim, int64_t index);  // drops `dim`
// Broadcasts size-1 dims (and new leading dims) to `shape` with stride 0.
Tensor expand(const Tensor& t, const Shape& shape);
Tensor squeeze(const Tensor& t, int64_t dim);
Tensor unsqueeze(const Tensor& t, int64_t dim);

// numpy broadcasting of two shapes; throws naming `op` and both shapes when incompatible.
Shape broadcast_shapes(const Shape& a, const Shape& b, const char* op);

}  // namespace vigt::view
