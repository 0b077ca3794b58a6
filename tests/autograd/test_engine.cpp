// The autograd engine: graph shapes that break naive implementations, and the error paths.
#include <doctest/doctest.h>

#include <cmath>

#include "autograd/ops/ops.h"

using namespace vigt;

namespace {
Tensor leaf(std::vector<double> v, Shape s) {
  Tensor t = from_vector(v, s, DType::f64);
  t.set_requires_grad();
  return t;
}
}  // namespace

TEST_CASE("autograd/diamond graph sums both paths") {
  // y = a*x, z = b*x share x; L = y*z = a*b*x^2 -> dL/dx = 2abx.
  Tensor x = leaf({3}, {}), a = leaf({2}, {}), b = leaf({5}, {});
  Tensor y = a * x, z = b * x;
  Tensor L = y * z;
  backward(L);
  CHECK(x.grad().item() == doctest::Approx(2 * 2 * 5 * 3));
  CHECK(a.grad().item() == doctest::Approx(5 * 9));
  CHECK(b.grad().item() == doctest::Approx(2 * 9));
}

TEST_CASE("autograd/a tensor used twice in one op") {
  Tensor x = leaf({1, -2, 3}, {3});
  backward(sum(x * x));
  CHECK(to_vector(x.grad()) == std::vector<double>{2, -4, 6});
}

TEST_CASE("autograd/deep chain does not overflow the stack") {
  Tensor x = leaf({1}, {});
  Tensor y = x;
  for (int i = 0; i < 20000; ++i) y = y * 1.0;
  backward(y);
  CHECK(x.grad().item() == 1.0);
}

TEST_CASE("autograd/gradients accumulate across backward calls until zeroed") {
  Tensor x = leaf({1, 2}, {2});
  backward(sum(x * 3.0));
  backward(sum(x * 3.0));
  CHECK(to_vector(x.grad()) == std::vector<double>{6, 6});
  {
    NoGradGuard g;
    zero_(x.grad());
  }
  backward(sum(x));
  CHECK(to_vector(x.grad()) == std::vector<double>{1, 1});
}

TEST_CASE("autograd/no_grad records nothing") {
  Tensor x = leaf({1}, {});
  Tensor y;
  {
    NoGradGuard g;
    y = x * 2.0;
  }
  CHECK_FALSE(y.requires_grad());
  CHECK(y.grad_fn() == nullptr);
  CHECK_THROWS_WITH_AS(backward(y), doctest::Contains("does not require grad"), std::logic_error);
  CHECK((x * 2.0).requires_grad());  // the guard restored grad mode
}

TEST_CASE("autograd/detach cuts the graph") {
  Tensor x = leaf({2}, {});
  Tensor y = (x * x).detach() * x;  // d/dx = x^2 (the detached factor is a constant)
  backward(y);
  CHECK(x.grad().item() == 4.0);
}

TEST_CASE("autograd/in-place change of a saved tensor is an error naming the op") {
  Tensor x = leaf({1, 2}, {2});
  Tensor h = x * 2.0;  // a non-leaf, saved by exp for its backward (exp saves its output)
  Tensor y = exp(h);
  Tensor s = sum(y);
  {
    NoGradGuard g;  // even under no_grad the version moves
    fill(y, 0.0);
  }
  CHECK_THROWS_WITH_AS(backward(s), doctest::Contains("modified by an in-place operation"), std::runtime_error);
  Tensor x2 = leaf({1, 2}, {2});
  Tensor w = from_vector({1, 1}, {2}, DType::f64);
  Tensor y2 = x2 * w;  // mul saves w
  fill(w, 5.0);
  CHECK_THROWS_WITH_AS(backward(sum(y2)), doctest::Contains("mul_backward"), std::runtime_error);
}

TEST_CASE("autograd/in-place ops refuse tracked tensors") {
  Tensor x = leaf({1, 2}, {2});
  CHECK_THROWS_WITH_AS(add_(x, x), doctest::Contains("requires grad"), std::logic_error);
  NoGradGuard g;
  add_(x, from_vector({1, 1}, {2}, DType::f64));  // the optimizer's case: allowed
  CHECK(to_vector(x) == std::vector<double>{2, 3});
}

TEST_CASE("autograd/retain_graph allows a second backward") {
  Tensor x = leaf({3}, {});
  Tensor y = exp(x);
  backward(y, Tensor(), /*retain_graph=*/true);
  backward(y);
  CHECK(x.grad().item() == doctest::Approx(2 * std::exp(3.0)));
  CHECK_THROWS_WITH_AS(backward(y), doctest::Contains("second time"), std::logic_error);
}

TEST_CASE("autograd/backward needs a grad for non-scalars and checks its shape") {
  Tensor x = leaf({1, 2}, {2});
  Tensor y = x * 2.0;
  CHECK_THROWS_WITH_AS(backward(y), doctest::Contains("one-element"), std::invalid_argument);
  CHECK_THROWS_AS(backward(y, ones({3}, DType::f64)), std::invalid_argument);
  backward(y, from_vector({1, 10}, {2}, DType::f64));
  CHECK(to_vector(x.grad()) == std::vector<double>{2, 20});
}

TEST_CASE("autograd/only leaves can be marked, and only floating ones") {
  Tensor x = leaf({1}, {});
  CHECK_THROWS_AS((x * 2.0).set_requires_grad(), std::logic_error);
  CHECK_THROWS_AS(zeros({2}, DType::i64).set_requires_grad(), std::invalid_argument);
  CHECK(x.is_leaf());
  CHECK_FALSE((x * 2.0).is_leaf());
}

TEST_CASE("autograd/broadcast gradient is reduced to the input shape") {
  Tensor bias = leaf({0, 0, 0}, {3});
  Tensor x = from_vector(std::vector<double>(12, 1.0), {4, 3}, DType::f64);
  backward(sum(x + bias));
  CHECK(bias.grad().shape() == Shape{3});
  CHECK(to_vector(bias.grad()) == std::vector<double>{4, 4, 4});
}
