#pragma once
// Fused multi-tensor AdamW on the GPU: every parameter of a step updated by one kernel launch.
#include <vector>

#include "kernels/cpu/adamw.h"
#include "tensor/tensor.h"

namespace vigt::cuda {

using cpu::AdamWStep;

struct AdamWTensors {
  Tensor param, grad, exp_avg, exp_avg_sq;  // cuda, f32, contiguous, one shape
  double weight_decay = 0.0;                // per tensor (decay / no-decay groups)
};

// The update of kernels/cpu/adamw.h for each entry (s.weight_decay is ignored: each entry carries
// its own), bit for bit the same float32 operation sequence: the kernel uses round-to-nearest
// intrinsics (__fmul_rn, __fadd_rn, __fdiv_rn, __fsqrt_rn), which nvcc never contracts into FMAs,
// so GPU and CPU updates agree exactly.
// One launch: a table of (tensor, chunk) pairs goes to the device and each block updates one
// chunk of one tensor (PyTorch's multi_tensor_apply scheme), instead of one launch per parameter.
void adamw_update_multi(const AdamWStep& s, const std::vector<AdamWTensors>& tensors);

// The single-tensor form of cpu::adamw_update.
void adamw_update(const AdamWStep& s, const Tensor& param, const Tensor& grad, const Tensor& exp_avg, const Tensor& exp_avg_sq);

}  // namespace vigt::cuda
