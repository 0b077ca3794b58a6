// Derivation: docs/derivations/bilinear_resize.md
#include "autograd/profile.h"
#include "autograd/ops/resize.h"

#include <optional>
#include <string>

#include "autograd/engine.h"
#include "autograd/ops/dispatch.h"
#include "kernels/cpu/resize.h"
#include "kernels/cuda/resize.h"

namespace vigt {

using autograd::Node;
using cpu::ResizeAxis;
using cpu::ResizeMode;

namespace {

const char* op_name(ResizeMode mode) { return mode == ResizeMode::bilinear ? "interpolate_bilinear" : "interpolate_bicubic"; }

void check_input(const char* op, const Tensor& x) {
  ops_detail::device_of(op, {&x});
  ops_detail::floating(op, x);
  if (x.dim() != 4 || x.size(2) < 1 || x.size(3) < 1)
    throw std::invalid_argument(std::string(op) + ": x must be [N, C, H, W] with H, W >= 1, got " + shape_str(x.shape()));
}

ResizeAxis size_axis(const char* op, int64_t in, int64_t out, bool align_corners) {
  if (out < 1) throw std::invalid_argument(std::string(op) + ": output size must be >= 1, got " + std::to_string(out));
  return ResizeAxis{in, out, align_corners, std::nullopt};
}

ResizeAxis scale_axis(const char* op, int64_t in, double scale, bool align_corners) {
  if (!(scale > 0)) throw std::invalid_argument(std::string(op) + ": scale_factor must be positive, got " + std::to_string(scale));
  const int64_t out = cpu::resize_output_size(in, scale);
  if (out < 1)
    throw std::invalid_argument(std::string(op) + ": scale_factor " + std::to_string(scale) + " on size " + std::to_string(in) + " gives an empty output");
  return ResizeAxis{in, out, align_corners, scale};
}

struct ResizeBackward final : Node {
  ResizeMode mode;
  ResizeAxis ah, aw;
  ResizeBackward(ResizeMode mode, const ResizeAxis& ah, const ResizeAxis& aw) : mode(mode), ah(ah), aw(aw) {}
  std::string name() const override { return std::string(op_name(mode)) + "_backward"; }
  std::vector<Tensor> apply(std::vector<Tensor> grads) override {
    if (!grads[0].defined()) return {Tensor()};
    Tensor gx = empty(input_shapes[0], grads[0].dtype(), grads[0].device());
    if (gx.device() == Device::cuda) cuda::resize_backward(mode, grads[0], ah, aw, gx);
    else cpu::resize_backward(mode, grads[0], ah, aw, gx);
    return {gx};
  }
};

Tensor resize_op(ResizeMode mode, const Tensor& x, const ResizeAxis& ah, const ResizeAxis& aw) {
  profile::ProfileScope scope("interpolate");
  Tensor out = empty({x.size(0), x.size(1), ah.out, aw.out}, x.dtype(), x.device());
  if (x.device() == Device::cuda) cuda::resize_forward(mode, x, ah, aw, out);
  else cpu::resize_forward(mode, x, ah, aw, out);
  if (autograd::needs_grad({x})) autograd::record(std::make_shared<ResizeBackward>(mode, ah, aw), {x}, {out});
  return out;
}

Tensor by_size(ResizeMode mode, const Tensor& x, std::array<int64_t, 2> size, bool align_corners) {
  const char* op = op_name(mode);
  check_input(op, x);
  return resize_op(mode, x, size_axis(op, x.size(2), size[0], align_corners), size_axis(op, x.size(3), size[1], align_corners));
}

Tensor by_scale(ResizeMode mode, const Tensor& x, std::array<double, 2> scale, bool align_corners) {
  const char* op = op_name(mode);
  check_input(op, x);
  return resize_op(mode, x, scale_axis(op, x.size(2), scale[0], align_corners), scale_axis(op, x.size(3), scale[1], align_corners));
}

}  // namespace

Tensor interpolate_bilinear(const Tensor& x, std::array<int64_t, 2> size, bool align_corners) {
  return by_size(ResizeMode::bilinear, x, size, align_corners);
}
Tensor interpolate_bilinear_scale(const Tensor& x, std::array<double, 2> scale_factor, bool align_corners) {
  return by_scale(ResizeMode::bilinear, x, scale_factor, align_corners);
}
Tensor interpolate_bicubic(const Tensor& x, std::array<int64_t, 2> size, bool align_corners) {
  return by_size(ResizeMode::bicubic, x, size, align_corners);
}
Tensor interpolate_bicubic_scale(const Tensor& x, std::array<double, 2> scale_factor, bool align_corners) {
  return by_scale(ResizeMode::bicubic, x, scale_factor, align_corners);
}

// The antialiased resize is linear in x: its backward is the transposed filter (no saved tensors).
struct AntialiasBackward final : autograd::Node {
  std::string name() const override { return "interpolate_bilinear_antialias_backward"; }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    Tensor gx = empty(input_shapes[0], g[0].dtype(), g[0].device());
    if (gx.device() == Device::cuda) cuda::resize_bilinear_antialias_backward(g[0], gx);
    else cpu::resize_bilinear_antialias_backward(g[0], gx);
    return {gx};
  }
};

Tensor interpolate_bilinear_antialias(const Tensor& x, std::array<int64_t, 2> size) {
  profile::ProfileScope scope("interpolate_antialias");
  const char* op = "interpolate_bilinear_antialias";
  check_input(op, x);
  size_axis(op, x.size(2), size[0], false);
  size_axis(op, x.size(3), size[1], false);
  Tensor out = empty({x.size(0), x.size(1), size[0], size[1]}, x.dtype(), x.device());
  if (x.device() == Device::cuda) cuda::resize_bilinear_antialias_forward(x, size[0], size[1], out);
  else cpu::resize_bilinear_antialias_forward(x, size[0], size[1], out);
  if (autograd::needs_grad({x})) autograd::record(std::make_shared<AntialiasBackward>(), {x}, {out});
  return out;
}

}  // namespace vigt
