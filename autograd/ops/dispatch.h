#pragma once
// Shared checks for the differentiable ops.
#include <initializer_list>
#include <string>

#include "tensor/tensor.h"

namespace vigt::ops_detail {

// All operands on one device (undefined optional operands are skipped); returns that device. Ops
// that have a CUDA kernel call this and dispatch on the result:
//     if (dev == Device::cuda) cuda::f(...); else cpu::f(...);
inline Device device_of(const char* op, std::initializer_list<const Tensor*> ts) {
  Device dev = Device::cpu;
  bool first = true;
  for (const Tensor* t : ts) {
    if (!t->defined()) continue;
    if (first) { dev = t->device(); first = false; }
    else if (t->device() != dev) throw std::invalid_argument(std::string(op) + ": operands on different devices (" + device_name(dev) + " and " + device_name(t->device()) + ")");
  }
  return dev;
}

// For ops that have no CUDA kernel yet: a CUDA operand throws, naming the op, so nothing silently
// hands device memory to a CPU kernel (the CUDA op-parity tests list these ops as failures).
inline Device common_device(const char* op, std::initializer_list<const Tensor*> ts) {
  const Device dev = device_of(op, ts);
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
