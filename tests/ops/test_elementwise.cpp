// Elementwise ops: every unary and binary op, scalars, broadcasting, clamp and where.
#include <cmath>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"
#include "tensor/view.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

// Tolerance for one f32 elementwise op on f32-exact inputs: glibc's float libm functions are within
// 2 ulp (2.4e-7 relative), and the formulas around them add at most ~4 roundings of 6e-8 each, so
// 2e-6 relative covers every op here; 1e-7 absolute covers outputs that cancel to ~0 (|y| <~ 1).
constexpr double kRtol = 2e-6, kAtol = 1e-7;

OpCase unary_case(const std::string& name, Tensor (*op)(const Tensor&), double (*f)(double), double lo, double hi, Shape shape = {3, 4}) {
  OpCase c;
  c.name = name + " " + shape_str(shape);
  c.inputs = {InputSpec{shape, lo, hi}};
  c.op = [op](const std::vector<Tensor>& in) { return op(in[0]); };
  c.reference = [f](const std::vector<Tensor>& in) { return ref::map(ref::Array::of(in[0]), f).tensor(); };
  c.rtol = kRtol;
  c.atol = kAtol;
  return c;
}

double ref_sigmoid(double x) { return 1 / (1 + std::exp(-x)); }
double ref_gelu(double x) { return 0.5 * x * (1 + std::erf(x / std::sqrt(2.0))); }
double ref_softplus(double x) { return std::log1p(std::exp(x)); }
double ref_rsqrt(double x) { return 1 / std::sqrt(x); }
double ref_relu(double x) { return x > 0 ? x : 0; }
double ref_neg(double x) { return -x; }
double ref_square(double x) { return x * x; }

#define UNARY(name, lo, hi, f) unary_case(#name, &vigt::name, f, lo, hi)

OpCase binary_case(const std::string& name, std::function<Tensor(const Tensor&, const Tensor&)> op,
                   std::function<double(double, double)> f, Shape sa, Shape sb, double lo = -1, double hi = 1,
                   double blo = -1, double bhi = 1) {
  OpCase c;
  c.name = name + " " + shape_str(sa) + " " + shape_str(sb);
  c.inputs = {InputSpec{sa, lo, hi}, InputSpec{sb, blo, bhi}};
  c.op = [op](const std::vector<Tensor>& in) { return op(in[0], in[1]); };
  c.reference = [f](const std::vector<Tensor>& in) { return ref::zip(ref::Array::of(in[0]), ref::Array::of(in[1]), f).tensor(); };
  c.rtol = kRtol;
  c.atol = kAtol;
  return c;
}

std::vector<OpCase> unary_cases() {
  return {
      UNARY(neg, -2, 2, ref_neg),
      UNARY(exp, -3, 3, [](double x) { return std::exp(x); }),
      UNARY(log, 0.1, 4, [](double x) { return std::log(x); }),
      UNARY(sqrt, 0.1, 4, [](double x) { return std::sqrt(x); }),
      UNARY(rsqrt, 0.1, 4, ref_rsqrt),
      UNARY(abs, -2, 2, [](double x) { return std::abs(x); }),  // kink at 0: P(draw within eps of 0) ~ 1e-6
      UNARY(relu, -2, 2, ref_relu),
      UNARY(gelu, -4, 4, ref_gelu),
      UNARY(sigmoid, -8, 8, ref_sigmoid),
      UNARY(tanh, -3, 3, [](double x) { return std::tanh(x); }),
      UNARY(softplus, -10, 10, ref_softplus),
      UNARY(sin, -3, 3, [](double x) { return std::sin(x); }),
      UNARY(cos, -3, 3, [](double x) { return std::cos(x); }),
      UNARY(square, -2, 2, ref_square),
  };
}

std::vector<OpCase> binary_cases() {
  using T = const Tensor&;
  std::vector<OpCase> cases;
  const std::vector<std::pair<Shape, Shape>> shapes = {{{3, 4}, {3, 4}}, {{3, 1, 4}, {2, 1}}, {{4}, {2, 3, 4}}, {{2, 3}, {}}};
  for (const auto& [sa, sb] : shapes) {
    cases.push_back(binary_case("add", [](T a, T b) { return a + b; }, [](double a, double b) { return a + b; }, sa, sb));
    cases.push_back(binary_case("sub", [](T a, T b) { return a - b; }, [](double a, double b) { return a - b; }, sa, sb));
    cases.push_back(binary_case("mul", [](T a, T b) { return a * b; }, [](double a, double b) { return a * b; }, sa, sb));
    cases.push_back(binary_case("div", [](T a, T b) { return a / b; }, [](double a, double b) { return a / b; }, sa, sb, -1, 1, 0.5, 2));
    cases.push_back(binary_case("pow", [](T a, T b) { return pow(a, b); }, [](double a, double b) { return std::pow(a, b); }, sa, sb, 0.5, 2, -2, 2));
    cases.push_back(binary_case("maximum", [](T a, T b) { return maximum(a, b); }, [](double a, double b) { return std::max(a, b); }, sa, sb));
    cases.push_back(binary_case("minimum", [](T a, T b) { return minimum(a, b); }, [](double a, double b) { return std::min(a, b); }, sa, sb));
  }
  return cases;
}

std::vector<OpCase> scalar_cases() {
  std::vector<OpCase> cases;
  auto one = [&](const std::string& name, std::function<Tensor(const Tensor&)> op, std::function<double(double)> f, double lo = -1, double hi = 1) {
    OpCase c;
    c.name = name;
    c.inputs = {InputSpec{{2, 5}, lo, hi}};
    c.op = [op](const std::vector<Tensor>& in) { return op(in[0]); };
    c.reference = [f](const std::vector<Tensor>& in) { return ref::map(ref::Array::of(in[0]), f).tensor(); };
    c.rtol = kRtol;
    c.atol = kAtol;
    cases.push_back(c);
  };
  one("x+1.5", [](const Tensor& x) { return x + 1.5; }, [](double x) { return x + 1.5; });
  one("x-0.25", [](const Tensor& x) { return x - 0.25; }, [](double x) { return x - 0.25; });
  one("2-x", [](const Tensor& x) { return 2.0 - x; }, [](double x) { return 2 - x; });
  one("x*3", [](const Tensor& x) { return x * 3.0; }, [](double x) { return x * 3; });
  one("x/4", [](const Tensor& x) { return x / 4.0; }, [](double x) { return x / 4; });
  one("x^2.5", [](const Tensor& x) { return pow(x, 2.5); }, [](double x) { return std::pow(x, 2.5); }, 0.2, 2);
  one("clamp (-0.5,0.3)", [](const Tensor& x) { return clamp(x, -0.5, 0.3); }, [](double x) { return std::min(std::max(x, -0.5), 0.3); });
  one("clamp (0,inf)", [](const Tensor& x) { return clamp(x, 0.05, INFINITY); }, [](double x) { return std::max(x, 0.05); });
  return cases;
}

std::vector<OpCase> where_cases() {
  OpCase c;
  c.name = "where [3,1]?[3,4]:[4]";
  // A fixed mask (no gradient) broadcast against both branches.
  c.inputs = {InputSpec{{3, 1}, 0, 1, false, from_vector({1, 0, 1}, {3, 1}, DType::u8)}, InputSpec{{3, 4}}, InputSpec{{4}}};
  c.op = [](const std::vector<Tensor>& in) { return where(in[0], in[1], in[2]); };
  c.reference = [](const std::vector<Tensor>& in) {
    const ref::Array m = ref::Array::of(in[0]), a = ref::Array::of(in[1]), b = ref::Array::of(in[2]);
    ref::Array out({3, 4});
    for (int64_t i = 0; i < 3; ++i)
      for (int64_t j = 0; j < 4; ++j) out.at({i, j}) = m.at({i, 0}) ? a.at({i, j}) : b.at({j});
    return out.tensor();
  };
  c.rtol = 0;
  c.atol = 0;  // a selection: exact
  return {c};
}

// The cases of one op out of a family's list (matched by the name's first word).
std::vector<OpCase> only(std::vector<OpCase> all, const std::string& op) {
  std::vector<OpCase> out;
  for (auto& c : all)
    if (c.name.substr(0, c.name.find(' ')) == op) out.push_back(std::move(c));
  REQUIRE_MESSAGE(!out.empty(), "no cases for " << op);
  return out;
}

}  // namespace

// One forward / gradcheck / noncontiguous triple per op.
#define UNARY_TEST(op) VIGT_OP_TEST(#op, [] { return only(unary_cases(), #op); })
#define BINARY_TEST(op) VIGT_OP_TEST(#op, [] { return only(binary_cases(), #op); })
UNARY_TEST(neg)
UNARY_TEST(exp)
UNARY_TEST(log)
UNARY_TEST(sqrt)
UNARY_TEST(rsqrt)
UNARY_TEST(abs)
UNARY_TEST(relu)
UNARY_TEST(gelu)
UNARY_TEST(sigmoid)
UNARY_TEST(tanh)
UNARY_TEST(softplus)
UNARY_TEST(sin)
UNARY_TEST(cos)
UNARY_TEST(square)
BINARY_TEST(add)
BINARY_TEST(sub)
BINARY_TEST(mul)
BINARY_TEST(div)
BINARY_TEST(pow)
BINARY_TEST(maximum)
BINARY_TEST(minimum)
VIGT_OP_TEST("clamp", [] { return only(scalar_cases(), "clamp"); })
VIGT_OP_TEST("scalar_operands", scalar_cases)
VIGT_OP_TEST("where", where_cases)

TEST_CASE("op/maximum splits the gradient on ties") {
  Tensor a = from_vector({1, 2, 3}, {3}, DType::f64).set_requires_grad(), b = from_vector({1, 5, 0}, {3}, DType::f64);
  b.set_requires_grad();
  backward(sum(maximum(a, b)));
  CHECK(to_vector(a.grad()) == std::vector<double>{0.5, 0, 1});
  CHECK(to_vector(b.grad()) == std::vector<double>{0.5, 1, 0});
}

TEST_CASE("op/binary rejects mixed dtypes and bad broadcasts") {
  CHECK_THROWS_WITH_AS(add(zeros({2}), zeros({2}, DType::f64)), doctest::Contains("dtypes differ"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(mul(zeros({2, 3}), zeros({4})), doctest::Contains("do not broadcast"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(exp(zeros({2}, DType::i64)), doctest::Contains("expected an f32 or f64 tensor, got i64"), std::invalid_argument);
}

TEST_CASE("op/softplus and sigmoid stay finite at extreme inputs") {
  Tensor x = from_vector({-1000, -50, 0, 50, 1000}, {5});
  for (double v : to_vector(softplus(x))) CHECK(std::isfinite(v));
  const auto s = to_vector(sigmoid(x));
  CHECK(s[0] == 0.0);
  CHECK(s[4] == 1.0);
  CHECK(to_vector(softplus(x))[4] == 1000.0);
}
