// Composed attention against a naive per-(b, h, i) loop: masks, Lq != Lk, heads, custom scale,
// packed QKV views, fully masked rows.
#include <cmath>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"
#include "tensor/random.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

InputSpec spec(Shape s) { return InputSpec{std::move(s), -1.0, 1.0, true, Tensor(), 0.0}; }

// For each (b, h, i): scores over the non-padded keys, softmax, weighted sum of v. A query with no
// valid key gets a zero output (the documented choice; PyTorch gives NaN).
ref::Array ref_attention(const ref::Array& q, const ref::Array& k, const ref::Array& v, const ref::Array* mask, double scale,
                         const ref::Array* bias = nullptr) {
  const int64_t B = q.shape[0], H = q.shape[1], Lq = q.shape[2], D = q.shape[3], Lk = k.shape[2], Dv = v.shape[3];
  ref::Array out({B, H, Lq, Dv});
  for (int64_t b = 0; b < B; ++b)
    for (int64_t h = 0; h < H; ++h)
      for (int64_t i = 0; i < Lq; ++i) {
        std::vector<double> sc(Lk, -INFINITY);
        double m = -INFINITY;
        for (int64_t j = 0; j < Lk; ++j) {
          if (mask && mask->at({b, j}) != 0) continue;
          double s = 0;
          for (int64_t c = 0; c < D; ++c) s += q.at({b, h, i, c}) * k.at({b, h, j, c});
          sc[j] = s * scale + (bias ? bias->at({b, i, j}) : 0.0);
          m = std::max(m, sc[j]);
        }
        if (m == -INFINITY) continue;  // every key padded: zeros
        double z = 0;
        for (int64_t j = 0; j < Lk; ++j) z += sc[j] == -INFINITY ? 0 : std::exp(sc[j] - m);
        for (int64_t c = 0; c < Dv; ++c) {
          double o = 0;
          for (int64_t j = 0; j < Lk; ++j)
            if (sc[j] != -INFINITY) o += std::exp(sc[j] - m) / z * v.at({b, h, j, c});
          out.at({b, h, i, c}) = o;
        }
      }
  return out;
}

// f32: scores are D <= 4 products (<= 4 * 6e-8 * 4 * scale ~ 5e-7 absolute), softmax turns an absolute
// score error into the same relative weight error plus ~4 ulp, and the output sums Lk <= 5 weighted
// |v| <= 1 terms: ~1e-6 + 5 ulp. atol 3e-6 leaves margin; rtol 1e-5 for the larger outputs.
constexpr double kRtol = 1e-5, kAtol = 3e-6;

OpCase attention_case(const std::string& name, int64_t B, int64_t H, int64_t Lq, int64_t Lk, int64_t D, int64_t Dv,
                      std::vector<double> mask, std::optional<double> scale = std::nullopt) {
  OpCase c;
  c.name = "attention " + name + " B" + std::to_string(B) + " H" + std::to_string(H) + " Lq" + std::to_string(Lq) + " Lk" + std::to_string(Lk) +
           " D" + std::to_string(D) + " Dv" + std::to_string(Dv);
  c.inputs = {spec({B, H, Lq, D}), spec({B, H, Lk, D}), spec({B, H, Lk, Dv})};
  const bool masked = !mask.empty();
  if (masked) c.inputs.push_back(InputSpec{{B, Lk}, 0, 0, false, from_vector(mask, {B, Lk}, DType::u8), 0.0});
  c.op = [masked, scale](const std::vector<Tensor>& in) { return attention(in[0], in[1], in[2], masked ? in[3] : Tensor(), scale); };
  c.reference = [masked, scale, D](const std::vector<Tensor>& in) {
    ref::Array m = masked ? ref::Array::of(in[3]) : ref::Array();
    return ref_attention(ref::Array::of(in[0]), ref::Array::of(in[1]), ref::Array::of(in[2]), masked ? &m : nullptr,
                         scale ? *scale : 1.0 / std::sqrt(double(D)))
        .tensor();
  };
  c.rtol = kRtol;
  c.atol = kAtol;
  return c;
}

std::vector<OpCase> attention_cases() {
  return {
      attention_case("plain", 1, 1, 3, 3, 4, 4, {}),
      attention_case("cross", 2, 2, 3, 5, 4, 3, {}),
      attention_case("masked", 2, 2, 3, 5, 4, 3, {0, 1, 0, 1, 0, /**/ 0, 0, 0, 0, 1}),
      attention_case("fully masked batch 1", 2, 1, 2, 4, 3, 2, {1, 0, 0, 0, /**/ 1, 1, 1, 1}),
      attention_case("scale 0.7", 1, 3, 4, 2, 2, 3, {}, 0.7),
  };
}

// A score bias [B, Lq, Lk] (the projectors' routing prior) added to every head's scores before the mask:
// attention_composed's own argument, with gradients to the bias (the harness's gradcheck covers it).
std::vector<OpCase> score_bias_cases() {
  std::vector<OpCase> out;
  for (bool masked : {false, true}) {
    const int64_t B = 2, H = 2, Lq = 3, Lk = 4, D = 3;
    const std::vector<double> mask{0, 1, 0, 0, /**/ 0, 0, 0, 1};
    OpCase c;
    c.name = std::string("attention_composed score bias") + (masked ? " masked" : "");
    c.inputs = {spec({B, H, Lq, D}), spec({B, H, Lk, D}), spec({B, H, Lk, D}), InputSpec{{B, Lq, Lk}, -2.0, 2.0, true, Tensor(), 0.0}};
    if (masked) c.inputs.push_back(InputSpec{{B, Lk}, 0, 0, false, from_vector(mask, {B, Lk}, DType::u8), 0.0});
    c.op = [masked](const std::vector<Tensor>& in) { return attention_composed(in[0], in[1], in[2], masked ? in[4] : Tensor(), std::nullopt, in[3]); };
    c.reference = [masked](const std::vector<Tensor>& in) {
      ref::Array m = masked ? ref::Array::of(in[4]) : ref::Array(), bias = ref::Array::of(in[3]);
      return ref_attention(ref::Array::of(in[0]), ref::Array::of(in[1]), ref::Array::of(in[2]), masked ? &m : nullptr, 1.0 / std::sqrt(3.0), &bias)
          .tensor();
    };
    c.rtol = kRtol;
    c.atol = kAtol;
    out.push_back(c);
  }
  return out;
}

// Packed QKV: one [B, L, 3 * H * D] projection, q/k/v taken as strided views (no copies).
std::vector<OpCase> packed_cases() {
  const int64_t B = 2, L = 4, H = 2, D = 3;
  OpCase c;
  c.name = "attention packed qkv [2,4,18] -> q,k,v [2,2,4,3] views";
  c.inputs = {spec({B, L, 3 * H * D})};
  c.op = [=](const std::vector<Tensor>& in) {
    Tensor x = reshape(in[0], {B, L, 3, H, D});
    auto part = [&](int64_t i) { return permute(select(x, 2, i), {0, 2, 1, 3}); };  // [B, H, L, D], row stride 3*H*D
    return attention(part(0), part(1), part(2));
  };
  c.reference = [=](const std::vector<Tensor>& in) {
    ref::Array x = ref::Array::of(in[0]);
    std::vector<ref::Array> p(3, ref::Array({B, H, L, D}));
    for (int64_t b = 0; b < B; ++b)
      for (int64_t l = 0; l < L; ++l)
        for (int64_t i = 0; i < 3; ++i)
          for (int64_t h = 0; h < H; ++h)
            for (int64_t d = 0; d < D; ++d) p[i].at({b, h, l, d}) = x.at({b, l, (i * H + h) * D + d});
    return ref_attention(p[0], p[1], p[2], nullptr, 1.0 / std::sqrt(double(D))).tensor();
  };
  c.rtol = kRtol;
  c.atol = kAtol;
  return {c};
}

}  // namespace

VIGT_OP_TEST("attention", attention_cases)
VIGT_OP_TEST("attention_packed_qkv", packed_cases)
VIGT_OP_TEST("attention_score_bias", score_bias_cases)

TEST_CASE("op/attention_composed refuses a score bias of the wrong shape") {
  Tensor q = uniform({1, 2, 3, 4}, -1, 1), k = uniform({1, 2, 5, 4}, -1, 1), v = uniform({1, 2, 5, 4}, -1, 1);
  CHECK_THROWS_WITH_AS(attention_composed(q, k, v, Tensor(), std::nullopt, zeros({1, 5, 3})), doctest::Contains("score_bias must be [B, Lq, Lk]"),
                       std::invalid_argument);
}

TEST_CASE("op/attention fully masked rows give zeros, never NaN, in value and gradient") {
  Tensor q = uniform({2, 2, 3, 4}, -1, 1, DType::f64).set_requires_grad();
  Tensor k = uniform({2, 2, 5, 4}, -1, 1, DType::f64).set_requires_grad();
  Tensor v = uniform({2, 2, 5, 3}, -1, 1, DType::f64).set_requires_grad();
  Tensor mask = from_vector({0, 0, 1, 0, 0, /**/ 1, 1, 1, 1, 1}, {2, 5}, DType::u8);
  Tensor out = attention(q, k, v, mask);
  const auto o = to_vector(out);
  for (double x : o) CHECK(std::isfinite(x));
  for (size_t i = o.size() / 2; i < o.size(); ++i) CHECK(o[i] == 0.0);  // batch 1: every key padded
  bool some_nonzero = false;
  for (size_t i = 0; i < o.size() / 2; ++i) some_nonzero = some_nonzero || o[i] != 0.0;
  CHECK(some_nonzero);
  backward(sum(out));
  for (const Tensor* t : {&q, &k, &v}) {
    const auto g = to_vector(t->grad());
    for (double x : g) CHECK(std::isfinite(x));
    for (size_t i = g.size() / 2; i < g.size(); ++i) CHECK(g[i] == 0.0);
  }
}

TEST_CASE("op/attention ignores the values of padded keys") {
  // Changing v (and k) at a padded key must not change any output.
  Tensor q = uniform({1, 2, 3, 4}, -1, 1, DType::f64);
  Tensor k = uniform({1, 2, 4, 4}, -1, 1, DType::f64);
  Tensor v = uniform({1, 2, 4, 2}, -1, 1, DType::f64);
  Tensor mask = from_vector({0, 1, 0, 0}, {1, 4}, DType::u8);
  Tensor k2 = clone(k), v2 = clone(v);
  copy_into(select(k2, 2, 1), full({1, 2, 4}, 50.0, DType::f64));
  copy_into(select(v2, 2, 1), full({1, 2, 2}, 1e6, DType::f64));
  CHECK(to_vector(attention(q, k, v, mask)) == to_vector(attention(q, k2, v2, mask)));
  CHECK(to_vector(attention(q, k, v)) != to_vector(attention(q, k2, v2)));  // without the mask they matter
}

TEST_CASE("op/attention hand value") {
  // One query, two keys with scores 0 and ln 3 (scale 1): weights 1/4, 3/4; out = 1/4 v0 + 3/4 v1.
  Tensor q = from_vector({1, 0}, {1, 1, 1, 2}, DType::f64);
  Tensor k = from_vector({0, 5, std::log(3.0), 7}, {1, 1, 2, 2}, DType::f64);
  Tensor v = from_vector({4, 8}, {1, 1, 2, 1}, DType::f64);
  CHECK(attention(q, k, v, Tensor(), 1.0).item() == doctest::Approx(7.0).epsilon(1e-14));
}

TEST_CASE("op/attention rejects bad input") {
  Tensor q = zeros({1, 2, 3, 4}), k = zeros({1, 2, 5, 4}), v = zeros({1, 2, 5, 3});
  CHECK_THROWS_AS(attention(q, zeros({1, 2, 5, 3}), v), std::invalid_argument);           // D differs
  CHECK_THROWS_AS(attention(q, k, zeros({1, 2, 4, 3})), std::invalid_argument);           // Lk differs
  CHECK_THROWS_AS(attention(q, k, v, zeros({1, 5}, DType::f32)), std::invalid_argument);  // mask dtype
  CHECK_THROWS_AS(attention(q, k, v, zeros({1, 4}, DType::u8)), std::invalid_argument);   // mask shape
  CHECK_THROWS_AS(attention(zeros({2, 3, 4}), k, v), std::invalid_argument);
}
