// Layer norm kernels; the formulas and the determinism argument are in layer_norm.h.
// Derivation: docs/derivations/layer_norm.md
#include "kernels/cpu/layer_norm.h"

#include <algorithm>
#include <cmath>
#include <type_traits>

#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/layer_norm_internal.h"
#include "kernels/cpu/row_loop.h"

namespace vigt::cpu {

namespace {

[[noreturn]] void fail(const std::string& what) { throw std::invalid_argument("kernels/cpu/layer_norm.cpp: " + what); }

void check_vector(const Tensor& t, int64_t c, DType dtype, const char* what) {
  if (!t.defined()) return;
  if (t.dim() != 1 || t.shape()[0] != c) fail(std::string(what) + " has shape " + shape_str(t.shape()) + ", expected [" + std::to_string(c) + "]");
  if (t.dtype() != dtype) fail(std::string(what) + " dtype differs from x");
}

void check_stats(const Tensor& x, const Tensor& mean, const Tensor& rstd) {
  const Shape rows(x.shape().begin(), x.shape().end() - 1);
  for (const Tensor* t : {&mean, &rstd}) {
    if (t->shape() != rows || !t->is_contiguous() || t->dtype() != x.dtype())
      fail("mean/rstd must be contiguous " + shape_str(rows) + " tensors of x's dtype, got " + shape_str(t->shape()));
  }
}

template <typename T>
void forward_typed(const Tensor& x, const Tensor& w, const Tensor& b, double eps, const Tensor& y, const Tensor& mean, const Tensor& rstd) {
  const int64_t nd = x.dim();
  const auto plan = make_row_plan<2>(x.shape(), nd - 1, {&x.strides(), &y.strides()}, "layer_norm");
  const int64_t n = plan.len, sx = plan.step[0], sy = plan.step[1];
  const T* xp = x.data<T>();
  T* yp = y.data<T>();
  T* mp = mean.data<T>();
  T* rp = rstd.data<T>();
  const T* wp = w.defined() ? w.data<T>() : nullptr;
  const T* bp = b.defined() ? b.data<T>() : nullptr;
  const int64_t sw = w.defined() ? w.strides()[0] : 0, sb = b.defined() ? b.strides()[0] : 0;
  bool simd = false;
  if constexpr (std::is_same_v<T, float>)
    simd = active_isa() == Isa::avx512 && sx == 1 && sy == 1 && (!wp || sw == 1) && (!bp || sb == 1);
  parallel_rows(plan.rows, n, [&](int64_t r) {
    const auto off = plan.offsets(r);
    const T* xr = xp + off[0];
    T* yr = yp + off[1];
    if constexpr (std::is_same_v<T, float>) {
      if (simd) return layer_norm_detail::forward_row_avx512(xr, n, wp, bp, eps, yr, mp + r, rp + r);
    }
    double s = 0;
    for (int64_t i = 0; i < n; ++i) s += double(xr[i * sx]);
    const double mu = s / double(n);
    double ss = 0;
    for (int64_t i = 0; i < n; ++i) {
      const double d = double(xr[i * sx]) - mu;
      ss += d * d;
    }
    const double rs = 1.0 / std::sqrt(ss / double(n) + eps);
    mp[r] = T(mu);
    rp[r] = T(rs);
    const T mu_t = T(mu), rs_t = T(rs);
    for (int64_t i = 0; i < n; ++i) {
      T v = (xr[i * sx] - mu_t) * rs_t;
      if (wp) v *= wp[i * sw];
      if (bp) v += bp[i * sb];
      yr[i * sy] = v;
    }
  });
}

template <typename T>
void backward_typed(const Tensor& g, const Tensor& x, const Tensor& w, const Tensor& mean, const Tensor& rstd, const Tensor& gx,
                    const Tensor& gw, const Tensor& gb) {
  const int64_t nd = x.dim();
  const auto plan = make_row_plan<3>(x.shape(), nd - 1, {&g.strides(), &x.strides(), &gx.strides()}, "layer_norm_backward");
  const int64_t n = plan.len, sg = plan.step[0], sx = plan.step[1], sgx = plan.step[2];
  const T* gp = g.data<T>();
  const T* xp = x.data<T>();
  T* gxp = gx.data<T>();
  const T* mp = mean.data<T>();
  const T* rp = rstd.data<T>();
  const T* wp = w.defined() ? w.data<T>() : nullptr;
  const int64_t sw = w.defined() ? w.strides()[0] : 0;

  bool simd = false;
  if constexpr (std::is_same_v<T, float>) simd = active_isa() == Isa::avx512 && sg == 1 && sx == 1 && sgx == 1 && (!wp || sw == 1);

  // Pass 1: dx, one row per iteration.
  parallel_rows(plan.rows, n, [&](int64_t r) {
    const auto off = plan.offsets(r);
    const T* gr = gp + off[0];
    const T* xr = xp + off[1];
    T* gxr = gxp + off[2];
    const T mu = mp[r], rs = rp[r];
    if constexpr (std::is_same_v<T, float>) {
      if (simd) return layer_norm_detail::backward_row_avx512(gr, xr, n, wp, mu, rs, gxr);
    }
    double sum_d = 0, sum_dx = 0;
    for (int64_t i = 0; i < n; ++i) {
      const T xhat = (xr[i * sx] - mu) * rs;
      const T d = wp ? gr[i * sg] * wp[i * sw] : gr[i * sg];
      sum_d += double(d);
      sum_dx += double(d) * double(xhat);
    }
    const T mean_d = T(sum_d / double(n)), mean_dx = T(sum_dx / double(n));
    for (int64_t i = 0; i < n; ++i) {
      const T xhat = (xr[i * sx] - mu) * rs;
      const T d = wp ? gr[i * sg] * wp[i * sw] : gr[i * sg];
      gxr[i * sgx] = rs * (d - mean_d - xhat * mean_dx);
    }
  });

  // Pass 2: dw, db, one block of columns per iteration, each column summed over rows in order.
  if (!gw.defined() && !gb.defined()) return;
  constexpr int64_t kBlock = 64;
  T* gwp = gw.defined() ? gw.data<T>() : nullptr;
  T* gbp = gb.defined() ? gb.data<T>() : nullptr;
  const int64_t sgw = gw.defined() ? gw.strides()[0] : 0, sgb = gb.defined() ? gb.strides()[0] : 0;
  const int64_t blocks = (n + kBlock - 1) / kBlock;
  // The SIMD column pass needs rows at a fixed distance (one outer dim, or dims that merge into one).
  int64_t ldg = 0, ldx = 0;
  bool simd_cols = false;
  if constexpr (std::is_same_v<T, float>) {
    if (simd && (!gwp || sgw == 1) && (!gbp || sgb == 1) && plan.rows > 1) {
      const auto o1 = plan.offsets(1);
      ldg = o1[0], ldx = o1[1];
      simd_cols = true;
      for (int64_t r = 2; r < plan.rows && simd_cols; ++r) {
        const auto o = plan.offsets(r);
        simd_cols = o[0] == r * ldg && o[1] == r * ldx;
      }
    }
  }
  parallel_rows(blocks, plan.rows * kBlock, [&](int64_t blk) {
    const int64_t c0 = blk * kBlock, c1 = std::min(n, c0 + kBlock);
    if constexpr (std::is_same_v<T, float>) {
      if (simd_cols) return layer_norm_detail::weight_grads_avx512(plan.rows, c0, c1, gp, ldg, xp, ldx, mp, rp, gwp, gbp);
    }
    double acc_w[kBlock] = {}, acc_b[kBlock] = {};
    for (int64_t r = 0; r < plan.rows; ++r) {
      const auto off = plan.offsets(r);
      const T* gr = gp + off[0];
      const T* xr = xp + off[1];
      const T mu = mp[r], rs = rp[r];
      for (int64_t c = c0; c < c1; ++c) {
        const T gv = gr[c * sg];
        acc_w[c - c0] += double(gv) * double((xr[c * sx] - mu) * rs);
        acc_b[c - c0] += double(gv);
      }
    }
    for (int64_t c = c0; c < c1; ++c) {
      if (gwp) gwp[c * sgw] = T(acc_w[c - c0]);
      if (gbp) gbp[c * sgb] = T(acc_b[c - c0]);
    }
  });
}

}  // namespace

void layer_norm_forward(const Tensor& x, const Tensor& weight, const Tensor& bias, double eps, const Tensor& y,
                        const Tensor& mean, const Tensor& rstd) {
  if (x.dim() < 1) fail("layer_norm: x must have at least one dim");
  const int64_t c = x.shape().back();
  if (c == 0) fail("layer_norm: the normalized dim has size 0");
  if (y.shape() != x.shape() || y.dtype() != x.dtype()) fail("layer_norm: y must match x's shape and dtype");
  check_vector(weight, c, x.dtype(), "weight");
  check_vector(bias, c, x.dtype(), "bias");
  check_stats(x, mean, rstd);
  VIGT_DISPATCH_FLOATING(x.dtype(), "layer_norm", [&] { forward_typed<scalar_t>(x, weight, bias, eps, y, mean, rstd); });
}

void layer_norm_backward(const Tensor& grad_y, const Tensor& x, const Tensor& weight, const Tensor& mean,
                         const Tensor& rstd, const Tensor& grad_x, const Tensor& grad_weight, const Tensor& grad_bias) {
  if (x.dim() < 1 || x.shape().back() == 0) fail("layer_norm_backward: bad x shape " + shape_str(x.shape()));
  const int64_t c = x.shape().back();
  if (grad_y.shape() != x.shape() || grad_x.shape() != x.shape()) fail("layer_norm_backward: grad_y and grad_x must have x's shape " + shape_str(x.shape()));
  if (grad_y.dtype() != x.dtype() || grad_x.dtype() != x.dtype()) fail("layer_norm_backward: dtypes differ");
  check_vector(weight, c, x.dtype(), "weight");
  check_vector(grad_weight, c, x.dtype(), "grad_weight");
  check_vector(grad_bias, c, x.dtype(), "grad_bias");
  check_stats(x, mean, rstd);
  VIGT_DISPATCH_FLOATING(x.dtype(), "layer_norm_backward", [&] { backward_typed<scalar_t>(grad_y, x, weight, mean, rstd, grad_x, grad_weight, grad_bias); });
}

}  // namespace vigt::cpu
