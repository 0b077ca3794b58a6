#pragma once
// Batched matrix products of strided views on the GPU: the device side of autograd/ops/linalg.cpp's
// bmm_into, one call per product whatever the layout.
#include "tensor/tensor.h"

namespace vigt::cuda {

// c [batch..., m, n] (a contiguous cuda tensor) = a [batch..., m, k] @ b [batch..., k, n] + beta * c
// (beta == 0: c is not read). a and b: cuda tensors over the same batch shape, any strides
// (stride 0 for broadcast batch dims). f32 runs on the GEMM of kernels/cuda/gemm.h in its exact-f32
// mode (f32 FMAs, no TF32: results within ~k eps of f64, as the CPU's) unless cuda::allow_tf32();
// bf16 a and b (f32 accumulation) write a bf16 or an f32 c (the latter is BF16 autocast's product,
// autograd/autocast.h); f64 on a shared-memory tiled kernel here that reads any strides directly.
// bias (optional, f32 and bf16 products): n values of c's dtype (any stride), added to every row in
// the GEMM's epilogue before beta * c: bitwise the same as c = bias broadcast, then beta = 1, without
// that pass over c.
void bmm(const Tensor& a, const Tensor& b, const Tensor& c, double beta, const Tensor& bias = Tensor());

}  // namespace vigt::cuda
