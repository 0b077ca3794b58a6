#pragma once
// Fused scaled dot-product attention: one op, one Node, the flash-style kernels of
// kernels/cpu/flash_attention.h and, for CUDA tensors, kernels/cuda/attention.h (tiles over keys,
// online softmax, LSE saved; the backward recomputes the probabilities from the LSE). attention()
// dispatches here for f32/f64 CPU tensors and f32/f64 CUDA tensors with head dims <= 128.
#include <optional>

#include "tensor/tensor.h"

namespace vigt {

// out = softmax(q k^T * scale + mask) v: the contract of attention() (autograd/ops/attention.h),
// including zero output and zero gradients for queries whose every key is padding.
//   q [B, H, Lq, D], k [B, H, Lk, D], v [B, H, Lk, Dv]: f32 or f64, CPU or CUDA (D, Dv <= 128), any batch/head/row
//     strides (packed-QKV views are read in place); an input whose last dim is not contiguous is
//     copied once.
//   key_padding_mask: undefined, or u8 [B, Lk] (any strides), nonzero = padding.
//   scale: default 1/sqrt(D).
// Returns a contiguous [B, H, Lq, Dv]. Saves q, k, v, the output and the [B, H, Lq] LSE for backward
// (which is not itself differentiable: no double backward through this op).
Tensor attention_fused(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& key_padding_mask = Tensor(),
                       std::optional<double> scale = std::nullopt);

// Self-attention straight from a packed QKV projection, the ViT layout (timm / DINOv2:
// qkv.reshape(B, N, 3, H, D)): the same values as
//   t = permute(reshape(qkv, {B, N, 3, H, D}), {2, 0, 3, 1, 4});
//   reshape(permute(attention_fused(select(t, 0, 0), select(t, 0, 1), select(t, 0, 2), mask, scale), {0, 2, 1, 3}), {B, N, H * D})
// but with no copies and no zero-filled gradients: the kernel reads q, k, v in place, writes the output
// heads side by side in [B, N, H * D] (the layout the output projection reads), and the backward writes
// dq, dk, dv into one [B, N, 3 H D] gradient (three interleaved blocks that together cover it) instead of
// three select_backward scatters into zeroed [3, B, H, N, D] buffers that are then summed and copied.
//   qkv [B, N, 3 * H * D], f32/f64 CPU or CUDA (D <= 128), any batch/row strides (last dim copied once if not contiguous);
//   heads: H, dividing the last dim by 3; key_padding_mask: undefined or u8 [B, N]; scale: default 1/sqrt(D).
Tensor attention_qkv(const Tensor& qkv, int64_t heads, const Tensor& key_padding_mask = Tensor(),
                     std::optional<double> scale = std::nullopt);

}  // namespace vigt
