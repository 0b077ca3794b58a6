#pragma once
// Elementwise CPU kernels: out = f(x) and out = f(a, b), and the backward of each f.
//
// Every operand is a view of the output's shape: broadcasting is done by the caller with
// view::expand (stride 0), so a kernel never needs to know about it. Forward formula and
// derivative of each op sit next to each other in elementwise.cpp. f32 and f64.
#include "tensor/tensor.h"

namespace vigt::cpu {

enum class UnaryOp {
  neg, exp, log, sqrt, rsqrt, abs, relu, gelu /* exact, erf */, sigmoid, tanh, softplus, sin, cos, square,
};
enum class BinaryOp { add, sub, mul, div, pow, maximum, minimum };
enum class CompareOp { eq, ne, lt, le, gt, ge };

const char* unary_name(UnaryOp op);
const char* binary_name(BinaryOp op);

// out[i] = f(x[i]); out and x of one shape (out may alias x for in-place use).
void unary(UnaryOp op, const Tensor& x, const Tensor& out);
// grad_x[i] = grad_y[i] * f'(x[i]); `y` = f(x) is passed for ops whose derivative is cheaper from
// it (exp, sigmoid, tanh, sqrt, rsqrt); the others ignore it.
void unary_backward(UnaryOp op, const Tensor& grad_y, const Tensor& x, const Tensor& y, const Tensor& grad_x);

// out[i] = a[i] (op) b[i]; all three of one shape (views).
void binary(BinaryOp op, const Tensor& a, const Tensor& b, const Tensor& out);
// out[i] = a[i] (op) b[i] as 0/1 in out's dtype (u8 for masks).
void compare(CompareOp op, const Tensor& a, const Tensor& b, const Tensor& out);

// out = min(max(x, lo), hi); grad passes where lo <= x <= hi (PyTorch's convention at the edges).
void clamp(const Tensor& x, double lo, double hi, const Tensor& out);
void clamp_backward(const Tensor& grad_y, const Tensor& x, double lo, double hi, const Tensor& grad_x);

// out[i] = cond[i] ? a[i] : b[i]; cond is u8 (or any dtype: nonzero = true).
void where(const Tensor& cond, const Tensor& a, const Tensor& b, const Tensor& out);

// out = alpha * a + beta * b (the workhorse of gradient accumulation and optimizers).
void axpby(double alpha, const Tensor& a, double beta, const Tensor& b, const Tensor& out);

// Column sums, the backward of a row-broadcast add or multiply (bias and LayerScale gradients):
//   out[j] = sum_i a[i, j] * b[i, j]   (b undefined: sum_i a[i, j]),
// a and b: 2-D [rows, cols] views with unit column stride (any row stride); out: [cols], contiguous, of
// a's dtype (f32/f64). Accumulated in double, in row order, one column per thread, so the result does
// not depend on the thread count. Throws on other layouts (callers fall back to reduce()).
void column_sums(const Tensor& a, const Tensor& b, const Tensor& out);
bool column_sums_supported(const Tensor& a, const Tensor& b);

}  // namespace vigt::cpu
