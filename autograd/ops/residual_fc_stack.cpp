// Derivation: docs/derivations/residual_fc_stack.md
#include "autograd/ops/residual_fc_stack.h"

#include <algorithm>
#include <array>

#include "autograd/engine.h"
#include "autograd/ops/dispatch.h"
#include "autograd/profile.h"
#include "autograd/saved_tensor.h"
#include "kernels/cpu/residual_fc_stack.h"
#include "kernels/cuda/residual_fc_stack.h"

namespace vigt {

using autograd::Node;
using autograd::SavedTensor;

namespace {

// FLOPs of the stack for VIGT_PROFILE: two W x W products per block and the head, per row.
double stack_flops(int64_t rows, int64_t W, int64_t K, int64_t O) { return 2.0 * double(rows) * double(W) * double(2 * K * W + O); }

Tensor contiguous_or_empty(const Tensor& t) { return t.defined() ? contiguous_copy(t) : Tensor(); }

struct ResidualFcStackBackward final : Node {
  SavedTensor x0, adds, w1, b1, w2, b2, head_w, head_b;
  bool relu_head;
  std::array<bool, 8> needs;
  ResidualFcStackBackward(const std::array<Tensor, 8>& in, bool relu_head, const std::array<bool, 8>& needs)
      : x0(in[0]), adds(in[1]), w1(in[2]), b1(in[3]), w2(in[4]), b2(in[5]), head_w(in[6]), head_b(in[7]), relu_head(relu_head), needs(needs) {}
  std::string name() const override { return "residual_fc_stack_backward"; }
  void release_saved() override {
    for (SavedTensor* s : {&x0, &adds, &w1, &b1, &w2, &b2, &head_w, &head_b}) s->reset();
  }
  std::vector<Tensor> apply(std::vector<Tensor> g) override {
    if (!g[0].defined()) return std::vector<Tensor>(8);
    std::array<Tensor, 8> in;
    SavedTensor* saved[8] = {&x0, &adds, &w1, &b1, &w2, &b2, &head_w, &head_b};
    for (int i = 0; i < 8; ++i) in[i] = saved[i]->defined() ? saved[i]->unpack(name()) : Tensor();
    const Tensor gy = contiguous_copy(g[0]);
    const int64_t W = in[2].size(1), K = in[2].size(0) / W, O = in[6].size(0);
    // A nested row of the engine's own residual_fc_stack_backward row, to carry the FLOPs (the count of
    // the recompute and the backward's two products per layer: 3x the forward).
    profile::ProfileScope scope("residual_fc_stack_backward/kernel", 3.0 * stack_flops(in[0].numel() / W, W, K, O));
    std::array<Tensor, 8> out;
    for (int i = 0; i < 8; ++i)
      if (needs[i] && in[i].defined()) out[i] = empty(in[i].shape(), in[i].dtype(), in[i].device());
    if (in[0].device() == Device::cuda)
      cuda::residual_fc_stack_backward(gy, in[0], in[1], in[2], in[3], in[4], in[5], in[6], in[7], relu_head, out[0], out[1], out[2], out[3],
                                       out[4], out[5], out[6], out[7]);
    else
      cpu::residual_fc_stack_backward(gy, in[0], in[1], in[2], in[3], in[4], in[5], in[6], in[7], relu_head, out[0], out[1], out[2], out[3],
                                      out[4], out[5], out[6], out[7]);
    return {out.begin(), out.end()};
  }
};

}  // namespace

Tensor residual_fc_stack(const Tensor& x0_in, const Tensor& adds_in, const Tensor& w1_in, const Tensor& b1_in, const Tensor& w2_in,
                         const Tensor& b2_in, const Tensor& head_w_in, const Tensor& head_b_in, bool relu_head) {
  const char* op = "residual_fc_stack";
  const std::array<const Tensor*, 8> inputs = {&x0_in, &adds_in, &w1_in, &b1_in, &w2_in, &b2_in, &head_w_in, &head_b_in};
  const Device dev = ops_detail::device_of(op, {&x0_in, &adds_in, &w1_in, &b1_in, &w2_in, &b2_in, &head_w_in, &head_b_in});
  ops_detail::floating(op, x0_in);
  for (const Tensor* t : inputs)
    if (t->defined()) ops_detail::same_dtype(op, x0_in, *t);
  for (const Tensor* t : {&w1_in, &b1_in, &w2_in, &b2_in, &head_w_in})
    if (!t->defined()) throw std::invalid_argument("residual_fc_stack: w1, b1, w2, b2 and head_w are required");
  if (w1_in.dim() != 2 || head_w_in.dim() != 2 || x0_in.dim() < 1)
    throw std::invalid_argument("residual_fc_stack: expected x0 [..., W], w1 [K*W, W], head_w [O, W]; got x0 " + shape_str(x0_in.shape()) + ", w1 " +
                                shape_str(w1_in.shape()) + ", head_w " + shape_str(head_w_in.shape()));
  const int64_t W = w1_in.size(1), O = head_w_in.size(0);
  if (W < 1 || w1_in.size(0) % W != 0 || w1_in.size(0) == 0)
    throw std::invalid_argument("residual_fc_stack: w1 " + shape_str(w1_in.shape()) + " is not [K*W, W] with K >= 1");
  const int64_t K = w1_in.size(0) / W;
  // The kernels check every shape; they see contiguous operands (views of the caller's are copied once).
  std::array<Tensor, 8> in;
  for (int i = 0; i < 8; ++i) in[i] = contiguous_or_empty(*inputs[i]);
  profile::ProfileScope scope(op, stack_flops(x0_in.numel() / std::max<int64_t>(W, 1), W, K, O));
  Shape out_shape = x0_in.shape();
  out_shape.back() = O;
  Tensor y = empty(out_shape, x0_in.dtype(), dev);
  if (dev == Device::cuda)
    cuda::residual_fc_stack_forward(in[0], in[1], in[2], in[3], in[4], in[5], in[6], in[7], relu_head, y);
  else
    cpu::residual_fc_stack_forward(in[0], in[1], in[2], in[3], in[4], in[5], in[6], in[7], relu_head, y);
  if (autograd::needs_grad({x0_in, adds_in, w1_in, b1_in, w2_in, b2_in, head_w_in, head_b_in})) {
    std::array<bool, 8> needs;
    for (int i = 0; i < 8; ++i) needs[i] = inputs[i]->defined() && inputs[i]->requires_grad();
    autograd::record(std::make_shared<ResidualFcStackBackward>(in, relu_head, needs),
                     {x0_in, adds_in, w1_in, b1_in, w2_in, b2_in, head_w_in, head_b_in}, {y});
  }
  return y;
}

}  // namespace vigt
