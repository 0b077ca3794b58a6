// Derivation: docs/derivations/conv2d.md
#include "autograd/profile.h"
#include "autograd/ops/conv.h"

#include <optional>
#include <string>

#include "autograd/autocast.h"
#include "autograd/engine.h"
#include "autograd/ops/dispatch.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/conv.h"
#include "kernels/cuda/conv.h"

namespace vigt {

using autograd::Node;
using autograd::SavedTensor;

namespace {

cpu::Conv2dGeometry geometry(const Tensor& w, std::array<int64_t, 2> stride, std::array<int64_t, 2> padding) {
  cpu::Conv2dGeometry g;
  g.kh = w.size(2), g.kw = w.size(3);
  g.sh = stride[0], g.sw = stride[1];
  g.ph = padding[0], g.pw = padding[1];
  return g;
}

// Shared argument checks; `in_dim` is the weight dim that must equal x's channels (1 for conv2d's
// [O, C, kh, kw], 0 for conv_transpose2d's [C, O, kh, kw]).
void check_args(const char* op, const Tensor& x, const Tensor& w, const Tensor& bias, int64_t in_dim) {
  ops_detail::device_of(op, {&x, &w, &bias});
  ops_detail::floating(op, x);
  ops_detail::same_dtype(op, x, w);
  if (bias.defined()) ops_detail::same_dtype(op, x, bias);
  if (x.dim() != 4) throw std::invalid_argument(std::string(op) + ": x must be [N, C, H, W], got " + shape_str(x.shape()));
  if (w.dim() != 4) throw std::invalid_argument(std::string(op) + ": w must be 4-D, got " + shape_str(w.shape()));
  if (w.size(in_dim) != x.size(1))
    throw std::invalid_argument(std::string(op) + ": x " + shape_str(x.shape()) + " has " + std::to_string(x.size(1)) + " channels but w " +
                                shape_str(w.shape()) + " expects " + std::to_string(w.size(in_dim)));
  const int64_t out_ch = w.size(1 - in_dim);
  if (bias.defined() && (bias.dim() != 1 || bias.size(0) != out_ch))
    throw std::invalid_argument(std::string(op) + ": bias must be [" + std::to_string(out_ch) + "], got " + shape_str(bias.shape()));
}

// For VIGT_PROFILE=shapes: "[N x C x H x W] -> O, 3x3 s2" (w is [O, C, kh, kw], or [C, O, kh, kw] transposed).
std::string conv_shape(const Tensor& x, const Tensor& w, const cpu::Conv2dGeometry& g, bool transposed) {
  std::string text = std::string("[") + std::to_string(x.size(0)) + " x " + std::to_string(x.size(1)) + " x " + std::to_string(x.size(2)) + " x " +
                     std::to_string(x.size(3)) + "] -> " + std::to_string(w.size(transposed ? 1 : 0)) + ", " + std::to_string(g.kh) + "x" +
                     std::to_string(g.kw);
  if (g.sh > 1 || g.sw > 1) text += std::string(" s") + std::to_string(g.sh);
  return text;
}

// Saves x and the weight the forward's products read (its BF16 copy under autocast); the gradients
// take x's dtype, which is the parameters' own.
struct ConvBackward final : Node {
  bool transposed;
  SavedTensor x, w;
  cpu::Conv2dGeometry g;
  bool x_needs, w_needs, b_needs;
  ConvBackward(bool transposed, const Tensor& x, const Tensor& w_used, const Tensor& w, const Tensor& bias, const cpu::Conv2dGeometry& g)
      : transposed(transposed), x(x), w(w_used), g(g), x_needs(x.requires_grad()), w_needs(w.requires_grad()),
        b_needs(bias.defined() && bias.requires_grad()) {}
  std::string name() const override { return transposed ? "conv_transpose2d_backward" : "conv2d_backward"; }
  void release_saved() override { x.reset(); w.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> grads) override {
    const Tensor& xv = x.unpack(name());
    const Tensor& wv = w.unpack(name());
    Tensor gx, gw, gb;
    if (!grads[0].defined()) return {gx, gw, gb};
    const Device dev = xv.device();
    // The engine's own row for this node has no shapes; under VIGT_PROFILE=shapes a nested one does.
    std::optional<profile::ProfileScope> by_shape;
    if (profile::by_shape()) {
      by_shape.emplace(transposed ? "conv_transpose2d_backward/by_shape" : "conv2d_backward/by_shape");
      by_shape->detail(conv_shape(xv, wv, g, transposed));
    }
    if (x_needs) gx = empty(xv.shape(), xv.dtype(), dev);
    if (w_needs) gw = empty(wv.shape(), xv.dtype(), dev);
    if (b_needs) gb = empty({wv.size(transposed ? 1 : 0)}, xv.dtype(), dev);
    if (dev == Device::cuda) transposed ? cuda::conv_transpose2d_backward(grads[0], xv, wv, g, gx, gw, gb) : cuda::conv2d_backward(grads[0], xv, wv, g, gx, gw, gb);
    else if (transposed) cpu::conv_transpose2d_backward(grads[0], xv, wv, g, gx, gw, gb);
    else cpu::conv2d_backward(grads[0], xv, wv, g, gx, gw, gb);
    return {gx, gw, gb};
  }
};

}  // namespace

// FLOPs for the profile (2 x multiply-adds); 0 for shapes the op will reject.
double conv_flops(const Tensor& x, const Tensor& w, std::array<int64_t, 2> stride, std::array<int64_t, 2> padding) {
  if (x.dim() != 4 || w.dim() != 4 || stride[0] < 1 || stride[1] < 1) return 0.0;
  const int64_t ho = (x.size(2) + 2 * padding[0] - w.size(2)) / stride[0] + 1, wo = (x.size(3) + 2 * padding[1] - w.size(3)) / stride[1] + 1;
  return ho > 0 && wo > 0 ? 2.0 * double(x.size(0)) * double(w.numel()) * double(ho) * double(wo) : 0.0;
}

Tensor conv2d(const Tensor& x, const Tensor& w, const Tensor& bias, std::array<int64_t, 2> stride, std::array<int64_t, 2> padding) {
  profile::ProfileScope scope("conv2d", conv_flops(x, w, stride, padding));
  check_args("conv2d", x, w, bias, 1);
  const cpu::Conv2dGeometry g = geometry(w, stride, padding);
  if (profile::by_shape()) scope.detail(conv_shape(x, w, g, false));
  int64_t ho, wo;
  cpu::conv2d_output_size(g, x.size(2), x.size(3), ho, wo, "conv2d");
  Tensor out = empty({x.size(0), w.size(0), ho, wo}, x.dtype(), x.device());
  const Tensor wp = autograd::autocast_applies(x) ? cast(w, DType::bf16) : w;  // the products' dtype (kernels/cuda/conv.h)
  if (x.device() == Device::cuda) cuda::conv2d_forward(x, wp, bias, g, out);
  else cpu::conv2d_forward(x, w, bias, g, out);
  if (autograd::needs_grad({x, w, bias})) autograd::record(std::make_shared<ConvBackward>(false, x, wp, w, bias, g), {x, w, bias}, {out});
  return out;
}

Tensor conv_transpose2d(const Tensor& x, const Tensor& w, const Tensor& bias, std::array<int64_t, 2> stride, std::array<int64_t, 2> padding,
                        std::array<int64_t, 2> output_padding) {
  profile::ProfileScope scope("conv_transpose2d", x.dim() == 4 && w.dim() == 4 ? 2.0 * double(x.numel() / std::max<int64_t>(1, x.size(1))) * double(w.numel()) : 0.0);
  check_args("conv_transpose2d", x, w, bias, 0);
  const cpu::Conv2dGeometry g = geometry(w, stride, padding);
  if (profile::by_shape()) scope.detail(conv_shape(x, w, g, true));
  for (int i = 0; i < 2; ++i)
    if (output_padding[i] < 0 || output_padding[i] >= stride[i])
      throw std::invalid_argument("conv_transpose2d: output_padding must be in [0, stride), got output_padding " + std::to_string(output_padding[0]) +
                                  "x" + std::to_string(output_padding[1]) + " with stride " + std::to_string(stride[0]) + "x" + std::to_string(stride[1]));
  const int64_t ho = (x.size(2) - 1) * g.sh - 2 * g.ph + g.kh + output_padding[0];
  const int64_t wo = (x.size(3) - 1) * g.sw - 2 * g.pw + g.kw + output_padding[1];
  if (ho < 1 || wo < 1)
    throw std::invalid_argument("conv_transpose2d: output size " + std::to_string(ho) + "x" + std::to_string(wo) + " is not positive for x " +
                                shape_str(x.shape()) + " and w " + shape_str(w.shape()));
  Tensor out = empty({x.size(0), w.size(1), ho, wo}, x.dtype(), x.device());
  const Tensor wp = autograd::autocast_applies(x) ? cast(w, DType::bf16) : w;  // the products' dtype (kernels/cuda/conv.h)
  if (x.device() == Device::cuda) cuda::conv_transpose2d_forward(x, wp, bias, g, out);
  else cpu::conv_transpose2d_forward(x, w, bias, g, out);
  if (autograd::needs_grad({x, w, bias})) autograd::record(std::make_shared<ConvBackward>(true, x, wp, w, bias, g), {x, w, bias}, {out});
  return out;
}

}  // namespace vigt
