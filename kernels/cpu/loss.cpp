// Loss kernels; formulas in loss.h. Elementwise, so for_each_strided's split over threads is exact.
// Derivation: docs/derivations/bce_with_logits.md
#include "kernels/cpu/loss.h"

#include <cmath>

#include "tensor/strided_loop.h"

namespace vigt::cpu {

namespace {

void check(const char* op, const Tensor& a, const Tensor& b, const Tensor& c) {
  if (a.shape() != b.shape() || a.shape() != c.shape())
    throw std::invalid_argument(std::string("kernels/cpu/loss.cpp: ") + op + ": shapes " + shape_str(a.shape()) + ", " + shape_str(b.shape()) + ", " +
                                shape_str(c.shape()) + " differ");
  if (a.dtype() != b.dtype() || a.dtype() != c.dtype()) throw std::invalid_argument(std::string("kernels/cpu/loss.cpp: ") + op + ": dtypes differ");
}

template <typename T>
T stable_sigmoid(T x) {
  // exp of a non-positive number only: no overflow, and no 1 - (tiny) cancellation for x << 0.
  return x >= T(0) ? T(1) / (T(1) + std::exp(-x)) : std::exp(x) / (T(1) + std::exp(x));
}

}  // namespace

void bce_with_logits(const Tensor& x, const Tensor& t, const Tensor& out) {
  check("bce_with_logits", x, t, out);
  VIGT_DISPATCH_FLOATING(x.dtype(), "bce_with_logits", [&] {
    using T = scalar_t;
    for_each_strided(out.shape(), {&out.strides(), &x.strides(), &t.strides()}, std::tuple<T*, T*, T*>{out.data<T>(), x.data<T>(), t.data<T>()},
                     [](auto p, int64_t n, auto s) {
                       auto [o, xp, tp] = p;
                       for (int64_t i = 0; i < n; ++i) {
                         const T xv = xp[i * s[1]];
                         o[i * s[0]] = std::max(xv, T(0)) - xv * tp[i * s[2]] + std::log1p(std::exp(-std::abs(xv)));
                       }
                     });
  });
}

void bce_with_logits_backward(const Tensor& g, const Tensor& x, const Tensor& t, double scale, const Tensor& gx) {
  check("bce_with_logits_backward", x, t, gx);
  check("bce_with_logits_backward", x, g, gx);
  VIGT_DISPATCH_FLOATING(x.dtype(), "bce_with_logits_backward", [&] {
    using T = scalar_t;
    const T sc = T(scale);
    for_each_strided(gx.shape(), {&gx.strides(), &g.strides(), &x.strides(), &t.strides()},
                     std::tuple<T*, T*, T*, T*>{gx.data<T>(), g.data<T>(), x.data<T>(), t.data<T>()}, [sc](auto p, int64_t n, auto s) {
                       auto [o, gp, xp, tp] = p;
                       for (int64_t i = 0; i < n; ++i) o[i * s[0]] = (stable_sigmoid(xp[i * s[2]]) - tp[i * s[3]]) * gp[i * s[1]] * sc;
                     });
  });
}

}  // namespace vigt::cpu
