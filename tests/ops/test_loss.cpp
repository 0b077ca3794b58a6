// binary_cross_entropy_with_logits: none/sum/mean, soft targets, huge logits, hand values.
#include <cmath>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

// The textbook (unstable) definition, fine in f64 for |x| <= 6: -[t log s + (1 - t) log(1 - s)], s = sigmoid(x).
double ref_bce(double x, double t) {
  const double s = 1.0 / (1.0 + std::exp(-x));
  return -(t * std::log(s) + (1 - t) * std::log(1 - s));
}

std::vector<OpCase> bce_cases() {
  std::vector<OpCase> cases;
  for (Reduction r : {Reduction::none, Reduction::sum, Reduction::mean}) {
    const std::string rname = r == Reduction::none ? "none" : r == Reduction::sum ? "sum" : "mean";
    OpCase c;
    c.name = "bce_with_logits [3,4] " + rname;
    // Targets: random soft labels in [0, 1], not differentiated (grad = false).
    c.inputs = {InputSpec{{3, 4}, -6.0, 6.0, true, Tensor(), 0.0}, InputSpec{{3, 4}, 0.0, 1.0, false, Tensor(), 0.0}};
    c.op = [r](const std::vector<Tensor>& in) { return binary_cross_entropy_with_logits(in[0], in[1], r); };
    c.reference = [r](const std::vector<Tensor>& in) {
      ref::Array l = ref::zip(ref::Array::of(in[0]), ref::Array::of(in[1]), ref_bce);
      if (r == Reduction::none) return l.tensor();
      double s = 0;
      for (double v : l.v) s += v;
      if (r == Reduction::mean) s /= double(l.numel());
      return scalar_tensor(s, DType::f64);
    };
    // Per element: exp, log1p (<= 2 ulp each) and 3 roundings on values <= ~7: ~5 * 6e-8 * 7 = 2e-6 absolute.
    // The sum of 12 such values accumulates in f64, so the sum's error is <= 12 * 2e-6.
    c.rtol = 2e-6;
    c.atol = r == Reduction::sum ? 2.4e-5 : 2e-6;
    cases.push_back(c);
  }
  return cases;
}

}  // namespace

VIGT_OP_TEST("bce_with_logits", bce_cases)

TEST_CASE("op/bce_with_logits hand values") {
  // x = 0: log 2 whatever the target; x = 2, t = 1: log1p(e^-2); x = -3, t = 0.25: 0 + 3 * 0.25 + log1p(e^-3)
  Tensor x = from_vector({0, 2, -3}, {3}, DType::f64).set_requires_grad();
  Tensor t = from_vector({0.3, 1, 0.25}, {3}, DType::f64);
  auto l = to_vector(binary_cross_entropy_with_logits(x, t, Reduction::none));
  CHECK(l[0] == doctest::Approx(std::log(2.0)).epsilon(1e-15));
  CHECK(l[1] == doctest::Approx(std::log1p(std::exp(-2.0))).epsilon(1e-15));
  CHECK(l[2] == doctest::Approx(0.25 * 3.0 + std::log1p(std::exp(-3.0))).epsilon(1e-15));  // -x t = 0.75
  // mean gradient: (sigmoid(x) - t) / 3
  backward(binary_cross_entropy_with_logits(x, t, Reduction::mean));
  auto g = to_vector(x.grad());
  CHECK(g[0] == doctest::Approx((0.5 - 0.3) / 3).epsilon(1e-14));
  CHECK(g[1] == doctest::Approx((1 / (1 + std::exp(-2.0)) - 1) / 3).epsilon(1e-14));
}

TEST_CASE("op/bce_with_logits stays finite for huge logits") {
  // The naive form gives log(0) = -inf (or exp overflow) here; the stable form gives |x| or ~0.
  Tensor x = from_vector({1e4, 1e4, -1e4, -1e4, 3e38, -3e38}, {6}, DType::f32).set_requires_grad();
  Tensor t = from_vector({1, 0, 1, 0, 1, 0}, {6}, DType::f32);
  auto l = to_vector(binary_cross_entropy_with_logits(x, t, Reduction::none));
  for (double v : l) CHECK(std::isfinite(v));
  CHECK(l[0] == 0.0);
  CHECK(l[1] == 1e4);
  CHECK(l[2] == 1e4);
  CHECK(l[3] == 0.0);
  backward(binary_cross_entropy_with_logits(x, t, Reduction::sum));
  CHECK(to_vector(x.grad()) == std::vector<double>{0, 1, -1, 0, 0, 0});
}

TEST_CASE("op/bce_with_logits gives targets no gradient and rejects bad input") {
  Tensor x = from_vector({0.5, -0.5}, {2}, DType::f64).set_requires_grad();
  Tensor t = from_vector({1, 0}, {2}, DType::f64).set_requires_grad();
  backward(binary_cross_entropy_with_logits(x, t));
  CHECK(x.grad().defined());
  CHECK_FALSE(t.grad().defined());
  CHECK_THROWS_AS(binary_cross_entropy_with_logits(zeros({2}), zeros({3})), std::invalid_argument);
  CHECK_THROWS_AS(binary_cross_entropy_with_logits(zeros({2}), zeros({2}, DType::f64)), std::invalid_argument);
}
