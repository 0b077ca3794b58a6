// The backward engine: topological sort, then one pass in reverse, summing gradients per input.
// micrograd's Value.backward() is the same algorithm on scalars (engine-anchors.md lesson 2).
#include "autograd/engine.h"

#include <atomic>
#include <map>
#include <queue>
#include <unordered_map>
#include <unordered_set>

#include "autograd/grad_mode.h"
#include "autograd/profile.h"
#include "autograd/ops/elementwise.h"

namespace vigt::autograd {

namespace {
std::atomic<uint64_t> g_next_sequence_nr{0};

GradReadyHook g_grad_ready_hook;

// Gradients are added out of place: the incoming tensors may alias other live tensors.
Tensor accumulate(const Tensor& into, const Tensor& g) { return into.defined() ? add(into, g) : g; }
}  // namespace

std::vector<Tensor> AccumulateGrad::apply(std::vector<Tensor> grad_outputs) {
  const Tensor& g = grad_outputs[0];
  if (!g.defined()) return {};
  Tensor current = leaf.grad();
  if (!current.defined()) {
    // The first gradient of this backward: keep the incoming buffer itself when nothing else can see
    // it (this handle is its only one, it is dense and has the leaf's shape): copying it costs a pass
    // over every parameter per step (20 MB for the tiny model). Later steps add into it in place.
    const bool sole = g.impl_ptr().use_count() == 1 && g.storage().use_count() == 1 && g.offset() == 0 && g.is_contiguous() &&
                      g.shape() == leaf.shape() && g.dtype() == leaf.dtype() && g.device() == leaf.device() &&
                      g.storage()->nbytes() == size_t(g.numel()) * g.element_size();
    if (sole) {
      leaf.set_grad(g.detach());
      return {};
    }
    // Otherwise own a private contiguous copy.
    Tensor own = empty(leaf.shape(), leaf.dtype(), leaf.device());
    copy_into(own, g);
    leaf.set_grad(own);
  } else {
    add_(current, g);
  }
  return {};
}

void set_grad_ready_hook(GradReadyHook hook) { g_grad_ready_hook = std::move(hook); }

Edge gradient_edge(const Tensor& t) {
  if (!t.defined()) return {};
  if (const auto& fn = t.grad_fn()) return {fn, t.autograd_meta().output_nr};
  if (t.requires_grad()) return {std::make_shared<AccumulateGrad>(t), 0};
  return {};
}

bool needs_grad(const std::vector<Tensor>& inputs) {
  if (!grad_enabled()) return false;
  for (const Tensor& t : inputs)
    if (t.defined() && t.requires_grad()) return true;
  return false;
}

void record(const std::shared_ptr<Node>& node, const std::vector<Tensor>& inputs, const std::vector<Tensor>& outputs) {
  node->sequence_nr = g_next_sequence_nr.fetch_add(1, std::memory_order_relaxed);
  node->next_edges.clear();
  node->input_shapes.clear();
  for (const Tensor& t : inputs) {
    node->next_edges.push_back(gradient_edge(t));
    node->input_shapes.push_back(t.defined() ? t.shape() : Shape{});
  }
  node->num_outputs = int(outputs.size());
  for (size_t i = 0; i < outputs.size(); ++i) {
    AutogradMeta& meta = outputs[i].autograd_meta();
    meta.grad_fn = node;
    meta.output_nr = int(i);
  }
}

void backward(const Tensor& root, const Tensor& grad, bool retain_graph) {
  if (!root.requires_grad())
    throw std::logic_error("backward: the tensor does not require grad and has no grad_fn (did it come from no_grad code or detach()?)");
  Tensor root_grad = grad;
  if (!root_grad.defined()) {
    if (root.numel() != 1) throw std::invalid_argument("backward: grad can be omitted only for a one-element tensor, this one has shape " + shape_str(root.shape()));
    root_grad = ones(root.shape(), root.dtype(), root.device());
  } else if (root_grad.shape() != root.shape()) {
    throw std::invalid_argument("backward: grad of shape " + shape_str(root_grad.shape()) + " for a tensor of shape " + shape_str(root.shape()));
  }
  const Edge root_edge = gradient_edge(root);
  const GradReadyHook hook = g_grad_ready_hook;  // a copy: the hook may not change mid-walk

  // 1. Count, for every node reachable from the root, how many edges point at it (and, for the
  //    hook, how many AccumulateGrad nodes feed each leaf).
  std::unordered_map<Node*, int> dependencies;
  std::unordered_map<const TensorImpl*, int> sinks_left;
  {
    std::vector<Node*> stack{root_edge.node.get()};
    std::unordered_set<Node*> seen{root_edge.node.get()};
    while (!stack.empty()) {
      Node* n = stack.back();
      stack.pop_back();
      if (hook)
        if (auto* acc = dynamic_cast<AccumulateGrad*>(n)) sinks_left[acc->leaf.impl()]++;
      for (const Edge& e : n->next_edges) {
        if (!e.node) continue;
        dependencies[e.node.get()]++;
        if (seen.insert(e.node.get()).second) stack.push_back(e.node.get());
      }
    }
  }

  // 2. Run nodes whose every consumer has run, latest-created first (PyTorch's order too: it
  //    frees activations soonest and makes the order, and so the sums, deterministic).
  auto later_first = [](const std::shared_ptr<Node>& a, const std::shared_ptr<Node>& b) { return a->sequence_nr < b->sequence_nr; };
  std::priority_queue<std::shared_ptr<Node>, std::vector<std::shared_ptr<Node>>, decltype(later_first)> ready(later_first);
  std::unordered_map<Node*, std::vector<Tensor>> pending;  // gradients waiting per node output
  pending[root_edge.node.get()].resize(root_edge.node->num_outputs);
  pending[root_edge.node.get()][root_edge.input_nr] = root_grad;
  ready.push(root_edge.node);

  NoGradGuard no_grad;
  while (!ready.empty()) {
    std::shared_ptr<Node> node = ready.top();
    ready.pop();
    if (node->released)
      throw std::logic_error("backward through " + node->name() + " a second time: its saved tensors were freed; pass retain_graph=true to the first backward");
    std::vector<Tensor> grads_in = std::move(pending[node.get()]);
    pending.erase(node.get());
    grads_in.resize(node->num_outputs);
    bool any_grad = false;
    for (const Tensor& g : grads_in) any_grad = any_grad || g.defined();
    // A node whose outputs got no gradient at all passes none on (its inputs' sums are unchanged).
    std::vector<Tensor> grads_out;
    if (any_grad) {
      // The profile names a node by its op ("mul_backward"); its name() is built once per node.
      static thread_local std::map<std::string, std::string> names;
      const char* label = profile::enabled() ? names.emplace(node->name(), node->name()).first->second.c_str() : "";
      profile::ProfileScope scope(label);
      grads_out = node->apply(std::move(grads_in));
    }
    auto* sink = dynamic_cast<AccumulateGrad*>(node.get());
    if (sink && hook && --sinks_left[sink->leaf.impl()] == 0) hook(sink->leaf);
    if (!retain_graph && !sink) {
      node->release_saved();
      node->released = true;
    }
    for (size_t i = 0; i < node->next_edges.size(); ++i) {
      const Edge& e = node->next_edges[i];
      if (!e.node) continue;
      if (i < grads_out.size() && grads_out[i].defined()) {
        if (grads_out[i].shape() != node->input_shapes[i])
          throw std::logic_error(node->name() + " returned a gradient of shape " + shape_str(grads_out[i].shape()) + " for input " + std::to_string(i) + " of shape " + shape_str(node->input_shapes[i]));
        auto& slot = pending[e.node.get()];
        slot.resize(e.node->num_outputs);
        slot[e.input_nr] = accumulate(slot[e.input_nr], grads_out[i]);
      }
      if (--dependencies[e.node.get()] == 0) ready.push(e.node);
    }
  }
}

}  // namespace vigt::autograd
