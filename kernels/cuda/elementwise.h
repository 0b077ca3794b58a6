#pragma once
// Elementwise CUDA kernels, mirroring kernels/cpu/elementwise.h function for function (same
// enums, same signatures, same formulas and NaN rules), so an op dispatches with one line:
//     if (x.device() == Device::cuda) cuda::unary(op, x, y); else cpu::unary(op, x, y);
// Operands are cuda tensors of the output's shape, any strides (broadcast by the caller with
// view::expand, stride 0). f32 and f64 (compare and where: every arithmetic dtype).
#include "kernels/cpu/elementwise.h"
#include "tensor/tensor.h"

namespace vigt::cuda {

using cpu::BinaryOp;
using cpu::CompareOp;
using cpu::UnaryOp;

void unary(UnaryOp op, const Tensor& x, const Tensor& out);
void unary_backward(UnaryOp op, const Tensor& grad_y, const Tensor& x, const Tensor& y, const Tensor& grad_x);
void binary(BinaryOp op, const Tensor& a, const Tensor& b, const Tensor& out);
void compare(CompareOp op, const Tensor& a, const Tensor& b, const Tensor& out);
void clamp(const Tensor& x, double lo, double hi, const Tensor& out);
void clamp_backward(const Tensor& grad_y, const Tensor& x, double lo, double hi, const Tensor& grad_x);
// cond: any dtype (nonzero = true), read in place (no u8 conversion pass).
void where(const Tensor& cond, const Tensor& a, const Tensor& b, const Tensor& out);
void axpby(double alpha, const Tensor& a, double beta, const Tensor& b, const Tensor& out);
// t = T(double(t) / divisor) in place (the mean of a loss: the CPU path's exact arithmetic).
void divide_(const Tensor& t, double divisor);

}  // namespace vigt::cuda
