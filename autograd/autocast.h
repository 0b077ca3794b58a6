#pragma once
// BF16 autocast (mixed precision with f32 master weights, as torch.autocast(dtype=bfloat16)).
//
// While an AutocastBf16 guard is alive on this thread, the matrix products of f32 CUDA tensors -
// linear, conv2d and conv_transpose2d - read BF16 copies of their operands (rounded to nearest even)
// and accumulate in f32 into f32 outputs. Everything else stays f32: the parameters (master weights),
// activations between ops, layer_norm / softmax / GELU / losses, gradients and the optimizer state.
// Backward runs the products of the forward's BF16 copies against the incoming gradient rounded to
// BF16, again into f32, so a step under the guard differs from exact f32 only by the operand
// rounding (2^-9 relative per element). CPU tensors and f64 are never affected; the guard does not
// need to be alive during backward (what a node saved decides).
#include "tensor/tensor.h"

namespace vigt::autograd {

bool autocast_bf16();
void set_autocast_bf16(bool enabled);

class AutocastBf16 {
 public:
  explicit AutocastBf16(bool enabled = true) : previous_(autocast_bf16()) { set_autocast_bf16(enabled); }
  ~AutocastBf16() { set_autocast_bf16(previous_); }
  AutocastBf16(const AutocastBf16&) = delete;
  AutocastBf16& operator=(const AutocastBf16&) = delete;

 private:
  bool previous_;
};

// Whether an op's products on `t` (an f32 CUDA operand under the guard) run in BF16.
inline bool autocast_applies(const Tensor& t) {
  return autocast_bf16() && t.defined() && t.device() == Device::cuda && t.dtype() == DType::f32;
}

}  // namespace vigt::autograd

namespace vigt {
using autograd::AutocastBf16;
}
