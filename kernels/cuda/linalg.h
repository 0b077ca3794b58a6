#pragma once
// Batched matrix products of strided views on the GPU: the device side of autograd/ops/linalg.cpp's
// bmm_into, one call per product whatever the layout.
#include "tensor/tensor.h"

namespace vigt::cuda {

// c [batch..., m, n] (a contiguous cuda tensor) = a [batch..., m, k] @ b [batch..., k, n] + beta * c
// (beta == 0: c is not read). a and b: cuda tensors over the same batch shape, any strides
// (stride 0 for broadcast batch dims). f32 runs on the GEMM of kernels/cuda/gemm.h in its exact-f32
// mode (f32 FMAs, no TF32: results within ~k eps of f64, as the CPU's); f64 on a shared-memory
// tiled kernel here that reads any strides directly (no copies).
void bmm(const Tensor& a, const Tensor& b, const Tensor& c, double beta);

}  // namespace vigt::cuda
