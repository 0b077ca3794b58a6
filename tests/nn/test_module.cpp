// Module: PyTorch-style names, state dicts that load or explain why not, freezing.
#include <doctest/doctest.h>

#include "autograd/ops/ops.h"
#include "nn/module.h"

using namespace vigt;

namespace {
struct Leaf : nn::Module {
  Tensor weight, bias;
  Leaf() {
    weight = register_parameter("weight", zeros({2, 3}));
    bias = register_parameter("bias", zeros({2}));
  }
};
struct Tree : nn::Module {
  std::shared_ptr<Leaf> head;
  std::shared_ptr<nn::ModuleList<Leaf>> blocks;
  Tensor roi;
  Tree() {
    head = register_module("head", std::make_shared<Leaf>());
    blocks = register_module("blocks", std::make_shared<nn::ModuleList<Leaf>>());
    blocks->append(std::make_shared<Leaf>());
    blocks->append(std::make_shared<Leaf>());
    roi = register_buffer("roi_min", from_vector({-40, -40, -1}, {3}));
  }
};
}  // namespace

TEST_CASE("nn/module names follow PyTorch state-dict keys") {
  Tree t;
  std::vector<std::string> names;
  for (auto& [n, p] : t.named_parameters()) names.push_back(n);
  CHECK(names == std::vector<std::string>{"head.weight", "head.bias", "blocks.0.weight", "blocks.0.bias", "blocks.1.weight", "blocks.1.bias"});
  CHECK(t.num_parameters() == 3 * 8);
  auto sd = t.state_dict();
  CHECK(sd.size() == 7);
  CHECK(sd.count("roi_min") == 1);
  CHECK(t.get("blocks.1.bias").is_same(t.blocks->operator[](1).bias));
  CHECK_THROWS_AS(t.get("blocks.2.bias"), std::out_of_range);
}

TEST_CASE("nn/load_state_dict copies into the existing tensors") {
  Tree t;
  Tensor before = t.head->weight;
  auto sd = t.state_dict();
  std::map<std::string, Tensor> values;
  for (auto& [n, v] : sd) values[n] = full(v.shape(), 7.0, DType::f64);  // dtype converts
  t.load_state_dict(values);
  CHECK(t.head->weight.is_same(before));
  CHECK(to_vector(t.head->weight) == std::vector<double>(6, 7.0));
  CHECK(t.head->weight.requires_grad());
}

TEST_CASE("nn/load_state_dict lists every problem") {
  Tree t;
  auto sd = t.state_dict();
  sd.erase("head.bias");
  sd["blocks.0.weight"] = zeros({3, 3});
  sd["extra.weight"] = zeros({1});
  try {
    t.load_state_dict(sd, "ckpt.safetensors");
    FAIL("expected an error");
  } catch (const std::runtime_error& e) {
    const std::string msg = e.what();
    CHECK(msg.find("ckpt.safetensors") != std::string::npos);
    CHECK(msg.find("missing keys:\n    head.bias") != std::string::npos);
    CHECK(msg.find("unexpected keys:\n    extra.weight") != std::string::npos);
    CHECK(msg.find("blocks.0.weight: expected [2, 3], found [3, 3]") != std::string::npos);
  }
}

TEST_CASE("nn/freeze keeps the name, drops the gradient") {
  Tree t;
  t.freeze("head.weight");
  CHECK_FALSE(t.head->weight.requires_grad());
  CHECK(t.num_parameters(true) == 3 * 8 - 6);
  CHECK(t.state_dict().count("head.weight") == 1);
  backward(sum(t.head->bias * 2.0 + sum(t.head->weight)));
  CHECK_FALSE(t.head->weight.grad().defined());
  CHECK(t.head->bias.grad().defined());
  CHECK_THROWS_AS(t.freeze("nope"), std::out_of_range);
  t.unfreeze();
  CHECK(t.head->weight.requires_grad());
}

TEST_CASE("nn/train and eval reach every module") {
  Tree t;
  t.eval();
  for (auto& [n, m] : t.named_modules()) CHECK_FALSE(m->is_training());
  t.train();
  CHECK(t.blocks->operator[](0).is_training());
}
