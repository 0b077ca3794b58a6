// The CUDA attention kernels' own source (kernels/cuda/attention.cu, attention_mma.cu), rewritten by
// tests/cuda/emulate/transform.py and run on the CPU under tests/cuda/emulate/cuda_emulation.h (one
// thread per CUDA thread, barriers, the PTX fragment layouts of ldmatrix and mma, cp.async performed at
// its wait, shared memory poisoned with NaN), against attention_composed in f64: every variant (simt
// f32 / f64 / bf16, mma bf16 and TF32), forward and backward, over masks (one batch fully padded), Lq != Lk,
// d != dv, odd head dims, tiles straddled, [B, L, H, D] views and packed QKV with the gradients written
// into one packed buffer; outputs poisoned with NaN first. Needs no GPU, so the kernels' indexing, tiling,
// online softmax and fragment handling are checked where CI runs; speed, bank conflicts and races are
// not (test_cuda_attention and compute-sanitizer on a GPU).
// Tolerances: the normwise bounds argued in test_cuda_attention.cpp (same inputs, same reference);
// the emulated products sum in f64, the hardware's in f32, which the bounds cover.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdio>
#include <limits>
#include <string>
#include <vector>

#include "attention.h"  // the generated copy of kernels/cuda/attention.h (namespace vigt::emucuda)
#include "autograd/ops/ops.h"
#include "tensor/random.h"
#include "tensor/view.h"

using namespace vigt;
using emucuda::AttentionVariant;

namespace {

enum class Layout { bhld, blhd, packed };
struct Problem {
  std::string name;
  int64_t B, H, Lq, Lk, D, Dv;
  int mask;
  Layout layout;
};

std::vector<double> mask_values(const Problem& p) {
  std::vector<double> m(size_t(p.B * p.Lk), 0.0);
  for (int64_t b = 0; b < p.B; ++b)
    for (int64_t j = 0; j < p.Lk; ++j) {
      const bool pad = b % 2 == 0 ? j % 3 == 1 : j >= p.Lk - p.Lk / 3;
      m[size_t(b * p.Lk + j)] = (p.mask == 2 && b == p.B - 1) || pad ? 1.0 : 0.0;
    }
  return m;
}
struct Inputs {
  Tensor q, k, v, w, mask;
};
Tensor representable(const Tensor& t, DType dtype) { return dtype == DType::f64 ? t : cast(cast(t, dtype), DType::f64); }
Inputs make_inputs(const Problem& p, DType dtype, uint64_t seed) {
  Generator gen(seed);
  Inputs in;
  in.q = representable(uniform({p.B, p.H, p.Lq, p.D}, -1, 1, DType::f64, gen), dtype);
  in.k = representable(uniform({p.B, p.H, p.Lk, p.D}, -1, 1, DType::f64, gen), dtype);
  in.v = representable(uniform({p.B, p.H, p.Lk, p.Dv}, -1, 1, DType::f64, gen), dtype);
  in.w = representable(uniform({p.B, p.H, p.Lq, p.Dv}, -1, 1, DType::f64, gen), dtype);
  if (p.mask) in.mask = from_vector(mask_values(p), {p.B, p.Lk}, DType::u8);
  return in;
}
struct Result {
  Tensor out, dq, dk, dv, lse;
};
Result reference(const Inputs& in) {
  Tensor q = clone(in.q).set_requires_grad(), k = clone(in.k).set_requires_grad(), v = clone(in.v).set_requires_grad();
  Tensor out = attention_composed(q, k, v, in.mask);
  backward(out, in.w);
  return {out.detach(), q.grad(), k.grad(), v.grad(), Tensor()};
}
Tensor device_view(const Tensor& storage, Layout layout, int64_t H, int64_t D, int which) {
  if (layout == Layout::bhld) return storage;
  if (layout == Layout::blhd) return permute(storage, {0, 2, 1, 3});
  const int64_t B = storage.size(0), L = storage.size(1);
  return view::as_strided(storage, {B, H, L, D}, {storage.stride(0), D, storage.stride(1), 1}, storage.offset() + which * H * D);
}
Tensor alloc(const Problem& p, Layout layout, int64_t L, int64_t D, DType dtype) {
  if (layout == Layout::blhd) return empty({p.B, L, p.H, D}, dtype);
  return empty({p.B, p.H, L, D}, dtype);
}
Result run_device(const Problem& p, const Inputs& in, DType dtype, AttentionVariant variant) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  Tensor q, k, v, dq, dk, dv, gs;
  if (p.layout == Layout::packed) {
    Tensor x = empty({p.B, p.Lq, 3 * p.H * p.D}, dtype);
    q = device_view(x, p.layout, p.H, p.D, 0), k = device_view(x, p.layout, p.H, p.D, 1), v = device_view(x, p.layout, p.H, p.D, 2);
    gs = empty(x.shape(), dtype);
    fill(gs, nan);
    dq = device_view(gs, p.layout, p.H, p.D, 0), dk = device_view(gs, p.layout, p.H, p.D, 1), dv = device_view(gs, p.layout, p.H, p.D, 2);
  } else {
    q = device_view(alloc(p, p.layout, p.Lq, p.D, dtype), p.layout, p.H, p.D, 0);
    k = device_view(alloc(p, p.layout, p.Lk, p.D, dtype), p.layout, p.H, p.D, 0);
    v = device_view(alloc(p, p.layout, p.Lk, p.Dv, dtype), p.layout, p.H, p.Dv, 0);
    dq = device_view(alloc(p, p.layout, p.Lq, p.D, dtype), p.layout, p.H, p.D, 0);
    dk = device_view(alloc(p, p.layout, p.Lk, p.D, dtype), p.layout, p.H, p.D, 0);
    dv = device_view(alloc(p, p.layout, p.Lk, p.Dv, dtype), p.layout, p.H, p.Dv, 0);
    for (const Tensor* t : {&dq, &dk, &dv}) fill(*t, nan);
  }
  copy_into(q, cast(in.q, dtype));
  copy_into(k, cast(in.k, dtype));
  copy_into(v, cast(in.v, dtype));
  const Layout ol = p.layout == Layout::packed ? Layout::bhld : p.layout;
  Tensor out = device_view(alloc(p, ol, p.Lq, p.Dv, dtype), ol, p.H, p.Dv, 0);
  fill(out, nan);
  Tensor lse = full({p.B, p.H, p.Lq}, nan, dtype == DType::f64 ? DType::f64 : DType::f32);
  Tensor w = cast(in.w, dtype);
  emucuda::AttentionParams a;
  a.dtype = dtype;
  a.batch = p.B, a.heads = p.H, a.lq = p.Lq, a.lk = p.Lk, a.d = p.D, a.dv = p.Dv;
  a.q = q.raw_data(), a.q_batch_stride = q.stride(0), a.q_head_stride = q.stride(1), a.q_row_stride = q.stride(2);
  a.k = k.raw_data(), a.k_batch_stride = k.stride(0), a.k_head_stride = k.stride(1), a.k_row_stride = k.stride(2);
  a.v = v.raw_data(), a.v_batch_stride = v.stride(0), a.v_head_stride = v.stride(1), a.v_row_stride = v.stride(2);
  if (in.mask.defined()) a.key_padding_mask = in.mask.data<uint8_t>(), a.mask_batch_stride = in.mask.stride(0), a.mask_key_stride = in.mask.stride(1);
  a.scale = 1.0 / std::sqrt(double(p.D));
  a.out = out.raw_data(), a.out_batch_stride = out.stride(0), a.out_head_stride = out.stride(1), a.out_row_stride = out.stride(2);
  a.lse = lse.raw_data();
  emucuda::attention_forward(a, variant);
  emucuda::AttentionGradParams g;
  g.fwd = a;
  g.d_out = w.raw_data(), g.d_out_batch_stride = w.stride(0), g.d_out_head_stride = w.stride(1), g.d_out_row_stride = w.stride(2);
  g.d_q = dq.raw_data(), g.d_q_batch_stride = dq.stride(0), g.d_q_head_stride = dq.stride(1), g.d_q_row_stride = dq.stride(2);
  g.d_k = dk.raw_data(), g.d_k_batch_stride = dk.stride(0), g.d_k_head_stride = dk.stride(1), g.d_k_row_stride = dk.stride(2);
  g.d_v = dv.raw_data(), g.d_v_batch_stride = dv.stride(0), g.d_v_head_stride = dv.stride(1), g.d_v_row_stride = dv.stride(2);
  emucuda::attention_backward(g, variant);
  auto host = [](const Tensor& t) { return cast(contiguous_copy(t), DType::f64); };
  return {host(out), host(dq), host(dk), host(dv), host(lse)};
}
double rel_error(const Tensor& a, const Tensor& b) {
  const std::vector<double> x = to_vector(a), y = to_vector(b);
  double num = 0, den = 0;
  for (size_t i = 0; i < x.size(); ++i) {
    if (!std::isfinite(x[i])) return std::numeric_limits<double>::infinity();
    num += (x[i] - y[i]) * (x[i] - y[i]);
    den += y[i] * y[i];
  }
  return den > 0 ? std::sqrt(num / den) : std::sqrt(num);
}

void check_problem(const Problem& p, DType t, AttentionVariant v) {
  const Inputs in = make_inputs(p, t, 1234 + uint64_t(p.Lq * 7 + p.Lk));
  const Result ref = reference(in);
  const Result got = run_device(p, in, t, v);
  const bool tf32 = t == DType::f32 && v == AttentionVariant::mma;
  const double bf = t == DType::f64 ? 1e-12 : (t == DType::bf16 ? 1e-2 : (tf32 ? 3e-3 : 2e-5));
  const double bg = t == DType::f64 ? 1e-11 : (t == DType::bf16 ? 2e-2 : (tf32 ? 6e-3 : 1e-4));
  CAPTURE(p.name);
  CAPTURE(dtype_name(t));
  CAPTURE(emucuda::attention_variant_name(v));
  CHECK(rel_error(got.out, ref.out) <= bf);
  CHECK(rel_error(got.dq, ref.dq) <= bg);
  CHECK(rel_error(got.dk, ref.dk) <= bg);
  CHECK(rel_error(got.dv, ref.dv) <= bg);
  if (p.mask == 2) {  // the fully padded last batch: exact zeros everywhere, LSE -inf
    for (const Tensor* r : {&got.out, &got.dq, &got.dk, &got.dv}) {
      bool zero = true;
      for (double x : to_vector(select(*r, 0, p.B - 1))) zero = zero && x == 0.0;
      CHECK(zero);
    }
    for (double x : to_vector(select(got.lse, 0, p.B - 1))) CHECK(x == -std::numeric_limits<double>::infinity());
  }
}

std::vector<Problem> problems() {
  return {
      {"self d64, 2 query blocks", 1, 2, 70, 70, 64, 64, 0, Layout::bhld},
      {"cross d64 masked, 3 key blocks", 2, 1, 40, 150, 64, 64, 1, Layout::bhld},
      {"cross d128, last batch fully padded", 2, 1, 33, 80, 128, 128, 2, Layout::bhld},
      {"d48 dv96 [B,L,H,D] views", 1, 2, 33, 65, 48, 96, 1, Layout::blhd},
      {"packed qkv d64 masked", 2, 2, 66, 66, 64, 64, 1, Layout::packed},
      {"packed qkv d128", 1, 2, 40, 40, 128, 128, 0, Layout::packed},
      {"odd dims d5 dv6", 1, 2, 17, 37, 5, 6, 1, Layout::bhld},
      {"cross d128 [B,L,H,D] views", 1, 1, 20, 100, 128, 128, 0, Layout::blhd},
      {"ViT self-attention, 313 tokens (4 x 64 + 57)", 1, 2, 313, 313, 64, 64, 0, Layout::packed},
      {"cross 100 x 700 masked", 1, 1, 100, 700, 64, 64, 1, Layout::blhd},
  };
}

}  // namespace

TEST_CASE("cuda/attention (emulated on the CPU) simt kernels match the composed definition") {
  for (const Problem& p : problems())
    for (DType t : {DType::f32, DType::f64, DType::bf16}) check_problem(p, t, AttentionVariant::simt);
}

TEST_CASE("cuda/attention (emulated on the CPU) mma kernels (bf16, TF32) match the composed definition") {
  int ran = 0;
  for (const Problem& p : problems()) {
    if (!(p.D == p.Dv && (p.D == 64 || p.D == 128))) continue;
    check_problem(p, DType::bf16, AttentionVariant::mma);
    check_problem(p, DType::f32, AttentionVariant::mma);
    ++ran;
  }
  CHECK(ran == 8);
}
