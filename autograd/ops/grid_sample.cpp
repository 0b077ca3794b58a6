// Derivation: docs/derivations/grid_sample.md
#include "autograd/profile.h"
#include "autograd/ops/grid_sample.h"

#include <string>

#include "autograd/engine.h"
#include "autograd/ops/dispatch.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/grid_sample.h"
#include "kernels/cuda/grid_sample.h"
#include "tensor/view.h"

namespace vigt {

using autograd::Node;
using autograd::SavedTensor;

namespace {

cpu::GridPadding kernel_padding(GridSamplePadding p) { return p == GridSamplePadding::border ? cpu::GridPadding::border : cpu::GridPadding::zeros; }

struct GridSampleBackward final : Node {
  SavedTensor x, grid;
  cpu::GridPadding padding;
  bool align_corners, x_needs, grid_needs;
  GridSampleBackward(const Tensor& x, const Tensor& grid, cpu::GridPadding padding, bool align_corners)
      : x(x), grid(grid), padding(padding), align_corners(align_corners), x_needs(x.requires_grad()), grid_needs(grid.requires_grad()) {}
  std::string name() const override { return "grid_sample_backward"; }
  void release_saved() override { x.reset(); grid.reset(); }
  std::vector<Tensor> apply(std::vector<Tensor> grads) override {
    const Tensor& xv = x.unpack(name());
    const Tensor& gv = grid.unpack(name());
    Tensor gx, gg;
    if (!grads[0].defined()) return {gx, gg};
    if (x_needs) gx = empty(xv.shape(), xv.dtype(), xv.device());
    if (grid_needs) gg = empty(gv.shape(), gv.dtype(), gv.device());
    if (xv.device() == Device::cuda) cuda::grid_sample_backward(grads[0], xv, gv, padding, align_corners, gx, gg);
    else cpu::grid_sample_backward(grads[0], xv, gv, padding, align_corners, gx, gg);
    return {gx, gg};
  }
};

}  // namespace

Tensor grid_sample(const Tensor& x, const Tensor& grid, GridSamplePadding padding, bool align_corners) {
  profile::ProfileScope scope("grid_sample");
  const char* op = "grid_sample";
  const Device dev = ops_detail::device_of(op, {&x, &grid});
  ops_detail::floating(op, x);
  ops_detail::same_dtype(op, x, grid);
  if (x.dim() != 4) throw std::invalid_argument(std::string(op) + ": x must be [N, C, H, W], got " + shape_str(x.shape()));
  if (grid.dim() != 4 || grid.size(3) != 2)
    throw std::invalid_argument(std::string(op) + ": grid must be [N, Ho, Wo, 2], got " + shape_str(grid.shape()));
  if (grid.size(0) != x.size(0))
    throw std::invalid_argument(std::string(op) + ": batch sizes differ: x " + shape_str(x.shape()) + ", grid " + shape_str(grid.shape()));
  if (x.size(2) < 1 || x.size(3) < 1) throw std::invalid_argument(std::string(op) + ": empty input plane " + shape_str(x.shape()));
  const cpu::GridPadding pad = kernel_padding(padding);
  // Sampling points (a 1 x P grid, the decoder's case): the output is channels-last, so each point's C
  // features are contiguous ([N, P, C] after a permute, as the decoder reads them, with no copy) and the
  // kernels read and write them as runs (kernels/cpu/grid_sample.h, kernels/cuda/grid_sample.h, coalesced
  // there). Its values are the same.
  const bool points = grid.size(1) == 1;
  Tensor out = points ? view::permute(empty({x.size(0), grid.size(1), grid.size(2), x.size(1)}, x.dtype(), dev), {0, 3, 1, 2})
                      : empty({x.size(0), x.size(1), grid.size(1), grid.size(2)}, x.dtype(), dev);
  if (dev == Device::cuda) cuda::grid_sample_forward(x, grid, pad, align_corners, out);
  else cpu::grid_sample_forward(x, grid, pad, align_corners, out);
  if (autograd::needs_grad({x, grid})) autograd::record(std::make_shared<GridSampleBackward>(x, grid, pad, align_corners), {x, grid}, {out});
  return out;
}

}  // namespace vigt
