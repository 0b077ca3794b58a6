#include "kernels/cpu/elementwise.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <string>
#include <type_traits>

#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/elementwise_internal.h"
#include "tensor/strided_loop.h"
#include "tensor/view.h"

namespace vigt::cpu {

namespace {

template <typename T>
struct Unary {
  static T forward(UnaryOp op, T x) {
    switch (op) {
      case UnaryOp::neg: return -x;
      case UnaryOp::exp: return std::exp(x);
      case UnaryOp::log: return std::log(x);
      case UnaryOp::sqrt: return std::sqrt(x);
      case UnaryOp::rsqrt: return T(1) / std::sqrt(x);
      case UnaryOp::abs: return std::abs(x);
      case UnaryOp::relu: return x > T(0) ? x : T(0);
      case UnaryOp::gelu: return T(0.5) * x * (T(1) + std::erf(x * T(M_SQRT1_2)));
      case UnaryOp::sigmoid: return x >= T(0) ? T(1) / (T(1) + std::exp(-x)) : std::exp(x) / (T(1) + std::exp(x));
      case UnaryOp::tanh: return std::tanh(x);
      // log(1 + e^x) = max(x, 0) + log1p(e^-|x|): never overflows.
      case UnaryOp::softplus: return std::max(x, T(0)) + std::log1p(std::exp(-std::abs(x)));
      case UnaryOp::sin: return std::sin(x);
      case UnaryOp::cos: return std::cos(x);
      case UnaryOp::square: return x * x;
    }
    return x;
  }
  // dy/dx, given x and y = f(x).
  static T derivative(UnaryOp op, T x, T y) {
    switch (op) {
      case UnaryOp::neg: return T(-1);
      case UnaryOp::exp: return y;
      case UnaryOp::log: return T(1) / x;
      case UnaryOp::sqrt: return T(0.5) / y;
      case UnaryOp::rsqrt: return T(-0.5) * y * y * y;
      case UnaryOp::abs: return x > T(0) ? T(1) : (x < T(0) ? T(-1) : T(0));
      case UnaryOp::relu: return x > T(0) ? T(1) : T(0);
      // d/dx [x Phi(x)] = Phi(x) + x phi(x)
      case UnaryOp::gelu: return T(0.5) * (T(1) + std::erf(x * T(M_SQRT1_2))) + x * T(0.5 * M_2_SQRTPI * M_SQRT1_2) * std::exp(T(-0.5) * x * x);
      case UnaryOp::sigmoid: return y * (T(1) - y);
      case UnaryOp::tanh: return T(1) - y * y;
      case UnaryOp::softplus: return Unary<T>::forward(UnaryOp::sigmoid, x);
      case UnaryOp::sin: return std::cos(x);
      case UnaryOp::cos: return -std::sin(x);
      case UnaryOp::square: return T(2) * x;
    }
    return T(0);
  }
};

template <typename T>
T binary_value(BinaryOp op, T a, T b) {
  switch (op) {
    case BinaryOp::add: return a + b;
    case BinaryOp::sub: return a - b;
    case BinaryOp::mul: return a * b;
    case BinaryOp::div: return a / b;
    case BinaryOp::pow: return std::pow(a, b);
    case BinaryOp::maximum: return a > b || a != a ? a : b;  // NaN propagates
    case BinaryOp::minimum: return a < b || a != a ? a : b;
  }
  return a;
}

template <typename T>
bool compare_value(CompareOp op, T a, T b) {
  switch (op) {
    case CompareOp::eq: return a == b;
    case CompareOp::ne: return a != b;
    case CompareOp::lt: return a < b;
    case CompareOp::le: return a <= b;
    case CompareOp::gt: return a > b;
    case CompareOp::ge: return a >= b;
  }
  return false;
}

void check_same_shape(const char* op, std::initializer_list<const Tensor*> ts) {
  const Tensor& first = **ts.begin();
  for (const Tensor* t : ts)
    if (t->shape() != first.shape())
      throw std::invalid_argument(std::string(op) + ": operand shapes " + shape_str(t->shape()) + " and " + shape_str(first.shape()) + " differ (broadcast with view::expand first)");
}

// Calls f(std::integral_constant<Op, op>{}) for the run-time op, so each loop below is compiled once
// per op: the per-element switch disappears and the compiler vectorises the cheap ops (relu, add,
// mul, ...), which the generic strided loop ran one element at a time.
template <typename F>
void with_unary(UnaryOp op, F&& f) {
  using U = UnaryOp;
  switch (op) {
    case U::neg: return f(std::integral_constant<U, U::neg>{});
    case U::exp: return f(std::integral_constant<U, U::exp>{});
    case U::log: return f(std::integral_constant<U, U::log>{});
    case U::sqrt: return f(std::integral_constant<U, U::sqrt>{});
    case U::rsqrt: return f(std::integral_constant<U, U::rsqrt>{});
    case U::abs: return f(std::integral_constant<U, U::abs>{});
    case U::relu: return f(std::integral_constant<U, U::relu>{});
    case U::gelu: return f(std::integral_constant<U, U::gelu>{});
    case U::sigmoid: return f(std::integral_constant<U, U::sigmoid>{});
    case U::tanh: return f(std::integral_constant<U, U::tanh>{});
    case U::softplus: return f(std::integral_constant<U, U::softplus>{});
    case U::sin: return f(std::integral_constant<U, U::sin>{});
    case U::cos: return f(std::integral_constant<U, U::cos>{});
    case U::square: return f(std::integral_constant<U, U::square>{});
  }
}

template <typename F>
void with_binary(BinaryOp op, F&& f) {
  using B = BinaryOp;
  switch (op) {
    case B::add: return f(std::integral_constant<B, B::add>{});
    case B::sub: return f(std::integral_constant<B, B::sub>{});
    case B::mul: return f(std::integral_constant<B, B::mul>{});
    case B::div: return f(std::integral_constant<B, B::div>{});
    case B::pow: return f(std::integral_constant<B, B::pow>{});
    case B::maximum: return f(std::integral_constant<B, B::maximum>{});
    case B::minimum: return f(std::integral_constant<B, B::minimum>{});
  }
}

}  // namespace

const char* unary_name(UnaryOp op) {
  static const char* names[] = {"neg", "exp", "log", "sqrt", "rsqrt", "abs", "relu", "gelu", "sigmoid", "tanh", "softplus", "sin", "cos", "square"};
  return names[int(op)];
}

const char* binary_name(BinaryOp op) {
  static const char* names[] = {"add", "sub", "mul", "div", "pow", "maximum", "minimum"};
  return names[int(op)];
}

void unary(UnaryOp op, const Tensor& x, const Tensor& out) {
  check_same_shape(unary_name(op), {&x, &out});
  if (op == UnaryOp::gelu && x.dtype() == DType::f32 && active_isa() == Isa::avx512) {
    // Unit-stride runs through the 16-lane polynomial, anything else through libm.
    for_each_strided(out.shape(), {&out.strides(), &x.strides()}, std::tuple<float*, float*>{out.data<float>(), x.data<float>()},
                     [](auto p, int64_t n, auto s) {
                       auto [o, a] = p;
                       if (s[0] == 1 && s[1] == 1) return elementwise_detail::gelu_avx512(a, o, n);
                       for (int64_t i = 0; i < n; ++i) o[i * s[0]] = Unary<float>::forward(UnaryOp::gelu, a[i * s[1]]);
                     });
    return;
  }
  VIGT_DISPATCH_FLOATING(x.dtype(), unary_name(op), [&] {
    with_unary(op, [&](auto k) {
      for_each_strided(out.shape(), {&out.strides(), &x.strides()}, std::tuple<scalar_t*, scalar_t*>{out.data<scalar_t>(), x.data<scalar_t>()},
                       [k](auto p, int64_t n, auto s) {
                         constexpr UnaryOp Op = decltype(k)::value;
                         auto [o, a] = p;
                         if (s[0] == 1 && s[1] == 1) {
                           for (int64_t i = 0; i < n; ++i) o[i] = Unary<scalar_t>::forward(Op, a[i]);
                         } else {
                           for (int64_t i = 0; i < n; ++i) o[i * s[0]] = Unary<scalar_t>::forward(Op, a[i * s[1]]);
                         }
                       });
    });
  });
}

void unary_backward(UnaryOp op, const Tensor& grad_y, const Tensor& x, const Tensor& y, const Tensor& grad_x) {
  check_same_shape(unary_name(op), {&grad_y, &x, &y, &grad_x});
  if (op == UnaryOp::gelu && x.dtype() == DType::f32 && active_isa() == Isa::avx512) {
    for_each_strided(grad_x.shape(), {&grad_x.strides(), &grad_y.strides(), &x.strides()},
                     std::tuple<float*, float*, float*>{grad_x.data<float>(), grad_y.data<float>(), x.data<float>()},
                     [](auto p, int64_t n, auto s) {
                       auto [gx, gy, xv] = p;
                       if (s[0] == 1 && s[1] == 1 && s[2] == 1) return elementwise_detail::gelu_backward_avx512(gy, xv, gx, n);
                       for (int64_t i = 0; i < n; ++i)
                         gx[i * s[0]] = gy[i * s[1]] * Unary<float>::derivative(UnaryOp::gelu, xv[i * s[2]], 0.0f);
                     });
    return;
  }
  VIGT_DISPATCH_FLOATING(x.dtype(), unary_name(op), [&] {
    with_unary(op, [&](auto k) {
      for_each_strided(grad_x.shape(), {&grad_x.strides(), &grad_y.strides(), &x.strides(), &y.strides()},
                       std::tuple<scalar_t*, scalar_t*, scalar_t*, scalar_t*>{grad_x.data<scalar_t>(), grad_y.data<scalar_t>(), x.data<scalar_t>(), y.data<scalar_t>()},
                       [k](auto p, int64_t n, auto s) {
                         constexpr UnaryOp Op = decltype(k)::value;
                         auto [gx, gy, xv, yv] = p;
                         if (s[0] == 1 && s[1] == 1 && s[2] == 1 && s[3] == 1) {
                           for (int64_t i = 0; i < n; ++i) gx[i] = gy[i] * Unary<scalar_t>::derivative(Op, xv[i], yv[i]);
                         } else {
                           for (int64_t i = 0; i < n; ++i)
                             gx[i * s[0]] = gy[i * s[1]] * Unary<scalar_t>::derivative(Op, xv[i * s[2]], yv[i * s[3]]);
                         }
                       });
    });
  });
}

void binary(BinaryOp op, const Tensor& a, const Tensor& b, const Tensor& out) {
  check_same_shape(binary_name(op), {&a, &b, &out});
  VIGT_DISPATCH_FLOATING(out.dtype(), binary_name(op), [&] {
    with_binary(op, [&](auto k) {
      for_each_strided(out.shape(), {&out.strides(), &a.strides(), &b.strides()},
                       std::tuple<scalar_t*, scalar_t*, scalar_t*>{out.data<scalar_t>(), a.data<scalar_t>(), b.data<scalar_t>()},
                       [k](auto p, int64_t n, auto s) {
                         constexpr BinaryOp Op = decltype(k)::value;
                         auto [o, x, y] = p;
                         // Unit strides, and one operand broadcast along the run (a scalar, a bias column):
                         // their own loops, which the compiler vectorises.
                         if (s[0] == 1 && s[1] == 1 && s[2] == 1) {
                           for (int64_t i = 0; i < n; ++i) o[i] = binary_value(Op, x[i], y[i]);
                         } else if (s[0] == 1 && s[1] == 1 && s[2] == 0) {
                           const scalar_t c = y[0];
                           for (int64_t i = 0; i < n; ++i) o[i] = binary_value(Op, x[i], c);
                         } else if (s[0] == 1 && s[1] == 0 && s[2] == 1) {
                           const scalar_t c = x[0];
                           for (int64_t i = 0; i < n; ++i) o[i] = binary_value(Op, c, y[i]);
                         } else {
                           for (int64_t i = 0; i < n; ++i) o[i * s[0]] = binary_value(Op, x[i * s[1]], y[i * s[2]]);
                         }
                       });
    });
  });
}

void compare(CompareOp op, const Tensor& a, const Tensor& b, const Tensor& out) {
  check_same_shape("compare", {&a, &b, &out});
  if (a.dtype() != b.dtype()) throw std::invalid_argument("compare: operands of different dtypes");
  VIGT_DISPATCH_ALL(a.dtype(), "compare", [&] {
    using In = scalar_t;
    VIGT_DISPATCH_ALL(out.dtype(), "compare", [&] {
      for_each_strided(out.shape(), {&out.strides(), &a.strides(), &b.strides()},
                       std::tuple<scalar_t*, In*, In*>{out.data<scalar_t>(), a.data<In>(), b.data<In>()},
                       [op](auto p, int64_t n, auto s) {
                         auto [o, x, y] = p;
                         for (int64_t i = 0; i < n; ++i) o[i * s[0]] = scalar_t(compare_value(op, x[i * s[1]], y[i * s[2]]));
                       });
    });
  });
}

void clamp(const Tensor& x, double lo, double hi, const Tensor& out) {
  check_same_shape("clamp", {&x, &out});
  VIGT_DISPATCH_FLOATING(x.dtype(), "clamp", [&] {
    const scalar_t l = scalar_t(lo), h = scalar_t(hi);
    for_each_strided(out.shape(), {&out.strides(), &x.strides()}, std::tuple<scalar_t*, scalar_t*>{out.data<scalar_t>(), x.data<scalar_t>()},
                     [l, h](auto p, int64_t n, auto s) {
                       auto [o, a] = p;
                       for (int64_t i = 0; i < n; ++i) {
                         const scalar_t v = a[i * s[1]];
                         o[i * s[0]] = v < l ? l : (v > h ? h : v);  // NaN stays NaN
                       }
                     });
  });
}

void clamp_backward(const Tensor& grad_y, const Tensor& x, double lo, double hi, const Tensor& grad_x) {
  check_same_shape("clamp", {&grad_y, &x, &grad_x});
  VIGT_DISPATCH_FLOATING(x.dtype(), "clamp", [&] {
    const scalar_t l = scalar_t(lo), h = scalar_t(hi);
    for_each_strided(grad_x.shape(), {&grad_x.strides(), &grad_y.strides(), &x.strides()},
                     std::tuple<scalar_t*, scalar_t*, scalar_t*>{grad_x.data<scalar_t>(), grad_y.data<scalar_t>(), x.data<scalar_t>()},
                     [l, h](auto p, int64_t n, auto s) {
                       auto [gx, gy, a] = p;
                       for (int64_t i = 0; i < n; ++i) {
                         const scalar_t v = a[i * s[2]];
                         gx[i * s[0]] = (v >= l && v <= h) ? gy[i * s[1]] : scalar_t(0);
                       }
                     });
  });
}

void where(const Tensor& cond, const Tensor& a, const Tensor& b, const Tensor& out) {
  check_same_shape("where", {&cond, &a, &b, &out});
  Tensor c = cond.dtype() == DType::u8 ? cond : Tensor();
  if (!c.defined()) {  // any dtype: nonzero = true
    c = empty(cond.shape(), DType::u8);
    Tensor zero = view::expand(zeros({}, cond.dtype()), cond.shape());
    compare(CompareOp::ne, cond, zero, c);
  }
  VIGT_DISPATCH_ALL(out.dtype(), "where", [&] {
    for_each_strided(out.shape(), {&out.strides(), &c.strides(), &a.strides(), &b.strides()},
                     std::tuple<scalar_t*, uint8_t*, scalar_t*, scalar_t*>{out.data<scalar_t>(), c.data<uint8_t>(), a.data<scalar_t>(), b.data<scalar_t>()},
                     [](auto p, int64_t n, auto s) {
                       auto [o, m, x, y] = p;
                       for (int64_t i = 0; i < n; ++i) o[i * s[0]] = m[i * s[1]] ? x[i * s[2]] : y[i * s[3]];
                     });
  });
}

void axpby(double alpha, const Tensor& a, double beta, const Tensor& b, const Tensor& out) {
  check_same_shape("axpby", {&a, &b, &out});
  VIGT_DISPATCH_FLOATING(out.dtype(), "axpby", [&] {
    const scalar_t al = scalar_t(alpha), be = scalar_t(beta);
    for_each_strided(out.shape(), {&out.strides(), &a.strides(), &b.strides()},
                     std::tuple<scalar_t*, scalar_t*, scalar_t*>{out.data<scalar_t>(), a.data<scalar_t>(), b.data<scalar_t>()},
                     [al, be](auto p, int64_t n, auto s) {
                       auto [o, x, y] = p;
                       for (int64_t i = 0; i < n; ++i) o[i * s[0]] = al * x[i * s[1]] + be * y[i * s[2]];
                     });
  });
}

namespace {

// Columns [j0, j1) of column_sums; the portable loop and the SIMD one add the same double values (a
// product of two floats is exact in double) in the same row order, so they agree bitwise.
template <typename T>
void column_block(int64_t rows, int64_t j0, int64_t j1, const T* a, int64_t lda, const T* b, int64_t ldb, T* out) {
  if constexpr (std::is_same_v<T, float>) {
    if (active_isa() == Isa::avx512) return elementwise_detail::column_sums_avx512(rows, j0, j1, a, lda, b, ldb, out);
  }
  double acc[64] = {};
  for (int64_t i = 0; i < rows; ++i) {
    const T* ar = a + i * lda;
    if (b) {
      const T* br = b + i * ldb;
      for (int64_t j = j0; j < j1; ++j) acc[j - j0] += double(ar[j]) * double(br[j]);
    } else {
      for (int64_t j = j0; j < j1; ++j) acc[j - j0] += double(ar[j]);
    }
  }
  for (int64_t j = j0; j < j1; ++j) out[j] = T(acc[j - j0]);
}

template <typename T>
void column_sums_typed(int64_t rows, int64_t cols, const T* a, int64_t lda, const T* b, int64_t ldb, T* out) {
  // Column blocks of 64 (the SIMD pass width) are the unit of work: whole columns per thread.
  const int64_t blocks = (cols + 63) / 64;
  if (rows * cols >= kParallelGrain && blocks > 1 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (int64_t blk = 0; blk < blocks; ++blk) column_block(rows, blk * 64, std::min(cols, blk * 64 + 64), a, lda, b, ldb, out);
  } else {
    for (int64_t blk = 0; blk < blocks; ++blk) column_block(rows, blk * 64, std::min(cols, blk * 64 + 64), a, lda, b, ldb, out);
  }
}

}  // namespace

bool column_sums_supported(const Tensor& a, const Tensor& b) {
  auto ok = [&](const Tensor& t) { return t.dim() == 2 && (t.strides()[1] == 1 || t.shape()[1] == 1) && t.shape() == a.shape() && t.dtype() == a.dtype(); };
  return (a.dtype() == DType::f32 || a.dtype() == DType::f64) && ok(a) && (!b.defined() || ok(b));
}

void column_sums(const Tensor& a, const Tensor& b, const Tensor& out) {
  if (!column_sums_supported(a, b))
    throw std::invalid_argument("kernels/cpu/elementwise.cpp: column_sums needs 2-D operands of one shape and dtype with unit column stride, got " +
                                shape_str(a.shape()) + (b.defined() ? " and " + shape_str(b.shape()) : std::string()));
  const int64_t rows = a.shape()[0], cols = a.shape()[1];
  if (out.dim() != 1 || out.shape()[0] != cols || out.dtype() != a.dtype() || (cols > 1 && out.strides()[0] != 1))
    throw std::invalid_argument("kernels/cpu/elementwise.cpp: column_sums output must be a contiguous [" + std::to_string(cols) + "], got " + shape_str(out.shape()));
  if (cols == 0) return;
  const int64_t lda = a.strides()[0], ldb = b.defined() ? b.strides()[0] : 0;
  VIGT_DISPATCH_FLOATING(a.dtype(), "column_sums", [&] {
    column_sums_typed<scalar_t>(rows, cols, a.data<scalar_t>(), lda, b.defined() ? b.data<scalar_t>() : nullptr, ldb, out.data<scalar_t>());
  });
}

}  // namespace vigt::cpu
