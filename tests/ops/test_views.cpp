// Differentiable views: each one's gradient is the adjoint of its index map.
#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

// A view op moves values without arithmetic: forward must be exact.
OpCase view_case(const std::string& name, Shape in_shape, std::function<Tensor(const Tensor&)> op,
                 std::function<ref::Array(const ref::Array&)> reference) {
  OpCase c;
  c.name = name;
  c.inputs = {InputSpec{in_shape}};
  // Multiply by a constant afterwards so the op's output is not the (leaf) input itself.
  c.op = [op](const std::vector<Tensor>& in) { return op(in[0]) * 1.0; };
  c.reference = [reference](const std::vector<Tensor>& in) { return reference(ref::Array::of(in[0])).tensor(); };
  c.rtol = c.atol = 0;
  return c;
}

ref::Array ref_permute(const ref::Array& a, const std::vector<int64_t>& dims) {
  Shape s;
  for (int64_t d : dims) s.push_back(a.shape[d]);
  ref::Array out(s);
  for (int64_t i = 0; i < out.numel(); ++i) {
    const auto oi = out.index(i);
    std::vector<int64_t> ai(a.dim());
    for (size_t k = 0; k < dims.size(); ++k) ai[dims[k]] = oi[k];
    out.v[i] = a.at(ai);
  }
  return out;
}

std::vector<OpCase> view_cases() {
  return {
      view_case("reshape [2,3,4]->[4,-1]", {2, 3, 4}, [](const Tensor& x) { return reshape(x, {4, -1}); },
                [](const ref::Array& a) { return ref::reshape(a, {4, 6}); }),
      view_case("flatten(1) [2,3,4]", {2, 3, 4}, [](const Tensor& x) { return flatten(x, 1); },
                [](const ref::Array& a) { return ref::reshape(a, {2, 12}); }),
      view_case("permute [2,3,4] (2,0,1)", {2, 3, 4}, [](const Tensor& x) { return permute(x, {2, 0, 1}); },
                [](const ref::Array& a) { return ref_permute(a, {2, 0, 1}); }),
      view_case("transpose [3,5] then reshape (copy)", {3, 5}, [](const Tensor& x) { return reshape(transpose(x, 0, 1), {15}); },
                [](const ref::Array& a) { return ref::reshape(ref_permute(a, {1, 0}), {15}); }),
      view_case("slice [4,6] dim1 1:6:2", {4, 6}, [](const Tensor& x) { return slice(x, 1, 1, 6, 2); },
                [](const ref::Array& a) {
                  ref::Array o({4, 3});
                  for (int64_t i = 0; i < 4; ++i) for (int64_t j = 0; j < 3; ++j) o.at({i, j}) = a.at({i, 1 + 2 * j});
                  return o;
                }),
      view_case("narrow [5,2] dim0 1+3", {5, 2}, [](const Tensor& x) { return narrow(x, 0, 1, 3); },
                [](const ref::Array& a) { return ref::Array({3, 2}, std::vector<double>(a.v.begin() + 2, a.v.begin() + 8)); }),
      view_case("select [3,4] dim1 -1", {3, 4}, [](const Tensor& x) { return select(x, 1, -1); },
                [](const ref::Array& a) { return ref::Array({3}, {a.at({0, 3}), a.at({1, 3}), a.at({2, 3})}); }),
      // From a dim of size 1 the backward is the gradient itself, unsqueezed (a view, no scatter).
      view_case("select [2,1,3] dim1 0", {2, 1, 3}, [](const Tensor& x) { return select(x, 1, 0); },
                [](const ref::Array& a) { return ref::Array({2, 3}, a.v); }),
      view_case("expand [3,1] -> [2,3,4]", {3, 1}, [](const Tensor& x) { return expand(x, {2, 3, 4}); },
                [](const ref::Array& a) {
                  ref::Array o({2, 3, 4});
                  for (int64_t i = 0; i < o.numel(); ++i) o.v[i] = a.v[o.index(i)[1]];
                  return o;
                }),
      view_case("unsqueeze+squeeze [3,4]", {3, 4}, [](const Tensor& x) { return squeeze(unsqueeze(x, 1), 1); },
                [](const ref::Array& a) { return a; }),
      view_case("unsqueeze(-1) [3]", {3}, [](const Tensor& x) { return unsqueeze(x, -1); },
                [](const ref::Array& a) { return ref::reshape(a, {3, 1}); }),
      view_case("contiguous(transpose) [2,3]", {2, 3}, [](const Tensor& x) { return contiguous(transpose(x, 0, 1)); },
                [](const ref::Array& a) { return ref_permute(a, {1, 0}); }),
      view_case("to_dtype round trip", {4}, [](const Tensor& x) { return to_dtype(to_dtype(x, DType::f64), x.dtype()); },
                [](const ref::Array& a) { return a; }),
  };
}

}  // namespace

VIGT_OP_TEST("views", view_cases)

TEST_CASE("op/views do not copy") {
  Tensor x = zeros({2, 3, 4});
  CHECK(permute(x, {2, 1, 0}).storage() == x.storage());
  CHECK(slice(x, 2, 1, 3).storage() == x.storage());
  CHECK(expand(zeros({3, 1}), {2, 3, 5}).strides() == Shape{0, 1, 0});
  CHECK(reshape(x, {6, 4}).storage() == x.storage());
  CHECK(reshape(transpose(x, 0, 2), {24}).storage() != x.storage());  // must copy
}
