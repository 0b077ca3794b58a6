// softmax and log_softmax over a dim: harness cases, a huge-logit case and hand values.
#include <cmath>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

// Naive reference: for every row along `dim`, the textbook formula in f64 (max-subtracted too, or
// the huge-logit case would overflow the reference itself).
ref::Array ref_softmax(const ref::Array& x, int64_t dim, bool log_form) {
  if (dim < 0) dim += x.dim();
  ref::Array y(x.shape);
  for (int64_t f = 0; f < x.numel(); ++f) {
    auto idx = x.index(f);
    double m = -INFINITY;
    for (int64_t j = 0; j < x.shape[dim]; ++j) { auto k = idx; k[dim] = j; m = std::max(m, x.at(k)); }
    double s = 0;
    for (int64_t j = 0; j < x.shape[dim]; ++j) { auto k = idx; k[dim] = j; s += std::exp(x.at(k) - m); }
    y.v[f] = log_form ? x.v[f] - m - std::log(s) : std::exp(x.v[f] - m) / s;
  }
  return y;
}

struct Cfg { Shape shape; int64_t dim; double lo, hi; };
const std::vector<Cfg> kConfigs = {
    {{3, 5}, -1, -3, 3}, {{2, 3, 4}, 1, -3, 3}, {{4, 3}, 0, -3, 3}, {{2, 7}, 1, 990, 1010},  // last: exp(1000) overflows unless max-subtracted
};

std::vector<OpCase> cases(bool log_form) {
  std::vector<OpCase> out;
  for (const auto& cfg : kConfigs) {
    OpCase c;
    c.name = std::string(log_form ? "log_softmax " : "softmax ") + shape_str(cfg.shape) + " dim " + std::to_string(cfg.dim) + " range " + std::to_string(int(cfg.lo));
    c.inputs = {InputSpec{cfg.shape, cfg.lo, cfg.hi, true, Tensor(), 0.0}};
    c.op = [cfg, log_form](const std::vector<Tensor>& in) { return log_form ? log_softmax(in[0], cfg.dim) : softmax(in[0], cfg.dim); };
    c.reference = [cfg, log_form](const std::vector<Tensor>& in) { return ref_softmax(ref::Array::of(in[0]), cfg.dim, log_form).tensor(); };
    if (log_form) {
      // y = (x - m) - log s: x - m is exact in f32 (Sterbenz, or both small), log s has ~1 ulp at |log s| <= log 7
      // plus the f32 rounding of the difference: |y| <= ~25 here, so 2 ulp of 25 = 4e-6 absolute.
      c.rtol = 1e-6;
      c.atol = 4e-6;
    } else {
      // exp: <= 1 ulp (6e-8) per term, the f64 sum adds nothing, one rounding each for 1/s and the product:
      // ~4 ulp relative = 2.4e-7; 1e-6 leaves margin. Outputs near 0 are covered by 1e-8 absolute.
      c.rtol = 1e-6;
      c.atol = 1e-8;
    }
    out.push_back(c);
  }
  return out;
}

std::vector<OpCase> softmax_cases() { return cases(false); }
std::vector<OpCase> log_softmax_cases() { return cases(true); }

}  // namespace

VIGT_OP_TEST("softmax", softmax_cases)
VIGT_OP_TEST("log_softmax", log_softmax_cases)

TEST_CASE("op/softmax hand values and edge rows") {
  // softmax([0, ln 3]) = [1/4, 3/4]; huge equal logits give exactly 1/2 each (no overflow).
  Tensor x = from_vector({0.0, std::log(3.0), 1e30, 1e30}, {2, 2}, DType::f64);
  auto y = to_vector(softmax(x, -1));
  CHECK(y[0] == doctest::Approx(0.25).epsilon(1e-15));
  CHECK(y[1] == doctest::Approx(0.75).epsilon(1e-15));
  CHECK(y[2] == 0.5);
  CHECK(y[3] == 0.5);
  auto ly = to_vector(log_softmax(x, -1));
  CHECK(ly[0] == doctest::Approx(std::log(0.25)).epsilon(1e-15));
  CHECK(ly[3] == doctest::Approx(std::log(0.5)).epsilon(1e-15));
  // An all -inf row is 0/0: NaN, as in PyTorch (attention() treats fully masked rows itself).
  auto nan_row = to_vector(softmax(full({1, 3}, -INFINITY, DType::f32), 1));
  for (double v : nan_row) CHECK(std::isnan(v));
  // -inf in part of a row is an exact zero weight.
  auto part = to_vector(softmax(from_vector({-INFINITY, 0.0}, {2}, DType::f32), 0));
  CHECK(part[0] == 0.0);
  CHECK(part[1] == 1.0);
}

TEST_CASE("op/softmax backward rows sum to zero") {
  // The softmax Jacobian's rows sum to zero (sum_i y_i = 1 is constant), so sum_i gx_i = 0 for any g.
  Tensor x = from_vector({0.3, -1.2, 2.0, 0.1, 0.5, -0.4}, {2, 3}, DType::f64).set_requires_grad();
  backward(softmax(x, 1), from_vector({1.0, -2.0, 0.5, 3.0, 0.0, 1.5}, {2, 3}, DType::f64));
  auto gx = to_vector(x.grad());
  CHECK(std::abs(gx[0] + gx[1] + gx[2]) < 1e-15);
  CHECK(std::abs(gx[3] + gx[4] + gx[5]) < 1e-15);
  CHECK(std::abs(gx[0]) > 1e-3);  // and it is not trivially zero
}

TEST_CASE("op/softmax rejects bad input") {
  CHECK_THROWS_AS(softmax(scalar_tensor(1.0), 0), std::invalid_argument);
  CHECK_THROWS_AS(softmax(zeros({2, 3}), 2), std::out_of_range);
  CHECK_THROWS_AS(softmax(zeros({2, 3}, DType::i64), 1), std::invalid_argument);
}
