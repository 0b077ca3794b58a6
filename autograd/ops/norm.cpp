// Derivation: docs/derivations/layer_norm.md
#include "autograd/profile.h"
#include "autograd/ops/norm.h"

#include "autograd/engine.h"
#include "autograd/ops/dispatch.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/layer_norm.h"
#include "kernels/cuda/layer_norm.h"

namespace vigt {

using autograd::Node;
using autograd::SavedTensor;

namespace {

struct LayerNormBackward final : Node {
  SavedTensor x, weight, mean, rstd;
  bool x_needs, w_needs, b_needs;
  LayerNormBackward(const Tensor& x, const Tensor& w, const Tensor& b, const Tensor& mean, const Tensor& rstd)
      : x(x), weight(w), mean(mean), rstd(rstd), x_needs(x.requires_grad()),
        w_needs(w.defined() && w.requires_grad()), b_needs(b.defined() && b.requires_grad()) {}
  std::string name() const override { return "layer_norm_backward"; }
  void release_saved() override { x.reset(); weight.reset(); mean.reset(); rstd.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    const Tensor& xv = x.unpack(name());
    const Tensor wv = weight.defined() ? weight.unpack(name()) : Tensor();
    const int64_t c = xv.shape().back();
    // dx is always computed (cheap next to the row statistics it reuses); only returned if needed.
    Tensor gx = empty(xv.shape(), xv.dtype(), xv.device());
    Tensor gw = w_needs ? empty({c}, xv.dtype(), xv.device()) : Tensor();
    Tensor gb = b_needs ? empty({c}, xv.dtype(), xv.device()) : Tensor();
    if (xv.device() == Device::cuda) cuda::layer_norm_backward(g[0], xv, wv, mean.unpack(name()), rstd.unpack(name()), gx, gw, gb);
    else cpu::layer_norm_backward(g[0], xv, wv, mean.unpack(name()), rstd.unpack(name()), gx, gw, gb);
    return {x_needs ? gx : Tensor(), gw, gb};
  }
};

}  // namespace

Tensor layer_norm(const Tensor& x, const Tensor& weight, const Tensor& bias, double eps) {
  profile::ProfileScope scope("layer_norm");
  const char* op = "layer_norm";
  const Device dev = ops_detail::device_of(op, {&x, &weight, &bias});
  ops_detail::floating(op, x);
  if (x.dim() < 1) throw std::invalid_argument("layer_norm: x must have at least one dim, got a scalar");
  const int64_t c = x.shape().back();
  if (c == 0) throw std::invalid_argument("layer_norm: the last dim of x " + shape_str(x.shape()) + " is empty");
  for (const Tensor* p : {&weight, &bias}) {
    if (!p->defined()) continue;
    ops_detail::same_dtype(op, x, *p);
    if (p->dim() != 1 || p->shape()[0] != c)
      throw std::invalid_argument(std::string("layer_norm: ") + (p == &weight ? "weight" : "bias") + " has shape " + shape_str(p->shape()) +
                                  ", expected [" + std::to_string(c) + "] for x " + shape_str(x.shape()));
  }
  if (!(eps >= 0)) throw std::invalid_argument("layer_norm: eps must be >= 0, got " + std::to_string(eps));
  const Shape rows(x.shape().begin(), x.shape().end() - 1);
  Tensor y = empty(x.shape(), x.dtype(), x.device());
  Tensor mean = empty(rows, x.dtype(), x.device());
  Tensor rstd = empty(rows, x.dtype(), x.device());
  if (dev == Device::cuda) cuda::layer_norm_forward(x, weight, bias, eps, y, mean, rstd);
  else cpu::layer_norm_forward(x, weight, bias, eps, y, mean, rstd);
  if (autograd::needs_grad({x, weight, bias}))
    autograd::record(std::make_shared<LayerNormBackward>(x, weight, bias, mean, rstd), {x, weight, bias}, {y});
  return y;
}

}  // namespace vigt
