// Derivation: docs/derivations/attention.md
#include "autograd/ops/attention_fused.h"

#include <cmath>
#include <stdexcept>

#include "autograd/engine.h"
#include "autograd/ops/attention.h"
#include "autograd/profile.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/flash_attention.h"

namespace vigt {

using autograd::Node;
using autograd::SavedTensor;

namespace {

// The kernels need a unit stride along the last dim only; anything else is read in place.
Tensor last_dim_contiguous(const Tensor& t) {
  if (t.size(-1) <= 1 || t.stride(-1) == 1) return t;
  Tensor c = empty(t.shape(), t.dtype(), t.device());
  copy_into(c, t);
  return c;
}

template <typename T>
cpu::FlashAttentionParams<T> make_params(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& mask, double scale,
                                         const Tensor& out, const Tensor& lse) {
  cpu::FlashAttentionParams<T> p;
  p.batch = q.size(0);
  p.heads = q.size(1);
  p.lq = q.size(2);
  p.lk = k.size(2);
  p.d = q.size(3);
  p.dv = v.size(3);
  p.q = q.data<T>();
  p.q_batch_stride = q.stride(0), p.q_head_stride = q.stride(1), p.q_row_stride = q.stride(2);
  p.k = k.data<T>();
  p.k_batch_stride = k.stride(0), p.k_head_stride = k.stride(1), p.k_row_stride = k.stride(2);
  p.v = v.data<T>();
  p.v_batch_stride = v.stride(0), p.v_head_stride = v.stride(1), p.v_row_stride = v.stride(2);
  if (mask.defined()) {
    p.key_padding_mask = mask.data<uint8_t>();
    p.mask_batch_stride = mask.stride(0), p.mask_key_stride = mask.stride(1);
  }
  p.scale = T(scale);
  p.out = out.data<T>();
  p.out_batch_stride = out.stride(0), p.out_head_stride = out.stride(1), p.out_row_stride = out.stride(2);
  p.lse = lse.data<T>();
  return p;
}

template <typename T>
void run_backward(const cpu::FlashAttentionParams<T>& fwd, const Tensor& gout, const Tensor& dq, const Tensor& dk, const Tensor& dv) {
  cpu::FlashAttentionGradParams<T> g;
  g.fwd = fwd;
  g.d_out = gout.data<T>();
  g.d_out_batch_stride = gout.stride(0), g.d_out_head_stride = gout.stride(1), g.d_out_row_stride = gout.stride(2);
  g.d_q = dq.data<T>();
  g.d_q_batch_stride = dq.stride(0), g.d_q_head_stride = dq.stride(1), g.d_q_row_stride = dq.stride(2);
  g.d_k = dk.data<T>();
  g.d_k_batch_stride = dk.stride(0), g.d_k_head_stride = dk.stride(1), g.d_k_row_stride = dk.stride(2);
  g.d_v = dv.data<T>();
  g.d_v_batch_stride = dv.stride(0), g.d_v_head_stride = dv.stride(1), g.d_v_row_stride = dv.stride(2);
  cpu::flash_attention_backward(g);
}

struct AttentionFusedBackward final : Node {
  SavedTensor q, k, v, mask, out, lse;
  double scale;
  bool q_needs, k_needs, v_needs;
  AttentionFusedBackward(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& mask, const Tensor& out, const Tensor& lse,
                         double scale, bool qn, bool kn, bool vn)
      : q(q), k(k), v(v), mask(mask), out(out), lse(lse), scale(scale), q_needs(qn), k_needs(kn), v_needs(vn) {}
  std::string name() const override { return "attention_fused_backward"; }
  void release_saved() override { q.reset(); k.reset(); v.reset(); mask.reset(); out.reset(); lse.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    if (!g[0].defined()) return {Tensor(), Tensor(), Tensor()};
    const Tensor& qv = q.unpack(name());
    const Tensor& kv = k.unpack(name());
    const Tensor& vv = v.unpack(name());
    const Tensor mv = mask.defined() ? mask.unpack(name()) : Tensor();
    const Tensor gout = last_dim_contiguous(g[0]);
    Tensor dq = empty(qv.shape(), qv.dtype(), qv.device());
    Tensor dk = empty(kv.shape(), kv.dtype(), kv.device());
    Tensor dv = empty(vv.shape(), vv.dtype(), vv.device());
    if (qv.dtype() == DType::f32)
      run_backward(make_params<float>(qv, kv, vv, mv, scale, out.unpack(name()), lse.unpack(name())), gout, dq, dk, dv);
    else
      run_backward(make_params<double>(qv, kv, vv, mv, scale, out.unpack(name()), lse.unpack(name())), gout, dq, dk, dv);
    return {q_needs ? dq : Tensor(), k_needs ? dk : Tensor(), v_needs ? dv : Tensor()};
  }
};

}  // namespace

Tensor attention_fused(const Tensor& q_in, const Tensor& k_in, const Tensor& v_in, const Tensor& key_padding_mask,
                       std::optional<double> scale) {
  ops_detail::check_attention_inputs(q_in, k_in, v_in, key_padding_mask);
  if (q_in.device() != Device::cpu || (q_in.dtype() != DType::f32 && q_in.dtype() != DType::f64))
    throw std::invalid_argument(std::string("attention_fused: needs f32 or f64 CPU tensors, got ") + dtype_name(q_in.dtype()) + " on " +
                                device_name(q_in.device()));
  const int64_t B = q_in.size(0), H = q_in.size(1), Lq = q_in.size(2), D = q_in.size(3), Lk = k_in.size(2), Dv = v_in.size(3);
  // FLOPs of the two products (2 Lq Lk D + 2 Lq Lk Dv per head), for VIGT_PROFILE.
  profile::ProfileScope scope("attention_fused", 2.0 * double(B * H) * double(Lq) * double(Lk) * double(D + Dv));
  const double s = scale ? *scale : 1.0 / std::sqrt(double(std::max<int64_t>(D, 1)));
  const Tensor q = last_dim_contiguous(q_in), k = last_dim_contiguous(k_in), v = last_dim_contiguous(v_in);
  Tensor out = empty({B, H, Lq, Dv}, q.dtype(), q.device());
  Tensor lse = empty({B, H, Lq}, q.dtype(), q.device());
  if (q.dtype() == DType::f32)
    cpu::flash_attention_forward(make_params<float>(q, k, v, key_padding_mask, s, out, lse));
  else
    cpu::flash_attention_forward(make_params<double>(q, k, v, key_padding_mask, s, out, lse));
  if (autograd::needs_grad({q_in, k_in, v_in})) {
    auto node = std::make_shared<AttentionFusedBackward>(q, k, v, key_padding_mask, out, lse, s, q_in.requires_grad(), k_in.requires_grad(),
                                                         v_in.requires_grad());
    autograd::record(node, {q_in, k_in, v_in}, {out});
  }
  return out;
}

}  // namespace vigt
