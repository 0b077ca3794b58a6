#pragma once
// Differentiable reductions. `dims` may be negative; an empty `dims` reduces over every dim.
#include <vector>

#include "tensor/tensor.h"

namespace vigt {

Tensor sum(const Tensor& x, const std::vector<int64_t>& dims = {}, bool keepdim = false);
Tensor mean(const Tensor& x, const std::vector<int64_t>& dims = {}, bool keepdim = false);
// Maximum over dims (amax): on ties the gradient is split evenly among the maxima.
Tensor max(const Tensor& x, const std::vector<int64_t>& dims = {}, bool keepdim = false);
Tensor min(const Tensor& x, const std::vector<int64_t>& dims = {}, bool keepdim = false);
// Variance with Bessel's correction by default (correction = 1), as torch.var.
Tensor var(const Tensor& x, const std::vector<int64_t>& dims = {}, int64_t correction = 1, bool keepdim = false);

// Sums `grad` down to `shape`, undoing numpy broadcasting: leading dims are summed away and dims
// where `shape` has 1 are summed with keepdim. Every broadcasting op's backward goes through here.
Tensor sum_to(const Tensor& grad, const Shape& shape);

}  // namespace vigt
