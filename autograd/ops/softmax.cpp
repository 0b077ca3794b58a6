// Derivation: docs/derivations/softmax.md
#include "autograd/profile.h"
#include "autograd/ops/softmax.h"

#include "autograd/engine.h"
#include "autograd/ops/dispatch.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/softmax.h"
#include "kernels/cuda/softmax.h"

namespace vigt {

using autograd::Node;
using autograd::SavedTensor;

namespace {

struct SoftmaxBackward final : Node {
  SavedTensor y;  // the forward output: both derivatives are functions of it alone
  int64_t dim;
  bool log_form;
  SoftmaxBackward(const Tensor& y, int64_t dim, bool log_form) : y(y), dim(dim), log_form(log_form) {}
  std::string name() const override { return log_form ? "log_softmax_backward" : "softmax_backward"; }
  void release_saved() override { y.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    const Tensor& yv = y.unpack(name());
    Tensor gx = empty(yv.shape(), yv.dtype(), yv.device());
    const bool gpu = yv.device() == Device::cuda;
    if (log_form) gpu ? cuda::log_softmax_backward(g[0], yv, dim, gx) : cpu::log_softmax_backward(g[0], yv, dim, gx);
    else gpu ? cuda::softmax_backward(g[0], yv, dim, gx) : cpu::softmax_backward(g[0], yv, dim, gx);
    return {gx};
  }
};

Tensor softmax_op(const Tensor& x, int64_t dim_in, bool log_form) {
  profile::ProfileScope scope(log_form ? "log_softmax" : "softmax");
  const char* name = log_form ? "log_softmax" : "softmax";
  const bool gpu = ops_detail::device_of(name, {&x}) == Device::cuda;
  ops_detail::floating(name, x);
  if (x.dim() == 0) throw std::invalid_argument(std::string(name) + ": needs a tensor with at least one dim, got a scalar");
  const int64_t dim = wrap_dim(dim_in, x.dim(), name);
  Tensor y = empty(x.shape(), x.dtype(), x.device());
  if (log_form) gpu ? cuda::log_softmax_forward(x, dim, y) : cpu::log_softmax_forward(x, dim, y);
  else gpu ? cuda::softmax_forward(x, dim, y) : cpu::softmax_forward(x, dim, y);
  if (autograd::needs_grad({x})) autograd::record(std::make_shared<SoftmaxBackward>(y, dim, log_form), {x}, {y});
  return y;
}

}  // namespace

Tensor softmax(const Tensor& x, int64_t dim) { return softmax_op(x, dim, false); }
Tensor log_softmax(const Tensor& x, int64_t dim) { return softmax_op(x, dim, true); }

}  // namespace vigt
