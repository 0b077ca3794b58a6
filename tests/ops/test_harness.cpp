// The harness itself must be able to fail: a wrong gradient, a wrong forward and a layout bug are
// each caught (these cases are expected to fail; doctest::should_fail turns that into a pass).
#include <cstring>

#include "autograd/engine.h"
#include "autograd/node.h"
#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"
#include "tensor/view.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

// y = 2x whose backward claims dy/dx = 3.
struct WrongBackward final : autograd::Node {
  std::string name() const override { return "wrong_backward"; }
  std::vector<Tensor> apply(std::vector<Tensor> g) override { return {mul(g[0], 3.0)}; }
};

Tensor double_with_wrong_grad(const Tensor& x) {
  Tensor y;
  {
    NoGradGuard g;
    y = mul(x, 2.0);
  }
  if (autograd::needs_grad({x})) autograd::record(std::make_shared<WrongBackward>(), {x}, {y});
  return y;
}

// Reads its input as if it were contiguous: right on dense inputs, wrong on views.
Tensor layout_blind_copy(const Tensor& x) {
  Tensor out = empty(x.shape(), x.dtype());
  const auto* src = static_cast<const char*>(x.storage()->data()) + x.offset() * int64_t(x.element_size());
  std::memcpy(out.raw_data(), src, size_t(x.numel()) * x.element_size());
  return out;
}

OpCase base_case() {
  OpCase c;
  c.name = "self-test";
  c.inputs = {InputSpec{{3, 4}}};
  c.reference = [](const std::vector<Tensor>& in) { return ref::map(ref::Array::of(in[0]), [](double x) { return 2 * x; }).tensor(); };
  return c;
}

}  // namespace

TEST_CASE("harness/gradcheck catches a wrong backward" * doctest::should_fail()) {
  OpCase c = base_case();
  c.op = [](const std::vector<Tensor>& in) { return double_with_wrong_grad(in[0]); };
  vigt::test::check_gradcheck(c);
}

TEST_CASE("harness/forward catches a wrong result" * doctest::should_fail()) {
  OpCase c = base_case();
  c.op = [](const std::vector<Tensor>& in) { return mul(in[0], 2.0001); };
  vigt::test::check_forward(c);
}

TEST_CASE("harness/noncontiguous catches a layout bug" * doctest::should_fail()) {
  OpCase c = base_case();
  c.gradcheck = false;
  c.op = [](const std::vector<Tensor>& in) { return layout_blind_copy(in[0]); };
  vigt::test::check_noncontiguous(c);
}

TEST_CASE("harness/the same checks pass on a correct op") {
  OpCase c = base_case();
  c.op = [](const std::vector<Tensor>& in) { return mul(in[0], 2.0); };
  c.rtol = 0;
  c.atol = 0;  // x*2 is exact in binary floating point
  vigt::test::check_forward(c);
  vigt::test::check_gradcheck(c);
  vigt::test::check_noncontiguous(c);
}
