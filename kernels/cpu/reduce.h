#pragma once
// Reductions over a set of dims (CPU, f32/f64).
#include <vector>

#include "tensor/tensor.h"

namespace vigt::cpu {

enum class ReduceOp { sum, max, min };

// out (keepdim layout: x's shape with every reduced dim set to 1) = op over `dims` of x.
// f32 sums accumulate in double, in a fixed order, so results do not depend on the thread count.
void reduce(ReduceOp op, const Tensor& x, const std::vector<int64_t>& dims, const Tensor& out);

}  // namespace vigt::cpu
