#pragma once
// Reductions over a set of dims on the GPU, mirroring kernels/cpu/reduce.h (f32/f64).
#include <vector>

#include "kernels/cpu/reduce.h"
#include "tensor/tensor.h"

namespace vigt::cuda {

using cpu::ReduceOp;

// out (keepdim layout: x's shape with every reduced dim set to 1, any strides) = op over `dims`
// of x (any strides). Sums accumulate in double, as on the CPU; max/min give NaN when the
// reduced set holds a NaN. Deterministic: each output is reduced by one thread (serially, in
// index order), one block (a fixed split and a fixed tree), or - long sums over outer dims into few
// outputs - fixed chunks summed in a fixed tree and then in chunk order, chosen from the shapes
// alone, so the same inputs give the same bits on every run. No atomics.
void reduce(ReduceOp op, const Tensor& x, const std::vector<int64_t>& dims, const Tensor& out);

// Under BF16 autocast a Linear's backward needs g [M, N] twice: cast to bf16 for the dx / dw products,
// and summed over rows for the bias gradient. One pass does both: g_bf16 = g rounded to nearest even,
// sums[n] = sum over m of g[m, n] - the same bits as reduce(sum, g, {0}), because it is the same
// column-strip split and order (reduce's long-column path). g: contiguous f32 [M, N]; g_bf16:
// contiguous bf16 [M, N]; sums: contiguous f32 [N]. Returns false, writing nothing, for shapes the
// column-strip path would not take (then cast and reduce separately).
bool cast_bf16_with_column_sums(const Tensor& g, const Tensor& g_bf16, const Tensor& sums);

// sum of x^2 over every element of the cuda tensor x, accumulated in double in a fixed order
// (gradient norms). Synchronises: the result comes back to the host.
double sum_of_squares(const Tensor& x);

// sum over i of sum_of_squares(xs[i]), the same bits as adding the per-tensor results on the host
// in order from 0, with one synchronisation instead of one per tensor (the gradient norm of a few
// hundred parameters). Undefined tensors count 0.
double sum_of_squares(const std::vector<Tensor>& xs);

}  // namespace vigt::cuda
