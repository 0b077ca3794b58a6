#pragma once
// Reductions over a set of dims (CPU, f32/f64).
#include <vector>

#include "tensor/tensor.h"

namespace vigt::cpu {

enum class ReduceOp { sum, max, min };

// out (keepdim layout: x's shape with every reduced dim set to 1) = op over `dims` of x.
// f32 sums accumulate in double, in a fixed order, so results do not depend on the thread count.
void reduce(ReduceOp op, const Tensor& x, const std::vector<int64_t>& dims, const Tensor& out);

// sum of x^2 over every element, accumulated in double in a fixed order (gradient norms).
double sum_of_squares(const Tensor& x);

}  // namespace vigt::cpu
