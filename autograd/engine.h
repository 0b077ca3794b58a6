#pragma once
// backward(): reverse-mode differentiation over the graph recorded by the ops.
#include <functional>
#include <vector>

#include "autograd/node.h"

namespace vigt::autograd {

// Fills .grad() of every leaf with requires_grad reachable from `root`, adding to any gradient
// already there (call zero_grad between steps). `grad` is dLoss/droot; it may be omitted only
// when root has one element (then it is 1). With retain_graph=false, saved tensors are freed and a
// second backward through the same graph throws.
void backward(const Tensor& root, const Tensor& grad = Tensor(), bool retain_graph = false);

// A hook called once per leaf per backward(), as soon as that backward has added its last
// contribution to the leaf's .grad() (a leaf used by several ops gets one AccumulateGrad per use:
// the hook waits for all of them; .grad() may still be undefined when no gradient reached it).
// It lets a data-parallel trainer start all-reducing finished gradients while the rest of the
// backward runs (PyTorch: register_post_accumulate_grad_hook). Process-wide, for backward() on any
// thread; install it around the backward that needs it (an empty function removes it). Costs
// nothing when none is installed.
using GradReadyHook = std::function<void(const Tensor& leaf)>;
void set_grad_ready_hook(GradReadyHook hook);

// Connects an op's outputs to its inputs, if grad mode is on and any input requires grad:
// sets node->next_edges from the inputs and each output's grad_fn. Returns true when recorded,
// so the op knows whether to save tensors.
bool needs_grad(const std::vector<Tensor>& inputs);
void record(const std::shared_ptr<Node>& node, const std::vector<Tensor>& inputs, const std::vector<Tensor>& outputs);

// The edge a gradient for `t` should flow into (its grad_fn, or an AccumulateGrad for a leaf
// that requires grad, or empty).
Edge gradient_edge(const Tensor& t);

}  // namespace vigt::autograd

namespace vigt {
using autograd::backward;
}
