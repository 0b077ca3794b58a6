#pragma once
// Index kernels on the GPU, mirroring kernels/cpu/index.h (same signatures and shape rules).
//
// Determinism without float atomics: the adding kernels (index_add, scatter_add) give each line
// along `dim` to one thread, which walks the index in order - the CPU kernels' decomposition.
// Lines never share a target element, so no two threads write one address, and every target's
// adds arrive in index order: bitwise the same sums on every run and as the CPU's order.
#include "tensor/tensor.h"

namespace vigt::cuda {

// Throws std::out_of_range naming `op`, the first offending index and the bound (the CPU's
// message). The index is read back to the host for this: one synchronising copy of idx.
void check_indices(const Tensor& idx, int64_t bound, const char* op);

void index_select(const Tensor& x, int64_t dim, const Tensor& idx, const Tensor& out);
void index_add(const Tensor& target, int64_t dim, const Tensor& idx, const Tensor& src);
void gather(const Tensor& x, int64_t dim, const Tensor& idx, const Tensor& out);
void scatter_add(const Tensor& target, int64_t dim, const Tensor& idx, const Tensor& src);

}  // namespace vigt::cuda
