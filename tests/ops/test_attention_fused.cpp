// The fused (flash-style) attention against the composed definition and a naive f64 loop:
//  - the op harness (f32 forward vs a naive f64 reference, f64 gradcheck, strided inputs);
//  - flash-attention's error rule in f32, forward and backward: |fused - ref| <= 2x (forward) / 3x
//    (gradients) |composed - ref|, both against the composed definition run in f64, over masks,
//    Lq != Lk, packed QKV views, D 32/64/128 and lengths straddling the 48-query / 96-key tiles;
//  - f64 fused == f64 composed to rounding; the portable f32 path (VIGT_ISA=scalar) under the same rule;
//  - fully masked batches (zeros, no NaN), padded keys ignored, bitwise equality at 1 and 2 threads.
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>

#include "autograd/ops/ops.h"
#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/flash_attention.h"
#include "op_harness.h"
#include "reference.h"
#include "tensor/random.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

InputSpec spec(Shape s, double range = 1.0) { return InputSpec{std::move(s), -range, range, true, Tensor(), 0.0}; }

// Naive f64: per (b, h, i), softmax over the non-padded keys; no valid key gives zeros.
ref::Array ref_attention(const ref::Array& q, const ref::Array& k, const ref::Array& v, const ref::Array* mask, double scale) {
  const int64_t B = q.shape[0], H = q.shape[1], Lq = q.shape[2], D = q.shape[3], Lk = k.shape[2], Dv = v.shape[3];
  ref::Array out({B, H, Lq, Dv});
  for (int64_t b = 0; b < B; ++b)
    for (int64_t h = 0; h < H; ++h)
      for (int64_t i = 0; i < Lq; ++i) {
        std::vector<double> sc(size_t(Lk), -INFINITY);
        double m = -INFINITY;
        for (int64_t j = 0; j < Lk; ++j) {
          if (mask && mask->at({b, j}) != 0) continue;
          double s = 0;
          for (int64_t c = 0; c < D; ++c) s += q.at({b, h, i, c}) * k.at({b, h, j, c});
          sc[size_t(j)] = s * scale;
          m = std::max(m, sc[size_t(j)]);
        }
        if (m == -INFINITY) continue;
        double z = 0;
        for (int64_t j = 0; j < Lk; ++j) z += sc[size_t(j)] == -INFINITY ? 0 : std::exp(sc[size_t(j)] - m);
        for (int64_t c = 0; c < Dv; ++c) {
          double o = 0;
          for (int64_t j = 0; j < Lk; ++j)
            if (sc[size_t(j)] != -INFINITY) o += std::exp(sc[size_t(j)] - m) / z * v.at({b, h, j, c});
          out.at({b, h, i, c}) = o;
        }
      }
  return out;
}

std::vector<double> mask_values(int64_t B, int64_t Lk, int pattern) {
  // pattern 0: none; 1: every third key of batch 0 and the tail of batch 1 padded; 2: as 1 with the
  // last batch fully padded.
  std::vector<double> m(size_t(B * Lk), 0.0);
  if (pattern == 0) return m;
  for (int64_t b = 0; b < B; ++b)
    for (int64_t j = 0; j < Lk; ++j) {
      const bool pad = b % 2 == 0 ? j % 3 == 1 : j >= Lk - Lk / 3;
      m[size_t(b * Lk + j)] = (pad || (pattern == 2 && b == B - 1)) ? 1.0 : 0.0;
    }
  return m;
}

// f32 tolerance for the harness (naive f64 reference): scores sum D <= 8 products of |x| <= 1
// (absolute error <= 8 * 6e-8 * 8 * scale ~ 1e-6), which the softmax turns into the same relative
// weight error plus a few ulp of exp (the polynomial is < 2 ulp); outputs sum Lk <= 100 weighted
// |v| <= 1 terms in f32 (<= 100 * 6e-8 relative worst case, ~1e-6 typical). atol 1e-5 covers the
// worst case with margin; rtol 1e-5 for the larger outputs.
constexpr double kRtol = 1e-5, kAtol = 1e-5;

OpCase fused_case(const std::string& name, int64_t B, int64_t H, int64_t Lq, int64_t Lk, int64_t D, int64_t Dv, int mask_pattern,
                  double range = 1.0) {
  OpCase c;
  c.name = "attention_fused " + name + " B" + std::to_string(B) + " H" + std::to_string(H) + " Lq" + std::to_string(Lq) + " Lk" +
           std::to_string(Lk) + " D" + std::to_string(D) + " Dv" + std::to_string(Dv);
  c.inputs = {spec({B, H, Lq, D}, range), spec({B, H, Lk, D}, range), spec({B, H, Lk, Dv})};
  const bool masked = mask_pattern != 0;
  if (masked) c.inputs.push_back(InputSpec{{B, Lk}, 0, 0, false, from_vector(mask_values(B, Lk, mask_pattern), {B, Lk}, DType::u8), 0.0});
  c.op = [masked](const std::vector<Tensor>& in) { return attention_fused(in[0], in[1], in[2], masked ? in[3] : Tensor()); };
  c.reference = [masked, D](const std::vector<Tensor>& in) {
    ref::Array m = masked ? ref::Array::of(in[3]) : ref::Array();
    return ref_attention(ref::Array::of(in[0]), ref::Array::of(in[1]), ref::Array::of(in[2]), masked ? &m : nullptr, 1.0 / std::sqrt(double(D)))
        .tensor();
  };
  c.rtol = kRtol;
  c.atol = kAtol;
  return c;
}

std::vector<OpCase> fused_cases() {
  return {
      fused_case("plain", 1, 1, 3, 3, 4, 4, 0),
      fused_case("cross, D != Dv", 2, 2, 3, 5, 4, 3, 0),
      fused_case("masked", 2, 2, 5, 7, 4, 3, 1),
      fused_case("fully masked last batch", 2, 1, 4, 6, 3, 2, 2),
      // Straddles both tiles (48 queries, 96 keys): partial blocks, several key blocks, and scores of
      // range +-4 so the running max moves between blocks (the rescale path).
      fused_case("straddling tiles", 1, 2, 49, 97, 5, 6, 1, 2.0),
  };
}

// ---------------------------------------------------------------------------------------------
// The error rule (flash-attention tests/test_flash_attn.py): fused and composed, both in f32,
// against the composed definition in f64 on the same (f32-representable) inputs.

struct Problem {
  std::string name;
  int64_t B, H, Lq, Lk, D, Dv;
  int mask_pattern;
  bool packed;          // q, k, v as views of one [B, L, 3*H*D] projection (self-attention only)
  double range = 1.0;   // q and k uniform in [-range, range]
};

struct Result {
  Tensor out, dq, dk, dv;  // as f64
};

struct Inputs {
  Tensor q, k, v, mask, w;  // f64 master values (f32-representable); w is the upstream gradient
};

Inputs make_problem(const Problem& p, uint64_t seed) {
  manual_seed(seed);
  Inputs in;
  auto f32_values = [](const Tensor& t) { return cast(cast(t, DType::f32), DType::f64); };
  if (p.packed) {
    in.q = f32_values(uniform({p.B, p.Lq, 3 * p.H * p.D}, -p.range, p.range, DType::f64));  // the packed projection
  } else {
    in.q = f32_values(uniform({p.B, p.H, p.Lq, p.D}, -p.range, p.range, DType::f64));
    in.k = f32_values(uniform({p.B, p.H, p.Lk, p.D}, -p.range, p.range, DType::f64));
    in.v = f32_values(uniform({p.B, p.H, p.Lk, p.Dv}, -1, 1, DType::f64));
  }
  if (p.mask_pattern) in.mask = from_vector(mask_values(p.B, p.Lk, p.mask_pattern), {p.B, p.Lk}, DType::u8);
  in.w = f32_values(uniform({p.B, p.H, p.Lq, p.Dv}, -1, 1, DType::f64));
  return in;
}

using AttnFn = Tensor (*)(const Tensor&, const Tensor&, const Tensor&, const Tensor&, std::optional<double>);

// Runs fn in `dtype` and returns the output and the gradients (of sum(out * w)) as f64.
Result run(const Problem& p, const Inputs& in, DType dtype, AttnFn fn) {
  Result r;
  if (p.packed) {
    Tensor x = cast(in.q, dtype).set_requires_grad();
    Tensor x5 = reshape(x, {p.B, p.Lq, 3, p.H, p.D});
    auto part = [&](int64_t i) { return permute(select(x5, 2, i), {0, 2, 1, 3}); };  // [B, H, L, D] views, row stride 3HD
    r.out = fn(part(0), part(1), part(2), in.mask, std::nullopt);
    backward(r.out, cast(in.w, dtype));
    // The packed gradient split back into dq, dk, dv.
    Tensor g5 = reshape(x.grad(), {p.B, p.Lq, 3, p.H, p.D});
    r.dq = cast(permute(select(g5, 2, 0), {0, 2, 1, 3}), DType::f64);
    r.dk = cast(permute(select(g5, 2, 1), {0, 2, 1, 3}), DType::f64);
    r.dv = cast(permute(select(g5, 2, 2), {0, 2, 1, 3}), DType::f64);
  } else {
    Tensor q = cast(in.q, dtype).set_requires_grad(), k = cast(in.k, dtype).set_requires_grad(), v = cast(in.v, dtype).set_requires_grad();
    r.out = fn(q, k, v, in.mask, std::nullopt);
    backward(r.out, cast(in.w, dtype));
    r.dq = cast(q.grad(), DType::f64);
    r.dk = cast(k.grad(), DType::f64);
    r.dv = cast(v.grad(), DType::f64);
  }
  r.out = cast(r.out.detach(), DType::f64);
  return r;
}

double max_abs_diff(const Tensor& a, const Tensor& b) {
  const auto x = to_vector(a), y = to_vector(b);
  REQUIRE(x.size() == y.size());
  double m = 0;
  for (size_t i = 0; i < x.size(); ++i) {
    REQUIRE(std::isfinite(x[i]));
    m = std::max(m, std::abs(x[i] - y[i]));
  }
  return m;
}

void check_rule(const Problem& p) {
  CAPTURE(p.name);
  const Inputs in = make_problem(p, 1234);
  const Result ref = run(p, in, DType::f64, attention_composed);
  const Result composed = run(p, in, DType::f32, attention_composed);
  const Result fused = run(p, in, DType::f32, attention_fused);
  // A floor of a few f32 ulps of the values' scale: where the composed error is exactly 0 (an output
  // that is 0 in both, e.g. fully masked rows) the rule would otherwise demand bit equality with f64.
  const double floor = 1e-7;
  const char* what[] = {"out", "dq", "dk", "dv"};
  const Tensor Result::*field[] = {&Result::out, &Result::dq, &Result::dk, &Result::dv};
  for (int t = 0; t < 4; ++t) {
    const double e_fused = max_abs_diff(fused.*field[t], ref.*field[t]);
    const double e_composed = max_abs_diff(composed.*field[t], ref.*field[t]);
    const double factor = t == 0 ? 2.0 : 3.0;
    CAPTURE(what[t]);
    CAPTURE(e_fused);
    CAPTURE(e_composed);
    if (std::getenv("VIGT_TEST_VERBOSE")) MESSAGE(p.name << " " << std::string(what[t]) << ": fused " << e_fused << ", composed " << e_composed);
    CHECK(e_fused <= factor * e_composed + floor);
  }
  // f64 fused against f64 composed: the same math, so agreement to a few 1e-16 relative times the
  // accumulation lengths; 1e-12 absolute on values of order 1 leaves ample room.
  const Result fused64 = run(p, in, DType::f64, attention_fused);
  for (int t = 0; t < 4; ++t) {
    CAPTURE(what[t]);
    CHECK(max_abs_diff(fused64.*field[t], ref.*field[t]) <= 1e-12);
  }
}

std::vector<Problem> rule_problems() {
  return {
      {"self 216 tokens D64 (the ViT's shape)", 2, 3, 216, 216, 64, 64, 0, false},
      {"cross Lq 100, Lk 301, D 32, masked", 2, 2, 100, 301, 32, 32, 1, false},
      {"D 128, odd lengths 47 x 97, masked, one batch dead", 2, 2, 47, 97, 128, 128, 2, false},
      {"D 64 != Dv 40, lengths 49 x 95, wide scores", 1, 3, 49, 95, 64, 40, 1, false, 3.0},
      {"packed qkv views, 97 tokens, D 32", 2, 2, 97, 97, 32, 32, 0, true},
      {"packed qkv views, masked, D 64", 2, 2, 50, 50, 64, 64, 1, true},
      {"one query, one key", 1, 1, 1, 1, 64, 64, 0, false},
  };
}

}  // namespace

VIGT_OP_TEST("attention_fused", fused_cases)

TEST_CASE("op/attention_fused error <= 2x (forward) / 3x (backward) the composed f32 error") {
  for (const Problem& p : rule_problems()) check_rule(p);
}

TEST_CASE("op/attention_fused portable f32 path (no AVX-512) under the same rule") {
  cpu::IsaGuard guard(cpu::Isa::scalar);
  for (const Problem& p : rule_problems())
    if (p.Lq <= 100) check_rule(p);
}

TEST_CASE("op/attention dispatches to the fused kernel on the CPU") {
  Tensor q = uniform({1, 2, 5, 8}, -1, 1).set_requires_grad();
  Tensor out = attention(q, uniform({1, 2, 7, 8}, -1, 1), uniform({1, 2, 7, 8}, -1, 1));
  REQUIRE(out.grad_fn() != nullptr);
  CHECK(out.grad_fn()->name() == "attention_fused_backward");
}

TEST_CASE("op/attention_fused fully masked batches give zeros, never NaN, in value and gradient") {
  for (DType dt : {DType::f32, DType::f64}) {
    Tensor q = uniform({2, 2, 50, 16}, -1, 1, dt).set_requires_grad();
    Tensor k = uniform({2, 2, 100, 16}, -1, 1, dt).set_requires_grad();
    Tensor v = uniform({2, 2, 100, 8}, -1, 1, dt).set_requires_grad();
    std::vector<double> m(200, 0.0);
    for (int j = 100; j < 200; ++j) m[size_t(j)] = 1.0;  // batch 1: every key padded
    for (int j = 0; j < 100; j += 7) m[size_t(j)] = 1.0;
    Tensor out = attention_fused(q, k, v, from_vector(m, {2, 100}, DType::u8));
    const auto o = to_vector(out);
    for (double x : o) REQUIRE(std::isfinite(x));
    for (size_t i = o.size() / 2; i < o.size(); ++i) CHECK(o[i] == 0.0);
    backward(sum(out));
    for (const Tensor* t : {&q, &k, &v}) {
      const auto g = to_vector(t->grad());
      for (double x : g) REQUIRE(std::isfinite(x));
      for (size_t i = g.size() / 2; i < g.size(); ++i) CHECK(g[i] == 0.0);
    }
    // Padded keys of batch 0 (every 7th) get no gradient.
    const auto gk = to_vector(k.grad());
    for (int h = 0; h < 2; ++h)
      for (int j = 0; j < 100; j += 7)
        for (int c = 0; c < 16; ++c) CHECK(gk[size_t((h * 100 + j) * 16 + c)] == 0.0);
  }
}

TEST_CASE("op/attention_fused ignores the values of padded keys") {
  Tensor q = uniform({1, 2, 30, 8}, -1, 1);
  Tensor k = uniform({1, 2, 130, 8}, -1, 1);
  Tensor v = uniform({1, 2, 130, 4}, -1, 1);
  std::vector<double> m(130, 0.0);
  m[3] = m[100] = m[129] = 1.0;
  Tensor mask = from_vector(m, {1, 130}, DType::u8);
  Tensor k2 = clone(k), v2 = clone(v);
  for (int j : {3, 100, 129}) {
    copy_into(select(k2, 2, j), full({1, 2, 8}, 50.0));
    copy_into(select(v2, 2, j), full({1, 2, 4}, 1e6));
  }
  CHECK(to_vector(attention_fused(q, k, v, mask)) == to_vector(attention_fused(q, k2, v2, mask)));
}

TEST_CASE("op/attention_fused a non-contiguous last dim is copied, not misread") {
  Tensor q = uniform({1, 2, 9, 6}, -1, 1, DType::f64), k = uniform({1, 2, 6, 11}, -1, 1, DType::f64);
  Tensor v = uniform({1, 2, 11, 5}, -1, 1, DType::f64);
  Tensor kt = transpose(k, -1, -2);  // [1, 2, 11, 6] with last stride 11
  CHECK(max_abs_diff(attention_fused(q, kt, v), attention_composed(q, kt, v)) <= 1e-13);
}

TEST_CASE("op/attention_fused is bitwise identical on 1 and 2 threads") {
  const int before = omp_get_max_threads();
  const Problem p{"det", 2, 3, 130, 200, 64, 64, 1, false};
  const Inputs in = make_problem(p, 99);
  omp_set_num_threads(1);
  const Result r1 = run(p, in, DType::f32, attention_fused);
  omp_set_num_threads(2);
  const Result r2 = run(p, in, DType::f32, attention_fused);
  omp_set_num_threads(before);
  CHECK(to_vector(r1.out) == to_vector(r2.out));
  CHECK(to_vector(r1.dq) == to_vector(r2.dq));
  CHECK(to_vector(r1.dk) == to_vector(r2.dk));
  CHECK(to_vector(r1.dv) == to_vector(r2.dv));
}

TEST_CASE("flash_attention kernels reject bad parameters") {
  cpu::FlashAttentionParams<float> p;
  p.batch = 1, p.heads = 1, p.lq = 2, p.lk = 2, p.d = 4, p.dv = 4;
  CHECK_THROWS_AS(cpu::flash_attention_forward(p), std::invalid_argument);  // no pointers
  p.lq = -1;
  CHECK_THROWS_AS(cpu::flash_attention_forward(p), std::invalid_argument);
}
