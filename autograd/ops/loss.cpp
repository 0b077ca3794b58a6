// Derivation: docs/derivations/bce_with_logits.md
#include "autograd/profile.h"
#include "autograd/ops/loss.h"

#include "autograd/engine.h"
#include "autograd/ops/dispatch.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/loss.h"
#include "kernels/cpu/reduce.h"
#include "kernels/cuda/loss.h"
#include "kernels/cuda/reduce.h"
#include "kernels/cuda/elementwise.h"
#include "tensor/view.h"

namespace vigt {

using autograd::Node;
using autograd::SavedTensor;

namespace {

struct BceWithLogitsBackward final : Node {
  SavedTensor x, t;
  double scale;
  BceWithLogitsBackward(const Tensor& x, const Tensor& t, double scale) : x(x), t(t), scale(scale) {}
  std::string name() const override { return "binary_cross_entropy_with_logits_backward"; }
  void release_saved() override { x.reset(); t.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    const Tensor& xv = x.unpack(name());
    Tensor gx = empty(xv.shape(), xv.dtype(), xv.device());
    // For sum/mean g is a scalar: a stride-0 view spreads it over x's shape without a copy.
    if (xv.device() == Device::cuda) cuda::bce_with_logits_backward(view::expand(g[0], xv.shape()), xv, t.unpack(name()), scale, gx);
    else cpu::bce_with_logits_backward(view::expand(g[0], xv.shape()), xv, t.unpack(name()), scale, gx);
    return {gx};
  }
};

}  // namespace

Tensor binary_cross_entropy_with_logits(const Tensor& logits, const Tensor& targets, Reduction reduction) {
  profile::ProfileScope scope("bce_with_logits");
  const char* op = "binary_cross_entropy_with_logits";
  const bool gpu = ops_detail::device_of(op, {&logits, &targets}) == Device::cuda;
  ops_detail::floating(op, logits);
  ops_detail::same_dtype(op, logits, targets);
  if (logits.shape() != targets.shape())
    throw std::invalid_argument(std::string(op) + ": targets " + shape_str(targets.shape()) + " must have the logits' shape " + shape_str(logits.shape()));
  Tensor per_element = empty(logits.shape(), logits.dtype(), logits.device());
  if (gpu) cuda::bce_with_logits(logits, targets, per_element);
  else cpu::bce_with_logits(logits, targets, per_element);
  Tensor out = per_element;
  double scale = 1.0;
  if (reduction != Reduction::none) {
    std::vector<int64_t> all(logits.dim());
    for (int64_t d = 0; d < logits.dim(); ++d) all[d] = d;
    Tensor total = empty(Shape(logits.dim(), 1), logits.dtype(), logits.device());
    if (gpu) cuda::reduce(cpu::ReduceOp::sum, per_element, all, total);
    else cpu::reduce(cpu::ReduceOp::sum, per_element, all, total);
    out = view::reshape_view(total, {});
    if (reduction == Reduction::mean) {
      scale = 1.0 / double(logits.numel());
      if (gpu) cuda::divide_(out, double(logits.numel()));
      else VIGT_DISPATCH_FLOATING(out.dtype(), op, [&] { *out.data<scalar_t>() = scalar_t(double(*out.data<scalar_t>()) / double(logits.numel())); });
    }
  }
  // Only the logits are inputs of the node: targets are treated as constants (see loss.h).
  if (autograd::needs_grad({logits})) autograd::record(std::make_shared<BceWithLogitsBackward>(logits, targets, scale), {logits}, {out});
  return out;
}

}  // namespace vigt
