#pragma once
// Differentiable matrix products on the CPU GEMM (kernels/cpu/gemm.h). Strided views (transposes,
// slices, packed QKV) are handed to the GEMM as Trans flags and leading dims, without copies,
// whenever one of a matrix's two last dims has stride 1; otherwise that operand is copied once.
#include "tensor/tensor.h"

namespace vigt {

// numpy/torch matmul, f32/f64:
//   [k] x [k] -> [] (dot);  [m,k] x [k] -> [m];  [k] x [k,n] -> [n];  [m,k] x [k,n] -> [m,n];
//   N-D: a [..., m, k] x b [..., k, n] -> [broadcast(...), m, n], batch dims broadcast as numpy; a 1-D
//   operand gets a size-1 dim prepended (a) or appended (b) for the product, removed afterwards.
// Backward: ga = g b^T, gb = a^T g, summed over broadcast batch dims.
Tensor matmul(const Tensor& a, const Tensor& b);

// torch.nn.functional.linear: y = x w^T + b.
//   x [..., in] (any strides), w [out, in] (PyTorch layout; read in place through Trans::yes),
//   b [out] or undefined Tensor() for none. Returns a contiguous [..., out].
// Backward: gx = g w, gw = g^T x (one GEMM over all leading dims), gb = sum of g over rows.
Tensor linear(const Tensor& x, const Tensor& w, const Tensor& b = Tensor());

}  // namespace vigt
