#pragma once
// Fused scaled dot-product attention on the CPU: one op, one Node, the flash-style kernels of
// kernels/cpu/flash_attention.h (tiles over keys, online softmax, LSE saved; the backward recomputes
// the probabilities from the LSE). attention() dispatches here for f32/f64 CPU tensors.
#include <optional>

#include "tensor/tensor.h"

namespace vigt {

// out = softmax(q k^T * scale + mask) v: the contract of attention() (autograd/ops/attention.h),
// including zero output and zero gradients for queries whose every key is padding.
//   q [B, H, Lq, D], k [B, H, Lk, D], v [B, H, Lk, Dv]: f32 or f64 CPU tensors, any batch/head/row
//     strides (packed-QKV views are read in place); an input whose last dim is not contiguous is
//     copied once.
//   key_padding_mask: undefined, or u8 [B, Lk] (any strides), nonzero = padding.
//   scale: default 1/sqrt(D).
// Returns a contiguous [B, H, Lq, Dv]. Saves q, k, v, the output and the [B, H, Lq] LSE for backward
// (which is not itself differentiable: no double backward through this op).
Tensor attention_fused(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& key_padding_mask = Tensor(),
                       std::optional<double> scale = std::nullopt);

}  // namespace vigt
