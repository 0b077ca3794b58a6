// Reductions: sum, mean, max, min, var over dim sets with and without keepdim; sum_to.
#include <cmath>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

// Sums of n f32 values, accumulated in f64 and rounded once: one f32 rounding (6e-8) of the result;
// inputs in [-1, 1] may cancel, so the absolute floor is that rounding at |sum| ~ n: 1e-7 * n.
Shape drop(const Shape& s, std::vector<int64_t> dims, bool keepdim) {
  if (dims.empty()) for (int64_t d = 0; d < int64_t(s.size()); ++d) dims.push_back(d);
  Shape out;
  for (int64_t d = 0; d < int64_t(s.size()); ++d) {
    bool r = false;
    for (int64_t x : dims) r = r || (x < 0 ? x + int64_t(s.size()) : x) == d;
    if (!r) out.push_back(s[d]);
    else if (keepdim) out.push_back(1);
  }
  return out;
}

struct ReduceCfg { Shape shape; std::vector<int64_t> dims; bool keepdim; };
const std::vector<ReduceCfg> kConfigs = {
    {{3, 4, 5}, {1}, false}, {{3, 4, 5}, {0, 2}, true}, {{3, 4, 5}, {}, false}, {{6}, {-1}, true}, {{2, 3, 4}, {-1, 0}, false}};

std::vector<OpCase> reduce_cases(const std::string& name, std::function<Tensor(const Tensor&, const std::vector<int64_t>&, bool)> op,
                                 std::function<ref::Array(const ref::Array&, const std::vector<int64_t>&)> reference) {
  std::vector<OpCase> cases;
  for (const auto& cfg : kConfigs) {
    OpCase c;
    c.name = name + " " + shape_str(cfg.shape) + " dims " + shape_str(Shape(cfg.dims.begin(), cfg.dims.end())) + (cfg.keepdim ? " keepdim" : "");
    c.inputs = {InputSpec{cfg.shape}};
    c.op = [op, cfg](const std::vector<Tensor>& in) { return op(in[0], cfg.dims, cfg.keepdim); };
    c.reference = [reference, cfg](const std::vector<Tensor>& in) {
      ref::Array r = reference(ref::Array::of(in[0]), cfg.dims);
      return ref::reshape(r, drop(cfg.shape, cfg.dims, cfg.keepdim)).tensor();
    };
    c.rtol = 1e-6;
    c.atol = 1e-7 * double(shape_numel(cfg.shape));
    cases.push_back(c);
  }
  return cases;
}

ref::Array ref_sum(const ref::Array& a, const std::vector<int64_t>& dims) { return ref::reduce(a, dims, 0, [](double s, double x) { return s + x; }); }
int64_t count(const ref::Array& a, const std::vector<int64_t>& dims) { return a.numel() / ref_sum(a, dims).numel(); }

std::vector<OpCase> sum_cases() { return reduce_cases("sum", [](const Tensor& x, const auto& d, bool k) { return sum(x, d, k); }, ref_sum); }
std::vector<OpCase> mean_cases() {
  return reduce_cases("mean", [](const Tensor& x, const auto& d, bool k) { return mean(x, d, k); },
                      [](const ref::Array& a, const std::vector<int64_t>& d) { const double n = double(count(a, d)); return ref::map(ref_sum(a, d), [n](double s) { return s / n; }); });
}
std::vector<OpCase> max_cases() {
  auto cases = reduce_cases("max", [](const Tensor& x, const auto& d, bool k) { return max(x, d, k); },
                            [](const ref::Array& a, const std::vector<int64_t>& d) { return ref::reduce(a, d, -INFINITY, [](double m, double x) { return std::max(m, x); }); });
  for (auto& c : cases) c.rtol = c.atol = 0;  // a selection: exact
  return cases;
}
std::vector<OpCase> min_cases() {
  auto cases = reduce_cases("min", [](const Tensor& x, const auto& d, bool k) { return min(x, d, k); },
                            [](const ref::Array& a, const std::vector<int64_t>& d) { return ref::reduce(a, d, INFINITY, [](double m, double x) { return std::min(m, x); }); });
  for (auto& c : cases) c.rtol = c.atol = 0;
  return cases;
}
std::vector<OpCase> var_cases() {
  // Two passes (mean, then squared deviations), each an f32 sum of <= 60 terms: ~1e-6 relative.
  auto cases = reduce_cases("var", [](const Tensor& x, const auto& d, bool k) { return var(x, d, 1, k); },
                            [](const ref::Array& a, const std::vector<int64_t>& d) {
                              const double n = double(count(a, d));
                              ref::Array m = ref::map(ref_sum(a, d), [n](double s) { return s / n; });
                              ref::Array dev = ref::zip(a, m, [](double x, double mu) { return (x - mu) * (x - mu); });
                              return ref::map(ref_sum(dev, d), [n](double s) { return s / (n - 1); });
                            });
  for (auto& c : cases) { c.rtol = 1e-5; c.atol = 1e-6; }
  return cases;
}

std::vector<OpCase> sum_to_cases() {
  OpCase c;
  c.name = "sum_to [2,3,4,5] -> [3,1,5]";
  c.inputs = {InputSpec{{2, 3, 4, 5}}};
  c.op = [](const std::vector<Tensor>& in) { return sum_to(in[0], {3, 1, 5}); };
  c.reference = [](const std::vector<Tensor>& in) { return ref::reshape(ref_sum(ref::Array::of(in[0]), {0, 2}), {3, 1, 5}).tensor(); };
  c.rtol = 1e-6;
  c.atol = 1e-5;
  return {c};
}

}  // namespace

VIGT_OP_TEST("sum", sum_cases)
VIGT_OP_TEST("mean", mean_cases)
VIGT_OP_TEST("max", max_cases)
VIGT_OP_TEST("min", min_cases)
VIGT_OP_TEST("var", var_cases)
VIGT_OP_TEST("sum_to", sum_to_cases)

TEST_CASE("op/max gradient is shared among tied maxima") {
  Tensor x = from_vector({1, 3, 3, 2}, {2, 2}, DType::f64).set_requires_grad();
  backward(sum(max(x)));
  CHECK(to_vector(x.grad()) == std::vector<double>{0, 0.5, 0.5, 0});
  CHECK(to_vector(max(from_vector({1, NAN, 2}, {3}))).at(0) != to_vector(max(from_vector({1, NAN, 2}, {3}))).at(0));  // NaN propagates
}
