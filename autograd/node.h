#pragma once
// The autograd graph: one Node per differentiable op application, built eagerly as ops run.
//
// An op's output tensor points (AutogradMeta::grad_fn) at the Node that made it; the Node points at
// the Nodes of its inputs (next_edges). backward() walks that graph from the loss in reverse
// topological order (engine.cpp). A Node keeps exactly what its backward needs (SavedTensor), and
// frees it after the walk unless retain_graph was asked for.
#include <memory>
#include <string>
#include <vector>

#include "tensor/tensor.h"

namespace vigt::autograd {

struct Node;

// Where the gradient of one input goes: input `input_nr` of `node`. An empty edge (node == nullptr)
// means that input needs no gradient.
struct Edge {
  std::shared_ptr<Node> node;
  int input_nr = 0;
};

struct Node {
  virtual ~Node() = default;
  // grad_outputs[i] is dLoss/d(output i); an undefined Tensor means that output got no gradient
  // (treat it as zeros). Returns one gradient per input (undefined where the input needs none).
  virtual std::vector<Tensor> apply(std::vector<Tensor> grad_outputs) = 0;
  virtual std::string name() const = 0;
  // Drops saved tensors; called after backward unless retain_graph.
  virtual void release_saved() {}

  std::vector<Edge> next_edges;     // one per input of the op
  std::vector<Shape> input_shapes;  // to check each returned gradient's shape
  int num_outputs = 1;
  uint64_t sequence_nr = 0;         // creation order: later nodes run first in backward
  bool released = false;
};

// The sink for a leaf that requires grad: adds the incoming gradient into leaf.grad().
struct AccumulateGrad final : Node {
  explicit AccumulateGrad(Tensor leaf) : leaf(std::move(leaf)) {}
  std::vector<Tensor> apply(std::vector<Tensor> grad_outputs) override;
  std::string name() const override { return "AccumulateGrad"; }
  Tensor leaf;
};

}  // namespace vigt::autograd
