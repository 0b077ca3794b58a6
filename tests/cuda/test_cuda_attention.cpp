// The CUDA fused attention (kernels/cuda/attention.h) against the composed definition
// (attention_composed, run on the CPU in f64 with autograd) on random data:
//  - every variant (simt in f32, f64, bf16; mma in bf16 and TF32) forward and backward, with masks (including a
//    fully padded batch), Lq != Lk, D != Dv, head dims 8..128, lengths straddling the tiles, and the
//    three layouts the model uses: contiguous [B, H, L, D], [B, L, H, D] views (the projections'
//    layout) and q, k, v as views of one packed [B, N, 3 H D] QKV projection, with the gradients written
//    into one packed buffer;
//  - outputs and gradients poisoned with NaN before each run (every element must be written);
//  - the ops (attention_fused, attention_qkv, attention) on CUDA tensors against the CPU;
//  - bitwise-identical results on a second run (no float atomics); fully masked batches give zeros;
//  - bad input (unsupported head dim, a variant that cannot run) is refused with a message.
// Without a GPU every case says it skipped.
#include <doctest/doctest.h>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "autograd/ops/ops.h"
#include "kernels/cuda/attention.h"
#include "kernels/cuda/runtime.h"
#include "cuda/have_gpu.h"
#include "tensor/random.h"
#include "tensor/view.h"

using namespace vigt;
using vigt::test::have_gpu;
using cuda::AttentionVariant;

namespace {

enum class Layout { bhld, blhd, packed };

struct Problem {
  std::string name;
  int64_t B, H, Lq, Lk, D, Dv;
  int mask;  // 0 none, 1 some keys of every batch, 2 like 1 with the last batch fully padded
  Layout layout;
};

std::vector<Problem> problems() {
  return {
      {"self d64", 2, 3, 130, 130, 64, 64, 0, Layout::bhld},
      {"cross d64 masked", 2, 2, 77, 200, 64, 64, 1, Layout::bhld},
      {"cross d128 fully masked batch", 2, 2, 100, 150, 128, 128, 2, Layout::bhld},
      {"d48 dv96 blhd", 1, 2, 33, 65, 48, 96, 1, Layout::blhd},
      {"cross d128 blhd", 2, 2, 64, 313, 128, 128, 0, Layout::blhd},
      {"packed qkv d64 masked", 2, 4, 129, 129, 64, 64, 1, Layout::packed},
      {"packed qkv d128", 1, 2, 70, 70, 128, 128, 0, Layout::packed},
      {"tiny d8", 1, 1, 5, 7, 8, 8, 1, Layout::bhld},
  };
}

std::vector<double> mask_values(const Problem& p) {
  std::vector<double> m(size_t(p.B * p.Lk), 0.0);
  for (int64_t b = 0; b < p.B; ++b)
    for (int64_t j = 0; j < p.Lk; ++j) {
      const bool pad = b % 2 == 0 ? j % 3 == 1 : j >= p.Lk - p.Lk / 3;
      m[size_t(b * p.Lk + j)] = (p.mask == 2 && b == p.B - 1) || pad ? 1.0 : 0.0;
    }
  return m;
}

// Host inputs in f64, exactly representable in `dtype` (rounded through it), in [B, H, L, D].
struct Inputs {
  Tensor q, k, v, w, mask;  // w: the incoming gradient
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
  Tensor out, dq, dk, dv;  // f64 host, [B, H, L, D]
};

Result reference(const Inputs& in) {
  Tensor q = clone(in.q).set_requires_grad(), k = clone(in.k).set_requires_grad(), v = clone(in.v).set_requires_grad();
  Tensor out = attention_composed(q, k, v, in.mask);
  backward(out, in.w);
  return {out.detach(), q.grad(), k.grad(), v.grad()};
}

// A device tensor [B, H, L, D] of `dtype` laid out as `layout` says, as a view into `storage`.
//   bhld: its own contiguous buffer; blhd: a [B, L, H, D] buffer viewed as [B, H, L, D];
//   packed: block `which` of a [B, L, 3 H D] buffer (which = 0 q, 1 k, 2 v).
Tensor device_view(const Tensor& storage, Layout layout, int64_t H, int64_t D, int which) {
  if (layout == Layout::bhld) return storage;
  if (layout == Layout::blhd) return permute(storage, {0, 2, 1, 3});
  const int64_t B = storage.size(0), L = storage.size(1);
  return view::as_strided(storage, {B, H, L, D}, {storage.stride(0), D, storage.stride(1), 1}, storage.offset() + which * H * D);
}

Tensor alloc(const Problem& p, Layout layout, int64_t L, int64_t D, DType dtype) {
  if (layout == Layout::blhd) return empty({p.B, L, p.H, D}, dtype, Device::cuda);
  return empty({p.B, p.H, L, D}, dtype, Device::cuda);
}

void set_qkv(cuda::AttentionParams& a, const Tensor& q, const Tensor& k, const Tensor& v) {
  a.q = q.raw_data(), a.q_batch_stride = q.stride(0), a.q_head_stride = q.stride(1), a.q_row_stride = q.stride(2);
  a.k = k.raw_data(), a.k_batch_stride = k.stride(0), a.k_head_stride = k.stride(1), a.k_row_stride = k.stride(2);
  a.v = v.raw_data(), a.v_batch_stride = v.stride(0), a.v_head_stride = v.stride(1), a.v_row_stride = v.stride(2);
}

// Runs the kernels on device copies of `in`, every output poisoned with NaN first; returns f64 host
// results in [B, H, L, D].
Result run_device(const Problem& p, const Inputs& in, DType dtype, AttentionVariant variant) {
  const bool packed = p.layout == Layout::packed;
  Tensor qs, ks, vs, gs;  // storages
  Tensor q, k, v, dq, dk, dv;
  if (packed) {
    Tensor x = empty({p.B, p.Lq, 3 * p.H * p.D}, dtype, Device::cuda);
    q = device_view(x, p.layout, p.H, p.D, 0), k = device_view(x, p.layout, p.H, p.D, 1), v = device_view(x, p.layout, p.H, p.D, 2);
    qs = x;
    gs = empty(x.shape(), dtype, Device::cuda);
    fill(gs, std::numeric_limits<double>::quiet_NaN());
    dq = device_view(gs, p.layout, p.H, p.D, 0), dk = device_view(gs, p.layout, p.H, p.D, 1), dv = device_view(gs, p.layout, p.H, p.D, 2);
  } else {
    q = device_view(alloc(p, p.layout, p.Lq, p.D, dtype), p.layout, p.H, p.D, 0);
    k = device_view(alloc(p, p.layout, p.Lk, p.D, dtype), p.layout, p.H, p.D, 0);
    v = device_view(alloc(p, p.layout, p.Lk, p.Dv, dtype), p.layout, p.H, p.Dv, 0);
    dq = device_view(alloc(p, p.layout, p.Lq, p.D, dtype), p.layout, p.H, p.D, 0);
    dk = device_view(alloc(p, p.layout, p.Lk, p.D, dtype), p.layout, p.H, p.D, 0);
    dv = device_view(alloc(p, p.layout, p.Lk, p.Dv, dtype), p.layout, p.H, p.Dv, 0);
    for (const Tensor* t : {&dq, &dk, &dv}) fill(*t, std::numeric_limits<double>::quiet_NaN());
  }
  // Host f64 -> device dtype, then into the strided device view.
  copy_into(q, to_device(cast(in.q, dtype), Device::cuda));
  copy_into(k, to_device(cast(in.k, dtype), Device::cuda));
  copy_into(v, to_device(cast(in.v, dtype), Device::cuda));
  const Tensor mask = in.mask.defined() ? to_device(in.mask, Device::cuda) : Tensor();
  Tensor out = alloc(p, p.layout == Layout::packed ? Layout::bhld : p.layout, p.Lq, p.Dv, dtype);
  out = device_view(out, p.layout == Layout::packed ? Layout::bhld : p.layout, p.H, p.Dv, 0);
  fill(out, std::numeric_limits<double>::quiet_NaN());
  Tensor lse = full({p.B, p.H, p.Lq}, std::numeric_limits<double>::quiet_NaN(), dtype == DType::f64 ? DType::f64 : DType::f32, Device::cuda);
  Tensor w = to_device(cast(in.w, dtype), Device::cuda);

  cuda::AttentionParams a;
  a.dtype = dtype;
  a.batch = p.B, a.heads = p.H, a.lq = p.Lq, a.lk = p.Lk, a.d = p.D, a.dv = p.Dv;
  set_qkv(a, q, k, v);
  if (mask.defined()) a.key_padding_mask = mask.data<uint8_t>(), a.mask_batch_stride = mask.stride(0), a.mask_key_stride = mask.stride(1);
  a.scale = 1.0 / std::sqrt(double(p.D));
  a.out = out.raw_data(), a.out_batch_stride = out.stride(0), a.out_head_stride = out.stride(1), a.out_row_stride = out.stride(2);
  a.lse = lse.raw_data();
  cuda::attention_forward(a, variant);

  cuda::AttentionGradParams g;
  g.fwd = a;
  g.d_out = w.raw_data(), g.d_out_batch_stride = w.stride(0), g.d_out_head_stride = w.stride(1), g.d_out_row_stride = w.stride(2);
  g.d_q = dq.raw_data(), g.d_q_batch_stride = dq.stride(0), g.d_q_head_stride = dq.stride(1), g.d_q_row_stride = dq.stride(2);
  g.d_k = dk.raw_data(), g.d_k_batch_stride = dk.stride(0), g.d_k_head_stride = dk.stride(1), g.d_k_row_stride = dk.stride(2);
  g.d_v = dv.raw_data(), g.d_v_batch_stride = dv.stride(0), g.d_v_head_stride = dv.stride(1), g.d_v_row_stride = dv.stride(2);
  cuda::attention_backward(g, variant);
  cuda::synchronize();
  auto host = [](const Tensor& t) { return cast(to_device(contiguous_copy(t), Device::cpu), DType::f64); };
  return {host(out), host(dq), host(dk), host(dv)};
}

// ||a - b|| / ||b|| over all elements; +inf if any element of `a` is not finite (a NaN never passes).
double rel_error(const Tensor& a, const Tensor& b) {
  const std::vector<double> x = to_vector(a), y = to_vector(b);
  REQUIRE(x.size() == y.size());
  double num = 0, den = 0;
  for (size_t i = 0; i < x.size(); ++i) {
    if (!std::isfinite(x[i])) return std::numeric_limits<double>::infinity();
    num += (x[i] - y[i]) * (x[i] - y[i]);
    den += y[i] * y[i];
  }
  return den > 0 ? std::sqrt(num / den) : std::sqrt(num);
}

// Normwise bounds on ||got - ref|| / ||ref|| (ref: f64 composed on the same, representable inputs).
//  f32 (exact FMA): each score is a chain of D <= 128 FMAs of |terms| <= 1, each output a chain of Lk
//    <= 313 weighted terms, each gradient chains two such products (dS = P (dP - D) K: the softmax
//    backward subtracts rows of similar size, so its relative error is a few times the products'); the
//    worst-case bound n u = 313 * 6e-8 = 2e-5 holds elementwise relative to sum |terms|, and the
//    normwise error of random-sign sums is far under it: 2e-5 forward, 1e-4 gradients.
//  f64: the same argument with u = 1.1e-16: 1e-12 and 1e-11.
//  bf16: the inputs are exact bf16 values; the output and gradients are rounded to bf16 (relative
//    2^-9 = 2e-3 each), and the mma kernels also round P and dS to bf16 before their second products
//    (another 2^-9 per term, averaging out over the sums): 1e-2 forward, 2e-2 gradients (the range the
//    device notes give for bf16 operands).
//  TF32 (f32 through the mma variant): every operand rounded to 10 mantissa bits (2^-11 = 4.9e-4
//    relative), P and dS too; the outputs stay f32: the bf16 argument with a quarter of the unit
//    roundoff and no final rounding: 3e-3 forward, 6e-3 gradients.
struct Bounds {
  double fwd, grad;
};
Bounds bounds(DType t, AttentionVariant v) {
  if (t == DType::f64) return {1e-12, 1e-11};
  if (t == DType::bf16) return {1e-2, 2e-2};
  if (v == AttentionVariant::mma) return {3e-3, 6e-3};
  return {2e-5, 1e-4};
}

// What kernels/cuda/attention.h promises the mma variant runs.
bool mma_expected(const Problem& p, DType t) {
  return (t == DType::bf16 || t == DType::f32) && p.D == p.Dv && (p.D == 64 || p.D == 128);
}

void check_against_reference(const Problem& p, DType dtype, AttentionVariant variant) {
  const Inputs in = make_inputs(p, dtype, 1234 + uint64_t(p.Lq * 7 + p.Lk));
  const Result ref = reference(in);
  const Result got = run_device(p, in, dtype, variant);
  const Bounds bd = bounds(dtype, variant);
  const std::string tag = p.name + " [" + dtype_name(dtype) + ", " + cuda::attention_variant_name(variant) + "]";
  CAPTURE(tag);
  CHECK(rel_error(got.out, ref.out) <= bd.fwd);
  CHECK(rel_error(got.dq, ref.dq) <= bd.grad);
  CHECK(rel_error(got.dk, ref.dk) <= bd.grad);
  CHECK(rel_error(got.dv, ref.dv) <= bd.grad);
  if (p.mask == 2) {  // the fully padded batch: exact zeros in the output and every gradient
    for (const Tensor* t : {&got.out, &got.dq, &got.dk, &got.dv}) {
      const std::vector<double> last = to_vector(select(*t, 0, p.B - 1));
      bool all_zero = true;
      for (double x : last) all_zero = all_zero && x == 0.0;
      CHECK(all_zero);
    }
  }
}

}  // namespace

TEST_CASE("cuda/attention simt kernels match the composed definition (f32, f64, bf16)") {
  if (!have_gpu()) return;
  for (const Problem& p : problems())
    for (DType t : {DType::f32, DType::f64, DType::bf16}) check_against_reference(p, t, AttentionVariant::simt);
}

TEST_CASE("cuda/attention mma kernels (bf16 and TF32 tensor cores) match the composed definition") {
  if (!have_gpu()) return;
  int ran = 0;
  for (const Problem& p : problems())
    for (DType t : {DType::bf16, DType::f32}) {
      cuda::AttentionParams a;
      a.dtype = t, a.d = p.D, a.dv = p.Dv;
      CAPTURE(p.name);
      CAPTURE(dtype_name(t));
      CHECK(cuda::attention_supports(a, AttentionVariant::mma) == mma_expected(p, t));
      if (!mma_expected(p, t)) continue;
      check_against_reference(p, t, AttentionVariant::mma);
      if (t == DType::bf16) check_against_reference(p, t, AttentionVariant::automatic);  // automatic = mma for bf16
      ++ran;
    }
  CHECK(ran >= 10);
}

TEST_CASE("cuda/attention is bitwise reproducible (no float atomics)") {
  if (!have_gpu()) return;
  const Problem p{"repro", 2, 2, 150, 300, 64, 64, 1, Layout::blhd};
  for (DType t : {DType::f32, DType::bf16}) {
    const Inputs in = make_inputs(p, t, 77);
    for (AttentionVariant v : {AttentionVariant::simt, AttentionVariant::mma}) {
      const Result r1 = run_device(p, in, t, v), r2 = run_device(p, in, t, v);
      CAPTURE(cuda::attention_variant_name(v));
      CHECK(to_vector(r1.out) == to_vector(r2.out));
      CHECK(to_vector(r1.dq) == to_vector(r2.dq));
      CHECK(to_vector(r1.dk) == to_vector(r2.dk));
      CHECK(to_vector(r1.dv) == to_vector(r2.dv));
    }
  }
}

TEST_CASE("cuda/attention ops (attention_fused, attention_qkv, attention) on CUDA tensors agree with the CPU") {
  if (!have_gpu()) return;
  Generator gen(5);
  for (DType t : {DType::f32, DType::f64}) {
    const double tol = t == DType::f64 ? 1e-12 : 1e-4;  // the bounds above (CPU and GPU both within them)
    CAPTURE(dtype_name(t));
    // Cross-attention with a mask, Lq != Lk, D != Dv: value and all three gradients.
    Tensor q = uniform({2, 3, 40, 32}, -1, 1, t, gen), k = uniform({2, 3, 90, 32}, -1, 1, t, gen), v = uniform({2, 3, 90, 16}, -1, 1, t, gen);
    std::vector<double> m(180, 0.0);
    for (int j = 0; j < 180; j += 5) m[size_t(j)] = 1.0;
    const Tensor mask = from_vector(m, {2, 90}, DType::u8);
    const Tensor w = uniform({2, 3, 40, 16}, -1, 1, t, gen);
    std::vector<Tensor> hin = {clone(q).set_requires_grad(), clone(k).set_requires_grad(), clone(v).set_requires_grad()};
    std::vector<Tensor> din = {to_device(q, Device::cuda).set_requires_grad(), to_device(k, Device::cuda).set_requires_grad(),
                               to_device(v, Device::cuda).set_requires_grad()};
    Tensor oh = attention_fused(hin[0], hin[1], hin[2], mask);
    Tensor od = attention_fused(din[0], din[1], din[2], to_device(mask, Device::cuda));
    REQUIRE(od.device() == Device::cuda);
    CHECK(rel_error(cast(to_device(od, Device::cpu), DType::f64), cast(oh, DType::f64)) <= tol);
    backward(oh, w);
    backward(od, to_device(w, Device::cuda));
    for (int i = 0; i < 3; ++i) CHECK(rel_error(cast(to_device(din[size_t(i)].grad(), Device::cpu), DType::f64), cast(hin[size_t(i)].grad(), DType::f64)) <= tol);
    // attention() routes CUDA tensors to the fused kernel.
    Tensor oa = attention(din[0], din[1], din[2]);
    REQUIRE(oa.grad_fn() != nullptr);
    CHECK(oa.grad_fn()->name() == "attention_fused_backward");
    // attention_qkv on a packed projection: value and the packed gradient.
    Tensor x = uniform({2, 50, 3 * 4 * 16}, -1, 1, t, gen);
    Tensor xh = clone(x).set_requires_grad(), xd = to_device(x, Device::cuda).set_requires_grad();
    Tensor yh = attention_qkv(xh, 4), yd = attention_qkv(xd, 4);
    CHECK(rel_error(cast(to_device(yd, Device::cpu), DType::f64), cast(yh, DType::f64)) <= tol);
    const Tensor wy = uniform(yh.shape(), -1, 1, t, gen);
    backward(yh, wy);
    backward(yd, to_device(wy, Device::cuda));
    CHECK(rel_error(cast(to_device(xd.grad(), Device::cpu), DType::f64), cast(xh.grad(), DType::f64)) <= tol);
  }
}

TEST_CASE("cuda/attention refuses what it cannot run, with a message") {
  if (!have_gpu()) return;
  const Problem p{"bad", 1, 1, 4, 4, 32, 32, 0, Layout::bhld};
  const Inputs in = make_inputs(p, DType::f32, 3);
  CHECK_THROWS_AS(run_device(p, in, DType::f32, AttentionVariant::mma), std::invalid_argument);  // no mma kernel for d = 32
  const Inputs in64 = make_inputs(p, DType::f64, 3);
  CHECK_THROWS_AS(run_device(p, in64, DType::f64, AttentionVariant::mma), std::invalid_argument);  // nor for f64
  Tensor q = zeros({1, 1, 4, 160}, DType::f32, Device::cuda);
  CHECK_THROWS_AS(attention_fused(q, q, q), std::invalid_argument);  // head dim > 128
  // attention() falls back to the composed definition there instead.
  CHECK(attention(q, q, q).device() == Device::cuda);
}
