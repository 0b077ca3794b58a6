// Softmax / log-softmax kernels: one row along `dim` per iteration, rows split over threads.
// See softmax.h for the formulas.
// Derivation: docs/derivations/softmax.md
#include "kernels/cpu/softmax.h"

#include <cmath>
#include <limits>

#include "kernels/cpu/row_loop.h"

namespace vigt::cpu {

namespace {

void check_shapes(const char* op, const Tensor& a, const Tensor& b, int64_t dim) {
  if (a.shape() != b.shape())
    throw std::invalid_argument(std::string("kernels/cpu/softmax.cpp: ") + op + ": shapes " + shape_str(a.shape()) + " and " + shape_str(b.shape()) + " differ");
  if (a.dtype() != b.dtype())
    throw std::invalid_argument(std::string("kernels/cpu/softmax.cpp: ") + op + ": dtypes differ");
  if (dim < 0 || dim >= std::max<int64_t>(a.dim(), 1))
    throw std::invalid_argument(std::string("kernels/cpu/softmax.cpp: ") + op + ": dim " + std::to_string(dim) + " out of range for " + shape_str(a.shape()));
}

template <typename T>
void forward_typed(const Tensor& x, int64_t dim, const Tensor& y, bool log_form) {
  const auto plan = make_row_plan<2>(x.shape(), dim, {&x.strides(), &y.strides()}, log_form ? "log_softmax" : "softmax");
  const T* xp = x.data<T>();
  T* yp = y.data<T>();
  const int64_t n = plan.len, sx = plan.step[0], sy = plan.step[1];
  parallel_rows(plan.rows, n, [&](int64_t r) {
    const auto off = plan.offsets(r);
    const T* xr = xp + off[0];
    T* yr = yp + off[1];
    T m = -std::numeric_limits<T>::infinity();
    bool nan = false;
    for (int64_t i = 0; i < n; ++i) {
      const T v = xr[i * sx];
      nan = nan || v != v;
      m = v > m ? v : m;
    }
    if (nan) {
      for (int64_t i = 0; i < n; ++i) yr[i * sy] = std::numeric_limits<T>::quiet_NaN();
      return;
    }
    double s = 0;
    if (log_form) {
      for (int64_t i = 0; i < n; ++i) s += double(std::exp(xr[i * sx] - m));
      const T log_s = T(std::log(s));
      for (int64_t i = 0; i < n; ++i) yr[i * sy] = (xr[i * sx] - m) - log_s;
    } else {
      for (int64_t i = 0; i < n; ++i) {
        const T e = std::exp(xr[i * sx] - m);
        yr[i * sy] = e;
        s += double(e);
      }
      const T inv = T(1.0 / s);
      for (int64_t i = 0; i < n; ++i) yr[i * sy] *= inv;
    }
  });
}

template <typename T>
void backward_typed(const Tensor& g, const Tensor& y, int64_t dim, const Tensor& gx, bool log_form) {
  const auto plan = make_row_plan<3>(y.shape(), dim, {&g.strides(), &y.strides(), &gx.strides()}, log_form ? "log_softmax_backward" : "softmax_backward");
  const T* gp = g.data<T>();
  const T* yp = y.data<T>();
  T* gxp = gx.data<T>();
  const int64_t n = plan.len, sg = plan.step[0], sy = plan.step[1], sgx = plan.step[2];
  parallel_rows(plan.rows, n, [&](int64_t r) {
    const auto off = plan.offsets(r);
    const T* gr = gp + off[0];
    const T* yr = yp + off[1];
    T* gxr = gxp + off[2];
    double acc = 0;
    if (log_form) {
      for (int64_t i = 0; i < n; ++i) acc += double(gr[i * sg]);
      const T sum_g = T(acc);
      for (int64_t i = 0; i < n; ++i) gxr[i * sgx] = gr[i * sg] - std::exp(yr[i * sy]) * sum_g;
    } else {
      for (int64_t i = 0; i < n; ++i) acc += double(gr[i * sg]) * double(yr[i * sy]);
      const T dot = T(acc);
      for (int64_t i = 0; i < n; ++i) gxr[i * sgx] = yr[i * sy] * (gr[i * sg] - dot);
    }
  });
}

}  // namespace

void softmax_forward(const Tensor& x, int64_t dim, const Tensor& y) {
  check_shapes("softmax", x, y, dim);
  VIGT_DISPATCH_FLOATING(x.dtype(), "softmax", [&] { forward_typed<scalar_t>(x, dim, y, false); });
}

void log_softmax_forward(const Tensor& x, int64_t dim, const Tensor& y) {
  check_shapes("log_softmax", x, y, dim);
  VIGT_DISPATCH_FLOATING(x.dtype(), "log_softmax", [&] { forward_typed<scalar_t>(x, dim, y, true); });
}

void softmax_backward(const Tensor& grad_y, const Tensor& y, int64_t dim, const Tensor& grad_x) {
  check_shapes("softmax_backward", grad_y, y, dim);
  check_shapes("softmax_backward", grad_x, y, dim);
  VIGT_DISPATCH_FLOATING(y.dtype(), "softmax_backward", [&] { backward_typed<scalar_t>(grad_y, y, dim, grad_x, false); });
}

void log_softmax_backward(const Tensor& grad_y, const Tensor& y, int64_t dim, const Tensor& grad_x) {
  check_shapes("log_softmax_backward", grad_y, y, dim);
  check_shapes("log_softmax_backward", grad_x, y, dim);
  VIGT_DISPATCH_FLOATING(y.dtype(), "log_softmax_backward", [&] { backward_typed<scalar_t>(grad_y, y, dim, grad_x, true); });
}

}  // namespace vigt::cpu
