// Derivation: docs/derivations/attention.md
#include "autograd/ops/attention_fused.h"

#include <cmath>
#include <stdexcept>

#include "autograd/engine.h"
#include "autograd/ops/attention.h"
#include "autograd/ops/dispatch.h"
#include "autograd/profile.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/flash_attention.h"
#include "kernels/cuda/attention.h"
#include "tensor/view.h"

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

// The same views for the CUDA kernels (kernels/cuda/attention.h): untyped pointers, the dtype beside them.
cuda::AttentionParams make_cuda_params(const Tensor& q, const Tensor& k, const Tensor& v, const Tensor& mask, double scale, const Tensor& out,
                                       const Tensor& lse) {
  cuda::AttentionParams p;
  p.dtype = q.dtype();
  p.batch = q.size(0), p.heads = q.size(1), p.lq = q.size(2), p.lk = k.size(2), p.d = q.size(3), p.dv = v.size(3);
  p.q = q.raw_data();
  p.q_batch_stride = q.stride(0), p.q_head_stride = q.stride(1), p.q_row_stride = q.stride(2);
  p.k = k.raw_data();
  p.k_batch_stride = k.stride(0), p.k_head_stride = k.stride(1), p.k_row_stride = k.stride(2);
  p.v = v.raw_data();
  p.v_batch_stride = v.stride(0), p.v_head_stride = v.stride(1), p.v_row_stride = v.stride(2);
  if (mask.defined()) {
    p.key_padding_mask = mask.data<uint8_t>();
    p.mask_batch_stride = mask.stride(0), p.mask_key_stride = mask.stride(1);
  }
  p.scale = scale;
  p.out = out.raw_data();
  p.out_batch_stride = out.stride(0), p.out_head_stride = out.stride(1), p.out_row_stride = out.stride(2);
  p.lse = lse.raw_data();
  return p;
}

void run_cuda_backward(const cuda::AttentionParams& fwd, const Tensor& gout, const Tensor& dq, const Tensor& dk, const Tensor& dv) {
  cuda::AttentionGradParams g;
  g.fwd = fwd;
  g.d_out = gout.raw_data();
  g.d_out_batch_stride = gout.stride(0), g.d_out_head_stride = gout.stride(1), g.d_out_row_stride = gout.stride(2);
  g.d_q = dq.raw_data();
  g.d_q_batch_stride = dq.stride(0), g.d_q_head_stride = dq.stride(1), g.d_q_row_stride = dq.stride(2);
  g.d_k = dk.raw_data();
  g.d_k_batch_stride = dk.stride(0), g.d_k_head_stride = dk.stride(1), g.d_k_row_stride = dk.stride(2);
  g.d_v = dv.raw_data();
  g.d_v_batch_stride = dv.stride(0), g.d_v_head_stride = dv.stride(1), g.d_v_row_stride = dv.stride(2);
  cuda::attention_backward(g);
}

// The LSE's dtype: the accumulation type (f32 for f32 and bf16 inputs).
DType lse_dtype(DType t) { return t == DType::f64 ? DType::f64 : DType::f32; }

// f32/f64 on the CPU, any head dims; f32/f64 on CUDA with head dims <= 128 (the kernels' register tiles;
// bf16 runs through kernels/cuda/attention.h directly until the ops take bf16).
void check_supported(const char* op, const Tensor& q, int64_t d, int64_t dv) {
  const bool f = q.dtype() == DType::f32 || q.dtype() == DType::f64;
  const bool ok = f && (q.device() == Device::cpu || (q.device() == Device::cuda && d <= 128 && dv <= 128));
  if (!ok)
    throw std::invalid_argument(std::string(op) + ": needs f32 or f64 CPU tensors, or f32/f64 CUDA tensors with head dims <= 128; got " +
                                dtype_name(q.dtype()) + " on " + device_name(q.device()) + ", d = " + std::to_string(d) + ", dv = " + std::to_string(dv));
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
    if (ops_detail::device_of(name().c_str(), {&qv, &kv, &vv, &gout}) == Device::cuda)
      run_cuda_backward(make_cuda_params(qv, kv, vv, mv, scale, out.unpack(name()), lse.unpack(name())), gout, dq, dk, dv);
    else if (qv.dtype() == DType::f32)
      run_backward(make_params<float>(qv, kv, vv, mv, scale, out.unpack(name()), lse.unpack(name())), gout, dq, dk, dv);
    else
      run_backward(make_params<double>(qv, kv, vv, mv, scale, out.unpack(name()), lse.unpack(name())), gout, dq, dk, dv);
    return {q_needs ? dq : Tensor(), k_needs ? dk : Tensor(), v_needs ? dv : Tensor()};
  }
};

// [B, H, N, D] view of block `which` (0 = q, 1 = k, 2 = v) of a packed [B, N, 3 H D] tensor (or, with
// which = 0 and blocks = 1, of a [B, N, H D] one): head h at columns which*H*D + h*D, unit stride in D.
Tensor head_view(const Tensor& t, int64_t heads, int64_t which, int64_t blocks) {
  const int64_t B = t.size(0), N = t.size(1), D = t.size(2) / (blocks * heads);
  return view::as_strided(t, {B, heads, N, D}, {t.stride(0), D * t.stride(2), t.stride(1), t.stride(2)},
                          t.offset() + which * heads * D * t.stride(2));
}

struct AttentionQkvBackward final : Node {
  SavedTensor qkv, mask, out, lse;
  int64_t heads;
  double scale;
  AttentionQkvBackward(const Tensor& qkv, const Tensor& mask, const Tensor& out, const Tensor& lse, int64_t heads, double scale)
      : qkv(qkv), mask(mask), out(out), lse(lse), heads(heads), scale(scale) {}
  std::string name() const override { return "attention_qkv_backward"; }
  void release_saved() override { qkv.reset(); mask.reset(); out.reset(); lse.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    if (!g[0].defined()) return {Tensor()};
    const Tensor& x = qkv.unpack(name());
    const Tensor mv = mask.defined() ? mask.unpack(name()) : Tensor();
    const Tensor o = head_view(out.unpack(name()), heads, 0, 1);
    const Tensor gout = head_view(last_dim_contiguous(g[0]), heads, 0, 1);
    Tensor dx = empty(x.shape(), x.dtype(), x.device());
    const Tensor q = head_view(x, heads, 0, 3), k = head_view(x, heads, 1, 3), v = head_view(x, heads, 2, 3);
    const Tensor dq = head_view(dx, heads, 0, 3), dk = head_view(dx, heads, 1, 3), dv = head_view(dx, heads, 2, 3);
    if (ops_detail::device_of(name().c_str(), {&x, &gout}) == Device::cuda)
      run_cuda_backward(make_cuda_params(q, k, v, mv, scale, o, lse.unpack(name())), gout, dq, dk, dv);
    else if (x.dtype() == DType::f32)
      run_backward(make_params<float>(q, k, v, mv, scale, o, lse.unpack(name())), gout, dq, dk, dv);
    else
      run_backward(make_params<double>(q, k, v, mv, scale, o, lse.unpack(name())), gout, dq, dk, dv);
    return {dx};
  }
};

}  // namespace

Tensor attention_qkv(const Tensor& qkv_in, int64_t heads, const Tensor& key_padding_mask, std::optional<double> scale) {
  if (qkv_in.dim() != 3 || heads < 1 || qkv_in.size(2) % (3 * heads) != 0)
    throw std::invalid_argument("attention_qkv: qkv must be [B, N, 3 * heads * D], got " + shape_str(qkv_in.shape()) + " with heads = " +
                                std::to_string(heads));
  check_supported("attention_qkv", qkv_in, qkv_in.size(2) / (3 * heads), qkv_in.size(2) / (3 * heads));
  const Tensor qkv = last_dim_contiguous(qkv_in);
  const int64_t B = qkv.size(0), N = qkv.size(1), E = qkv.size(2) / 3, D = E / heads;
  const Tensor q = head_view(qkv, heads, 0, 3), k = head_view(qkv, heads, 1, 3), v = head_view(qkv, heads, 2, 3);
  ops_detail::check_attention_inputs(q, k, v, key_padding_mask);
  profile::ProfileScope scope("attention_fused", 4.0 * double(B * heads) * double(N) * double(N) * double(D));
  const double s = scale ? *scale : 1.0 / std::sqrt(double(std::max<int64_t>(D, 1)));
  Tensor out = empty({B, N, E}, qkv.dtype(), qkv.device());
  Tensor lse = empty({B, heads, N}, lse_dtype(qkv.dtype()), qkv.device());
  const Tensor o = head_view(out, heads, 0, 1);
  if (ops_detail::device_of("attention_qkv", {&qkv, &key_padding_mask}) == Device::cuda)
    cuda::attention_forward(make_cuda_params(q, k, v, key_padding_mask, s, o, lse));
  else if (qkv.dtype() == DType::f32)
    cpu::flash_attention_forward(make_params<float>(q, k, v, key_padding_mask, s, o, lse));
  else
    cpu::flash_attention_forward(make_params<double>(q, k, v, key_padding_mask, s, o, lse));
  if (autograd::needs_grad({qkv_in}))
    autograd::record(std::make_shared<AttentionQkvBackward>(qkv, key_padding_mask, out, lse, heads, s), {qkv_in}, {out});
  return out;
}

Tensor attention_fused(const Tensor& q_in, const Tensor& k_in, const Tensor& v_in, const Tensor& key_padding_mask,
                       std::optional<double> scale) {
  ops_detail::check_attention_inputs(q_in, k_in, v_in, key_padding_mask);
  check_supported("attention_fused", q_in, q_in.size(3), v_in.size(3));
  const int64_t B = q_in.size(0), H = q_in.size(1), Lq = q_in.size(2), D = q_in.size(3), Lk = k_in.size(2), Dv = v_in.size(3);
  // FLOPs of the two products (2 Lq Lk D + 2 Lq Lk Dv per head), for VIGT_PROFILE.
  profile::ProfileScope scope("attention_fused", 2.0 * double(B * H) * double(Lq) * double(Lk) * double(D + Dv));
  const double s = scale ? *scale : 1.0 / std::sqrt(double(std::max<int64_t>(D, 1)));
  const Tensor q = last_dim_contiguous(q_in), k = last_dim_contiguous(k_in), v = last_dim_contiguous(v_in);
  Tensor out = empty({B, H, Lq, Dv}, q.dtype(), q.device());
  Tensor lse = empty({B, H, Lq}, lse_dtype(q.dtype()), q.device());
  if (ops_detail::device_of("attention_fused", {&q, &k, &v, &key_padding_mask}) == Device::cuda)
    cuda::attention_forward(make_cuda_params(q, k, v, key_padding_mask, s, out, lse));
  else if (q.dtype() == DType::f32)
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
