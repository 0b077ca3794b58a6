#pragma once
// Differentiable views and layout ops. The forward never copies (except reshape of a tensor whose
// strides forbid a view, and contiguous()); the backward maps the gradient back to the source.
#include <vector>

#include "tensor/tensor.h"

namespace vigt {

Tensor reshape(const Tensor& x, const Shape& shape);  // a view when possible, else a copy; one -1 allowed
Tensor flatten(const Tensor& x, int64_t start_dim = 0, int64_t end_dim = -1);
Tensor permute(const Tensor& x, const std::vector<int64_t>& dims);
Tensor transpose(const Tensor& x, int64_t d0, int64_t d1);
Tensor slice(const Tensor& x, int64_t dim, int64_t start, int64_t end, int64_t step = 1);
Tensor narrow(const Tensor& x, int64_t dim, int64_t start, int64_t length);
Tensor select(const Tensor& x, int64_t dim, int64_t index);
Tensor expand(const Tensor& x, const Shape& shape);
Tensor squeeze(const Tensor& x, int64_t dim);
Tensor unsqueeze(const Tensor& x, int64_t dim);
Tensor contiguous(const Tensor& x);  // x itself when already contiguous
Tensor clone(const Tensor& x);       // always a new contiguous tensor
Tensor to_dtype(const Tensor& x, DType dtype);  // differentiable between f32 and f64

}  // namespace vigt
