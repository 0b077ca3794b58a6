// BCE-with-logits kernels; the formulas and their derivation: kernels/cpu/loss.h,
// docs/derivations/bce_with_logits.md.
#include "kernels/cuda/launch.cuh"
#include "kernels/cuda/loss.h"

namespace vigt::cuda {

namespace {

void check(const char* op, const Tensor& a, const Tensor& b, const Tensor& c) {
  detail::require_cuda(op, {&a, &b, &c});
  if (a.shape() != b.shape() || a.shape() != c.shape())
    throw std::invalid_argument(std::string("kernels/cuda/loss.cu: ") + op + ": shapes " + shape_str(a.shape()) + ", " + shape_str(b.shape()) + ", " +
                                shape_str(c.shape()) + " differ");
  if (a.dtype() != b.dtype() || a.dtype() != c.dtype()) throw std::invalid_argument(std::string("kernels/cuda/loss.cu: ") + op + ": dtypes differ");
}

template <typename T>
__device__ __forceinline__ T stable_sigmoid(T x) {
  return x >= T(0) ? T(1) / (T(1) + exp(-x)) : exp(x) / (T(1) + exp(x));
}

}  // namespace

void bce_with_logits(const Tensor& x, const Tensor& t, const Tensor& out) {
  check("bce_with_logits", x, t, out);
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), "bce_with_logits", [&] {
    using T = scalar_t;
    T* o = out.data<T>();
    const T* xp = x.data<T>();
    const T* tp = t.data<T>();
    detail::launch_strided<3>(out.shape(), {&out.strides(), &x.strides(), &t.strides()}, "bce_with_logits",
                              [o, xp, tp] __device__(const int64_t(&off)[3]) {
                                const T xv = xp[off[1]];
                                o[off[0]] = (xv > T(0) ? xv : T(0)) - xv * tp[off[2]] + log1p(exp(-fabs(xv)));
                              });
  });
}

void bce_with_logits_backward(const Tensor& g, const Tensor& x, const Tensor& t, double scale, const Tensor& gx) {
  check("bce_with_logits_backward", x, t, gx);
  check("bce_with_logits_backward", x, g, gx);
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), "bce_with_logits_backward", [&] {
    using T = scalar_t;
    const T sc = T(scale);
    T* o = gx.data<T>();
    const T* gp = g.data<T>();
    const T* xp = x.data<T>();
    const T* tp = t.data<T>();
    detail::launch_strided<4>(gx.shape(), {&gx.strides(), &g.strides(), &x.strides(), &t.strides()}, "bce_with_logits_backward",
                              [o, gp, xp, tp, sc] __device__(const int64_t(&off)[4]) {
                                o[off[0]] = (stable_sigmoid(xp[off[2]]) - tp[off[3]]) * gp[off[1]] * sc;
                              });
  });
}

}  // namespace vigt::cuda
