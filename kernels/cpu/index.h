#pragma once
// Index kernels (CPU): index_select / index_add, gather / scatter_add, and the index validation.
//
// Index tensors are i64 and may have any strides. Every kernel runs over "lines" along `dim`: the
// positions that share all coordinates but `dim`. For the adding kernels (index_add, scatter_add)
// two entries of one line may name the same target, so each line is processed by one thread, in
// index order - no atomics, and bitwise the same sums at any thread count. Lines never share a
// target element, so splitting lines over threads is race-free.
//
// The kernels assume validated indices: call check_indices first (the ops do), which throws with
// the offending index and the bound. `dim` is already wrapped into [0, ndim).
#include "tensor/tensor.h"

namespace vigt::cpu {

// Throws std::out_of_range naming `op` when some idx value is outside [0, bound).
void check_indices(const Tensor& idx, int64_t bound, const char* op);

// out[..., j, ...] = x[..., idx[j], ...]; x any shape, idx [n] i64, out = x's shape with shape[dim] = n.
void index_select(const Tensor& x, int64_t dim, const Tensor& idx, const Tensor& out);
// target[..., idx[j], ...] += src[..., j, ...] (the backward of index_select); target must hold
// its initial values (zeros for a gradient). src: target's shape with shape[dim] = n.
void index_add(const Tensor& target, int64_t dim, const Tensor& idx, const Tensor& src);

// torch.gather: out[i][j][k] = x[i][idx[i][j][k]][k] for dim = 1 (likewise for any dim/rank);
// idx has x's rank with idx.size(d) <= x.size(d) for d != dim; out has idx's shape.
void gather(const Tensor& x, int64_t dim, const Tensor& idx, const Tensor& out);
// torch.scatter_add_: target[i][idx[i][j][k]][k] += src[i][j][k] for every position of idx;
// src has idx's rank with idx.size(d) <= src.size(d) (src elements outside idx's extent are unused),
// idx.size(d) <= target.size(d) for d != dim.
void scatter_add(const Tensor& target, int64_t dim, const Tensor& idx, const Tensor& src);

}  // namespace vigt::cpu
