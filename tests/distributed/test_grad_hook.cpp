// The engine's grad-ready hook, which the data-parallel trainer uses to start all-reducing a
// gradient while the backward pass goes on: once per leaf, only after all of its contributions.
#include <doctest/doctest.h>

#include <map>

#include "autograd/engine.h"
#include "autograd/ops/ops.h"

using namespace vigt;

namespace {
Tensor leaf(std::vector<double> v, Shape s) {
  Tensor t = from_vector(v, s, DType::f64);
  t.set_requires_grad();
  return t;
}
struct HookScope {
  explicit HookScope(autograd::GradReadyHook h) { autograd::set_grad_ready_hook(std::move(h)); }
  ~HookScope() { autograd::set_grad_ready_hook({}); }
};
}  // namespace

TEST_CASE("grad hook/fires once per leaf, after every use of it has added its gradient") {
  // x feeds three ops (three AccumulateGrad nodes); w one. L = sum(x*w) + sum(x*x) + sum(x).
  Tensor x = leaf({1, -2, 3}, {3}), w = leaf({4, 5, 6}, {3});
  std::map<const TensorImpl*, int> calls;
  std::map<const TensorImpl*, std::vector<double>> seen;
  std::vector<const TensorImpl*> order;
  HookScope scope([&](const Tensor& t) {
    calls[t.impl()]++;
    order.push_back(t.impl());
    seen[t.impl()] = to_vector(t.grad());
  });
  backward(sum(x * w) + sum(x * x) + sum(x));
  CHECK(calls[x.impl()] == 1);
  CHECK(calls[w.impl()] == 1);
  CHECK(order.size() == 2);
  // At the hook the gradient is already complete: w + 2x + 1.
  CHECK(seen[x.impl()] == std::vector<double>{4 + 2 + 1, 5 - 4 + 1, 6 + 6 + 1});
  CHECK(seen[w.impl()] == std::vector<double>{1, -2, 3});
}

TEST_CASE("grad hook/a removed hook is not called, and backward is unchanged") {
  Tensor x = leaf({2}, {});
  int calls = 0;
  autograd::set_grad_ready_hook([&](const Tensor&) { calls++; });
  autograd::set_grad_ready_hook({});
  backward(x * x);
  CHECK(calls == 0);
  CHECK(x.grad().item() == 4.0);
}
