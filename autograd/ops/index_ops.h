#pragma once
// Differentiable shape and index ops: concat, stack, split, index_select, gather, scatter_add
// (torch semantics; kernels: kernels/cpu/index.h). Index tensors are i64 (any strides) and get no
// gradient; an index outside [0, size) throws std::out_of_range naming the index and the bound.
// Negative dims count from the end.
#include <vector>

#include "tensor/tensor.h"

namespace vigt {

// Joins tensors of equal shape except in `dim`, one dtype; result is a new contiguous tensor.
Tensor concat(const std::vector<Tensor>& tensors, int64_t dim);
// Joins tensors of one shape along a new dim `dim` (in [-(ndim+1), ndim]).
Tensor stack(const std::vector<Tensor>& tensors, int64_t dim);
// Pieces of x along `dim` with the given sizes (summing to x.size(dim)). The pieces are views of x,
// as in torch.split; one node owns all of them, and pieces that get no gradient count as zeros.
std::vector<Tensor> split(const Tensor& x, const std::vector<int64_t>& sizes, int64_t dim);

// x: any shape; idx: [n] (or 0-d) i64 into x.size(dim). out: x's shape with shape[dim] = n.
// Backward: grad_x = zeros, then grad_x[..., idx[j], ...] += g[..., j, ...] in j order (deterministic).
Tensor index_select(const Tensor& x, int64_t dim, const Tensor& idx);
// torch.gather: idx has x's rank, idx.size(d) <= x.size(d) for d != dim; out has idx's shape,
// out[i][j][k] = x[i][idx[i][j][k]][k] (dim 1). Backward: a deterministic scatter_add into zeros.
Tensor gather(const Tensor& x, int64_t dim, const Tensor& idx);
// Out-of-place torch.scatter_add: out = x, then out[i][idx[i][j][k]][k] += src[i][j][k] (dim 1) over
// idx's positions; src has idx's rank and idx.size(d) <= src.size(d). Backward: grad_x = g,
// grad_src = gather(g, dim, idx) (zeros where src lies outside idx's extent).
Tensor scatter_add(const Tensor& x, int64_t dim, const Tensor& idx, const Tensor& src);

}  // namespace vigt
