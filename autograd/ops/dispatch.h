#pragma once
// Shared checks for the differentiable ops.
#include <initializer_list>
#include <string>

#include "tensor/tensor.h"

namespace vigt::ops_detail {

// All operands on one device; a CUDA operand throws until that op's CUDA kernel exists (the CUDA
// backend fills these branches in; nothing silently falls back to the CPU).
inline Device common_device(const char* op, std::initializer_list<const Tensor*> ts) {
  Device dev = (*ts.begin())->device();
  for (const Tensor* t : ts) {
    if (!t->defined()) continue;
    if (t->device() != dev) throw std::invalid_argument(std::string(op) + ": operands on different devices");
  }
  if (dev != Device::cpu) throw std::runtime_error(std::string(op) + ": no CUDA kernel in this build yet");
  return dev;
}

inline void same_dtype(const char* op, const Tensor& a, const Tensor& b) {
  if (a.dtype() != b.dtype())
    throw std::invalid_argument(std::string(op) + ": dtypes differ (" + dtype_name(a.dtype()) + " and " + dtype_name(b.dtype()) + "); cast one first");
}

inline void floating(const char* op, const Tensor& t) {
  if (t.dtype() != DType::f32 && t.dtype() != DType::f64)
    throw std::invalid_argument(std::string(op) + ": expected an f32 or f64 tensor, got " + dtype_name(t.dtype()));
}

}  // namespace vigt::ops_detail
