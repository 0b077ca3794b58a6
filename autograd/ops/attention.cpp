// Derivation: docs/derivations/attention.md
#include "autograd/profile.h"
#include "autograd/ops/attention.h"

#include <cmath>
#include <limits>

#include "autograd/ops/attention_fused.h"
#include "autograd/ops/dispatch.h"
#include "autograd/ops/elementwise.h"
#include "autograd/ops/linalg.h"
#include "autograd/ops/softmax.h"
#include "autograd/ops/view_ops.h"

namespace vigt {

namespace ops_detail {

void check_attention_inputs(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& mask) {
  ops_detail::device_of("attention", {&q, &k, &v, &mask});
  ops_detail::floating("attention", q);
  ops_detail::same_dtype("attention", q, k);
  ops_detail::same_dtype("attention", q, v);
  auto shapes = [&] { return "q " + shape_str(q.shape()) + ", k " + shape_str(k.shape()) + ", v " + shape_str(v.shape()); };
  if (q.dim() != 4 || k.dim() != 4 || v.dim() != 4) throw std::invalid_argument("attention: q, k, v must be [B, H, L, D]; got " + shapes());
  if (k.shape()[0] != q.shape()[0] || v.shape()[0] != q.shape()[0] || k.shape()[1] != q.shape()[1] || v.shape()[1] != q.shape()[1])
    throw std::invalid_argument("attention: batch and head dims differ: " + shapes());
  if (k.shape()[3] != q.shape()[3]) throw std::invalid_argument("attention: q and k head dims differ: " + shapes());
  if (v.shape()[2] != k.shape()[2]) throw std::invalid_argument("attention: k and v key lengths differ: " + shapes());
  if (mask.defined()) {
    if (mask.dtype() != DType::u8) throw std::invalid_argument(std::string("attention: key_padding_mask must be u8, got ") + dtype_name(mask.dtype()));
    if (mask.shape() != Shape{q.shape()[0], k.shape()[2]})
      throw std::invalid_argument("attention: key_padding_mask " + shape_str(mask.shape()) + " must be [B, Lk] = [" + std::to_string(q.shape()[0]) + ", " +
                                  std::to_string(k.shape()[2]) + "]");
  }
}

}  // namespace ops_detail

Tensor attention(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& key_padding_mask, std::optional<double> scale) {
  ops_detail::check_attention_inputs(q, k, v, key_padding_mask);
  // The fused kernel covers every CPU float case (any strides, masks, Lq != Lk, D != Dv), and on CUDA
  // head dims up to 128 (kernels/cuda/attention.h).
  const bool f = q.dtype() == DType::f32 || q.dtype() == DType::f64;
  if (f && (q.device() == Device::cpu || (q.device() == Device::cuda && q.size(3) <= 128 && v.size(3) <= 128)))
    return attention_fused(q, k, v, key_padding_mask, scale);
  return attention_composed(q, k, v, key_padding_mask, scale);
}

Tensor attention_composed(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& key_padding_mask, std::optional<double> scale) {
  return attention_composed(q, k, v, key_padding_mask, scale, Tensor());
}

Tensor attention_composed(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& key_padding_mask, std::optional<double> scale,
                          const Tensor& score_bias) {
  profile::ProfileScope scope("attention");
  ops_detail::check_attention_inputs(q, k, v, key_padding_mask);
  const int64_t batch = q.shape()[0], lq = q.shape()[2], lk = k.shape()[2], d = q.shape()[3];
  const double s = scale ? *scale : 1.0 / std::sqrt(double(std::max<int64_t>(d, 1)));
  Tensor scores = mul(matmul(q, transpose(k, -1, -2)), s);  // [B, H, Lq, Lk]; k^T is a view, read with Trans::yes
  if (score_bias.defined()) {
    if (score_bias.shape() != Shape{batch, lq, lk})
      throw std::invalid_argument("attention_composed: score_bias must be [B, Lq, Lk] = " + shape_str({batch, lq, lk}) + ", got " + shape_str(score_bias.shape()));
    scores = add(scores, unsqueeze(score_bias, 1));  // the same prior for every head
  }
  if (!key_padding_mask.defined()) return matmul(softmax(scores, -1), v);

  // Masks are constants: built directly, [B, 1, 1, Lk] and [B, 1, 1, 1], broadcast by where().
  Tensor pad = zeros({batch, 1, 1, lk}, DType::u8);
  Tensor dead = zeros({batch, 1, 1, 1}, DType::u8);
  // Built on the host (a [B, Lk] mask is small) and moved to q's device.
  const Tensor mask_host = key_padding_mask.device() == Device::cpu ? key_padding_mask : to_device(key_padding_mask, Device::cpu);
  const uint8_t* mp = mask_host.data<uint8_t>();
  uint8_t* pp = pad.data<uint8_t>();
  uint8_t* dp = dead.data<uint8_t>();
  bool any_dead = false;
  for (int64_t b = 0; b < batch; ++b) {
    bool all = true;
    for (int64_t j = 0; j < lk; ++j) all = all && mp[b * mask_host.strides()[0] + j * mask_host.strides()[1]] != 0;
    dp[b] = all ? 1 : 0;
    any_dead = any_dead || all;
    // A fully padded row keeps its (finite) scores: the softmax stays NaN-free, the weights are zeroed below.
    for (int64_t j = 0; j < lk; ++j) pp[b * lk + j] = !all && mp[b * mask_host.strides()[0] + j * mask_host.strides()[1]] != 0;
  }
  if (q.device() != Device::cpu) {
    pad = to_device(pad, q.device());
    dead = to_device(dead, q.device());
  }
  const Tensor neg_inf = full({}, -std::numeric_limits<double>::infinity(), q.dtype(), q.device());
  Tensor weights = softmax(where(pad, neg_inf, scores), -1);
  if (any_dead) weights = where(dead, zeros({}, q.dtype(), q.device()), weights);
  return matmul(weights, v);
}

}  // namespace vigt
