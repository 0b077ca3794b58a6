// layer_norm over the last dim: with/without weight and bias, both eps of the model, hand values.
#include <omp.h>

#include <cmath>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"
#include "tensor/random.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

// Naive reference: per row, mean, biased variance, then the affine map.
ref::Array ref_layer_norm(const ref::Array& x, const ref::Array* w, const ref::Array* b, double eps) {
  const int64_t c = x.shape.back(), rows = x.numel() / c;
  ref::Array y(x.shape);
  for (int64_t r = 0; r < rows; ++r) {
    double mu = 0, var = 0;
    for (int64_t i = 0; i < c; ++i) mu += x.v[r * c + i];
    mu /= double(c);
    for (int64_t i = 0; i < c; ++i) var += (x.v[r * c + i] - mu) * (x.v[r * c + i] - mu);
    var /= double(c);
    for (int64_t i = 0; i < c; ++i) {
      double v = (x.v[r * c + i] - mu) / std::sqrt(var + eps);
      if (w) v *= w->v[i];
      if (b) v += b->v[i];
      y.v[r * c + i] = v;
    }
  }
  return y;
}

InputSpec spec(Shape s, double lo = -1, double hi = 1) { return InputSpec{std::move(s), lo, hi, true, Tensor(), 0.0}; }

std::vector<OpCase> layer_norm_cases() {
  struct Cfg { Shape shape; bool w, b; double eps; };
  const std::vector<Cfg> cfgs = {{{3, 8}, true, true, 1e-5}, {{2, 3, 6}, true, true, 1e-6}, {{4, 5}, false, false, 1e-5},
                                 {{2, 7}, true, false, 1e-6}, {{5}, false, true, 1e-5}};
  std::vector<OpCase> out;
  for (const auto& cfg : cfgs) {
    OpCase c;
    const int64_t ch = cfg.shape.back();
    c.name = "layer_norm " + shape_str(cfg.shape) + (cfg.w ? " weight" : "") + (cfg.b ? " bias" : "") + " eps " + std::to_string(cfg.eps);
    // x offset from 0 (values in [0.5, 3]) so a wrong mean cannot hide; weights around 1 with sign changes.
    c.inputs = {spec(cfg.shape, 0.5, 3.0)};
    if (cfg.w) c.inputs.push_back(spec({ch}, -1.5, 1.5));
    if (cfg.b) c.inputs.push_back(spec({ch}));
    c.op = [cfg](const std::vector<Tensor>& in) {
      Tensor w = cfg.w ? in[1] : Tensor();
      Tensor b = cfg.b ? in[cfg.w ? 2 : 1] : Tensor();
      return layer_norm(in[0], w, b, cfg.eps);
    };
    c.reference = [cfg](const std::vector<Tensor>& in) {
      ref::Array x = ref::Array::of(in[0]), w, b;
      if (cfg.w) w = ref::Array::of(in[1]);
      if (cfg.b) b = ref::Array::of(in[cfg.w ? 2 : 1]);
      return ref_layer_norm(x, cfg.w ? &w : nullptr, cfg.b ? &b : nullptr, cfg.eps).tensor();
    };
    // Row sums in f64; the f32 parts are x - mu (exact-ish, |x - mu| < 2.5 -> 1 ulp ~1.5e-7), times rstd
    // (itself one rounding), times w, plus b: ~4 roundings of values |y| <~ 4: 4 * 6e-8 * 4 ~ 1e-6 absolute.
    c.rtol = 1e-6;
    c.atol = 2e-6;
    out.push_back(c);
  }
  return out;
}

}  // namespace

VIGT_OP_TEST("layer_norm", layer_norm_cases)

TEST_CASE("op/layer_norm hand values") {
  // Row [1, 2, 3, 6]: mean 3, biased var (4 + 1 + 0 + 9) / 4 = 3.5; with eps 0.5 the rstd is 1/2.
  Tensor x = from_vector({1, 2, 3, 6}, {1, 4}, DType::f64).set_requires_grad();
  Tensor w = from_vector({1, 2, 1, 1}, {4}, DType::f64).set_requires_grad();
  Tensor b = from_vector({0, 0, 1, 0}, {4}, DType::f64).set_requires_grad();
  Tensor y = layer_norm(x, w, b, 0.5);
  CHECK(to_vector(y) == std::vector<double>{-1.0, -1.0, 1.0, 1.5});
  // L = sum(y): db = 1, dw = xhat = [-1, -0.5, 0, 1.5]; dx = rstd * (d - mean(d) - xhat * mean(d * xhat))
  // with d = w = [1, 2, 1, 1]: mean(d) = 1.25, mean(d * xhat) = (-1 - 1 + 0 + 1.5) / 4 = -0.125.
  backward(sum(y));
  CHECK(to_vector(b.grad()) == std::vector<double>{1, 1, 1, 1});
  CHECK(to_vector(w.grad()) == std::vector<double>{-1, -0.5, 0, 1.5});
  const std::vector<double> xhat = {-1, -0.5, 0, 1.5}, d = {1, 2, 1, 1};
  const auto gx = to_vector(x.grad());
  for (int i = 0; i < 4; ++i) CHECK(gx[i] == doctest::Approx(0.5 * (d[i] - 1.25 + 0.125 * xhat[i])).epsilon(1e-14));
}

TEST_CASE("op/layer_norm eps matters for constant rows") {
  // A constant row has var 0: y = 0 exactly and rstd = 1/sqrt(eps) keeps the gradient finite.
  Tensor x = full({2, 3}, 4.0, DType::f32).set_requires_grad();
  Tensor y = layer_norm(x, Tensor(), Tensor(), 1e-6);
  for (double v : to_vector(y)) CHECK(v == 0.0);
  backward(y, from_vector({1, 0, 0, 0, 2, 0}, {2, 3}));
  for (double v : to_vector(x.grad())) CHECK(std::isfinite(v));
}

TEST_CASE("op/layer_norm rejects bad input") {
  CHECK_THROWS_AS(layer_norm(zeros({2, 3}), zeros({4}), Tensor(), 1e-5), std::invalid_argument);
  CHECK_THROWS_AS(layer_norm(zeros({2, 3}), Tensor(), zeros({3}, DType::f64), 1e-5), std::invalid_argument);
  CHECK_THROWS_AS(layer_norm(scalar_tensor(1.0), Tensor(), Tensor(), 1e-5), std::invalid_argument);
  CHECK_THROWS_AS(layer_norm(zeros({2, 3}), Tensor(), Tensor(), -1.0), std::invalid_argument);
}

TEST_CASE("op/layer_norm is bitwise identical at any thread count") {
  // 512 rows x 200 columns: both passes split over threads (rows for dx, column blocks for dw/db).
  Generator gen(3);
  Tensor x0 = uniform({512, 200}, -2, 2, DType::f32, gen), w0 = uniform({200}, -1, 1, DType::f32, gen), b0 = uniform({200}, -1, 1, DType::f32, gen);
  Tensor gy = uniform({512, 200}, -1, 1, DType::f32, gen);
  auto run = [&](int threads) {
    const int saved = omp_get_max_threads();
    omp_set_num_threads(threads);
    Tensor x = clone(x0).set_requires_grad(), w = clone(w0).set_requires_grad(), b = clone(b0).set_requires_grad();
    Tensor y = layer_norm(x, w, b, 1e-6);
    backward(y, gy);
    omp_set_num_threads(saved);
    return std::vector<std::vector<double>>{to_vector(y), to_vector(x.grad()), to_vector(w.grad()), to_vector(b.grad())};
  };
  const auto one = run(1), many = run(4);
  for (size_t i = 0; i < one.size(); ++i) CHECK(one[i] == many[i]);
}
