#pragma once
// Scaled dot-product attention composed from differentiable ops (matmul, mul, where, softmax).
// attention() runs the fused flash-style kernel (autograd/ops/attention_fused.h) for f32/f64 CPU
// tensors and f32/f64 CUDA tensors with head dims <= 128, and the composed definition otherwise; attention_composed() is that definition, kept plain
// as the oracle the fused kernels are tested against.
#include <optional>

#include "tensor/tensor.h"

namespace vigt {

// out = softmax(q k^T * scale + mask) v, per batch and head.
//   q [B, H, Lq, D], k [B, H, Lk, D], v [B, H, Lk, Dv]: f32/f64, any strides (packed-QKV views are
//     read in place by the GEMM); Lq and Lk independent (cross-attention).
//   key_padding_mask: undefined, or u8 [B, Lk] (any strides) where nonzero = this key is padding and
//     gets zero weight (torch.nn.MultiheadAttention's key_padding_mask=True).
//   scale: default 1/sqrt(D).
// Returns [B, H, Lq, Dv]; gradients flow to q, k and v.
// Fully masked rows: PyTorch returns NaN for a query whose every key is padding (softmax of all
// -inf). Here such rows get all-zero weights, so their output is 0 and no gradient flows through
// them - a NaN would otherwise poison every gradient of the batch. The mask is made finite for
// those rows before the softmax and the weights zeroed after, so no NaN is ever formed.
Tensor attention(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& key_padding_mask = Tensor(),
                 std::optional<double> scale = std::nullopt);

// The same contract, always composed from matmul, mul, where and softmax (any device, any floating dtype).
Tensor attention_composed(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& key_padding_mask = Tensor(),
                          std::optional<double> scale = std::nullopt);
// ... plus score_bias: undefined, or [B, Lq, Lk] of q's dtype added to every head's scaled scores
// before the mask and the softmax (a learned attention prior; gradients flow to it).
Tensor attention_composed(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& key_padding_mask,
                          std::optional<double> scale, const Tensor& score_bias);

namespace ops_detail {
// The argument checks shared by attention(), attention_composed() and attention_fused(): devices,
// dtypes, [B, H, L, D] shapes, the mask's dtype and shape. Throws std::invalid_argument.
void check_attention_inputs(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& key_padding_mask);
}  // namespace ops_detail

}  // namespace vigt
