// Elementwise CUDA kernels. Forward formula and derivative of each op sit side by side, written
// as in kernels/cpu/elementwise.cpp (same branches for sigmoid and softplus, same NaN rules), so
// CPU and GPU agree to the last few ulps of the math library (CUDA's are within 1-2 ulp, as glibc's).
//
// One generic strided launch per call (kernels/cuda/launch.cuh): the op is a run-time switch
// inside the kernel (uniform across the grid, so it costs a branch, not divergence), which keeps
// one instantiation per dtype instead of one per (op, dtype).
#include "kernels/cuda/elementwise.h"
#include "kernels/cuda/launch.cuh"

namespace vigt::cuda {

namespace {

using detail::launch_strided;

constexpr double kSqrt1_2 = 0.70710678118654752440;
constexpr double kInvSqrt2Pi = 0.39894228040143267794;  // 1 / sqrt(2 pi)

template <typename T>
__device__ __forceinline__ T unary_forward(UnaryOp op, T x) {
  switch (op) {
    case UnaryOp::neg: return -x;
    case UnaryOp::exp: return exp(x);
    case UnaryOp::log: return log(x);
    case UnaryOp::sqrt: return sqrt(x);
    case UnaryOp::rsqrt: return T(1) / sqrt(x);
    case UnaryOp::abs: return fabs(x);
    case UnaryOp::relu: return x > T(0) ? x : T(0);
    case UnaryOp::gelu: return T(0.5) * x * (T(1) + erf(x * T(kSqrt1_2)));
    case UnaryOp::sigmoid: return x >= T(0) ? T(1) / (T(1) + exp(-x)) : exp(x) / (T(1) + exp(x));
    case UnaryOp::tanh: return tanh(x);
    case UnaryOp::softplus: return (x > T(0) ? x : T(0)) + log1p(exp(-fabs(x)));
    case UnaryOp::sin: return sin(x);
    case UnaryOp::cos: return cos(x);
    case UnaryOp::square: return x * x;
  }
  return x;
}

// dy/dx, given x and y = f(x).
template <typename T>
__device__ __forceinline__ T unary_derivative(UnaryOp op, T x, T y) {
  switch (op) {
    case UnaryOp::neg: return T(-1);
    case UnaryOp::exp: return y;
    case UnaryOp::log: return T(1) / x;
    case UnaryOp::sqrt: return T(0.5) / y;
    case UnaryOp::rsqrt: return T(-0.5) * y * y * y;
    case UnaryOp::abs: return x > T(0) ? T(1) : (x < T(0) ? T(-1) : T(0));
    case UnaryOp::relu: return x > T(0) ? T(1) : T(0);
    case UnaryOp::gelu: return T(0.5) * (T(1) + erf(x * T(kSqrt1_2))) + x * T(kInvSqrt2Pi) * exp(T(-0.5) * x * x);
    case UnaryOp::sigmoid: return y * (T(1) - y);
    case UnaryOp::tanh: return T(1) - y * y;
    case UnaryOp::softplus: return unary_forward(UnaryOp::sigmoid, x);
    case UnaryOp::sin: return cos(x);
    case UnaryOp::cos: return -sin(x);
    case UnaryOp::square: return T(2) * x;
  }
  return T(0);
}

template <typename T>
__device__ __forceinline__ T binary_value(BinaryOp op, T a, T b) {
  switch (op) {
    case BinaryOp::add: return a + b;
    case BinaryOp::sub: return a - b;
    case BinaryOp::mul: return a * b;
    case BinaryOp::div: return a / b;
    case BinaryOp::pow: return pow(a, b);
    case BinaryOp::maximum: return a > b || a != a ? a : b;  // NaN propagates
    case BinaryOp::minimum: return a < b || a != a ? a : b;
  }
  return a;
}

template <typename T>
__device__ __forceinline__ bool compare_value(CompareOp op, T a, T b) {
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
  for (const Tensor* t : ts) {
    if (t->shape() != first.shape())
      throw std::invalid_argument(std::string("kernels/cuda/elementwise.cu: ") + op + ": operand shapes " + shape_str(t->shape()) + " and " +
                                  shape_str(first.shape()) + " differ (broadcast with view::expand first)");
    if (t->device() != Device::cuda) throw std::invalid_argument(std::string("kernels/cuda/elementwise.cu: ") + op + ": every operand must be a cuda tensor");
  }
}

// Every arithmetic dtype (compare, where).
#define VIGT_CUDA_DISPATCH_ALL(dtype, op_name, ...)                                              \
  [&] {                                                                                          \
    switch (dtype) {                                                                             \
      case ::vigt::DType::f32: { using scalar_t = float; return __VA_ARGS__(); }                 \
      case ::vigt::DType::f64: { using scalar_t = double; return __VA_ARGS__(); }                \
      case ::vigt::DType::i32: { using scalar_t = int32_t; return __VA_ARGS__(); }               \
      case ::vigt::DType::i64: { using scalar_t = int64_t; return __VA_ARGS__(); }               \
      case ::vigt::DType::u8: { using scalar_t = uint8_t; return __VA_ARGS__(); }                \
      default:                                                                                   \
        throw std::invalid_argument(std::string("kernels/cuda/elementwise.cu: ") + (op_name) +   \
                                    ": unsupported dtype " + ::vigt::dtype_name(dtype));         \
    }                                                                                            \
  }()

}  // namespace

void unary(UnaryOp op, const Tensor& x, const Tensor& out) {
  check_same_shape(cpu::unary_name(op), {&x, &out});
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), cpu::unary_name(op), [&] {
    scalar_t* o = out.data<scalar_t>();
    const scalar_t* a = x.data<scalar_t>();
    launch_strided<2>(out.shape(), {&out.strides(), &x.strides()}, cpu::unary_name(op),
                      [o, a, op] __device__(const int64_t(&off)[2]) { o[off[0]] = unary_forward(op, a[off[1]]); });
  });
}

void unary_backward(UnaryOp op, const Tensor& grad_y, const Tensor& x, const Tensor& y, const Tensor& grad_x) {
  check_same_shape(cpu::unary_name(op), {&grad_y, &x, &y, &grad_x});
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), cpu::unary_name(op), [&] {
    scalar_t* gx = grad_x.data<scalar_t>();
    const scalar_t* gy = grad_y.data<scalar_t>();
    const scalar_t* xv = x.data<scalar_t>();
    const scalar_t* yv = y.data<scalar_t>();
    launch_strided<4>(grad_x.shape(), {&grad_x.strides(), &grad_y.strides(), &x.strides(), &y.strides()}, cpu::unary_name(op),
                      [gx, gy, xv, yv, op] __device__(const int64_t(&off)[4]) {
                        gx[off[0]] = gy[off[1]] * unary_derivative(op, xv[off[2]], yv[off[3]]);
                      });
  });
}

void binary(BinaryOp op, const Tensor& a, const Tensor& b, const Tensor& out) {
  check_same_shape(cpu::binary_name(op), {&a, &b, &out});
  VIGT_CUDA_DISPATCH_FLOATING(out.dtype(), cpu::binary_name(op), [&] {
    scalar_t* o = out.data<scalar_t>();
    const scalar_t* x = a.data<scalar_t>();
    const scalar_t* y = b.data<scalar_t>();
    launch_strided<3>(out.shape(), {&out.strides(), &a.strides(), &b.strides()}, cpu::binary_name(op),
                      [o, x, y, op] __device__(const int64_t(&off)[3]) { o[off[0]] = binary_value(op, x[off[1]], y[off[2]]); });
  });
}

void compare(CompareOp op, const Tensor& a, const Tensor& b, const Tensor& out) {
  check_same_shape("compare", {&a, &b, &out});
  if (a.dtype() != b.dtype()) throw std::invalid_argument("kernels/cuda/elementwise.cu: compare: operands of different dtypes");
  VIGT_CUDA_DISPATCH_ALL(a.dtype(), "compare", [&] {
    using In = scalar_t;
    const In* x = a.data<In>();
    const In* y = b.data<In>();
    VIGT_CUDA_DISPATCH_ALL(out.dtype(), "compare", [&] {
      scalar_t* o = out.data<scalar_t>();
      launch_strided<3>(out.shape(), {&out.strides(), &a.strides(), &b.strides()}, "compare",
                        [o, x, y, op] __device__(const int64_t(&off)[3]) { o[off[0]] = scalar_t(compare_value(op, x[off[1]], y[off[2]])); });
    });
  });
}

void clamp(const Tensor& x, double lo, double hi, const Tensor& out) {
  check_same_shape("clamp", {&x, &out});
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), "clamp", [&] {
    const scalar_t l = scalar_t(lo), h = scalar_t(hi);
    scalar_t* o = out.data<scalar_t>();
    const scalar_t* a = x.data<scalar_t>();
    launch_strided<2>(out.shape(), {&out.strides(), &x.strides()}, "clamp", [o, a, l, h] __device__(const int64_t(&off)[2]) {
      const scalar_t v = a[off[1]];
      o[off[0]] = v < l ? l : (v > h ? h : v);  // NaN stays NaN
    });
  });
}

void clamp_backward(const Tensor& grad_y, const Tensor& x, double lo, double hi, const Tensor& grad_x) {
  check_same_shape("clamp", {&grad_y, &x, &grad_x});
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), "clamp", [&] {
    const scalar_t l = scalar_t(lo), h = scalar_t(hi);
    scalar_t* gx = grad_x.data<scalar_t>();
    const scalar_t* gy = grad_y.data<scalar_t>();
    const scalar_t* a = x.data<scalar_t>();
    launch_strided<3>(grad_x.shape(), {&grad_x.strides(), &grad_y.strides(), &x.strides()}, "clamp_backward",
                      [gx, gy, a, l, h] __device__(const int64_t(&off)[3]) {
                        const scalar_t v = a[off[2]];
                        gx[off[0]] = (v >= l && v <= h) ? gy[off[1]] : scalar_t(0);
                      });
  });
}

void where(const Tensor& cond, const Tensor& a, const Tensor& b, const Tensor& out) {
  check_same_shape("where", {&cond, &a, &b, &out});
  VIGT_CUDA_DISPATCH_ALL(cond.dtype(), "where", [&] {
    using C = scalar_t;
    const C* m = cond.data<C>();
    VIGT_CUDA_DISPATCH_ALL(out.dtype(), "where", [&] {
      scalar_t* o = out.data<scalar_t>();
      const scalar_t* x = a.data<scalar_t>();
      const scalar_t* y = b.data<scalar_t>();
      launch_strided<4>(out.shape(), {&out.strides(), &cond.strides(), &a.strides(), &b.strides()}, "where",
                        [o, m, x, y] __device__(const int64_t(&off)[4]) { o[off[0]] = m[off[1]] != C(0) ? x[off[2]] : y[off[3]]; });
    });
  });
}

void axpby(double alpha, const Tensor& a, double beta, const Tensor& b, const Tensor& out) {
  check_same_shape("axpby", {&a, &b, &out});
  VIGT_CUDA_DISPATCH_FLOATING(out.dtype(), "axpby", [&] {
    const scalar_t al = scalar_t(alpha), be = scalar_t(beta);
    scalar_t* o = out.data<scalar_t>();
    const scalar_t* x = a.data<scalar_t>();
    const scalar_t* y = b.data<scalar_t>();
    launch_strided<3>(out.shape(), {&out.strides(), &a.strides(), &b.strides()}, "axpby",
                      [o, x, y, al, be] __device__(const int64_t(&off)[3]) { o[off[0]] = al * x[off[1]] + be * y[off[2]]; });
  });
}

void divide_(const Tensor& t, double divisor) {
  check_same_shape("divide_", {&t});
  VIGT_CUDA_DISPATCH_FLOATING(t.dtype(), "divide_", [&] {
    scalar_t* p = t.data<scalar_t>();
    launch_strided<1>(t.shape(), {&t.strides()}, "divide_",
                      [p, divisor] __device__(const int64_t(&off)[1]) { p[off[0]] = scalar_t(double(p[off[0]]) / divisor); });
  });
}

}  // namespace vigt::cuda
