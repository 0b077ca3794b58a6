#pragma once
// Module: a tree of named parameters, buffers and child modules, named exactly like PyTorch
// state-dict keys ("encoder.blocks.0.attn.qkv.weight"), so official checkpoints load unchanged.
//
// Parameters are leaf tensors with requires_grad; freezing one turns that off (it keeps its name
// and its place in the state dict). Buffers are state that is saved but never trained (e.g. the
// decoder's ROI bounds). Loading copies values into the existing tensors, so anything holding a
// parameter (an optimizer) keeps seeing the same tensor.
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "tensor/tensor.h"

namespace vigt::nn {

class Module {
 public:
  virtual ~Module() = default;
  Module() = default;
  Module(const Module&) = delete;
  Module& operator=(const Module&) = delete;

  // Full names ("a.b.weight") in registration order.
  std::vector<std::pair<std::string, Tensor>> named_parameters(bool trainable_only = false) const;
  std::vector<std::pair<std::string, Tensor>> named_buffers() const;
  std::vector<std::pair<std::string, Module*>> named_modules() const;  // this one first, as ""
  std::vector<Tensor> parameters(bool trainable_only = false) const;
  int64_t num_parameters(bool trainable_only = false) const;

  // Parameters and buffers by full name.
  std::map<std::string, Tensor> state_dict() const;
  // Copies every entry of `state` into the tensor of the same name. Missing or unexpected keys and
  // shape mismatches throw one error listing all of them (prefixed by `source`, e.g. the file).
  // Dtypes convert (an f16 checkpoint loads into f32 parameters).
  void load_state_dict(const std::map<std::string, Tensor>& state, const std::string& source = "state dict");

  // Training mode (dropout-like behaviour; ViGT has none, but modules may ask).
  void train(bool on = true);
  void eval() { train(false); }
  bool is_training() const { return training_; }

  // requires_grad off for the parameter with this full name ("" = every parameter of this module).
  void freeze(const std::string& name = "");
  void unfreeze(const std::string& name = "");
  // Moves every parameter and buffer to `device` (keeping names and requires_grad).
  void to(Device device);

  // The parameter or buffer with this full name; throws listing nothing but the missing name.
  Tensor get(const std::string& full_name) const;

 protected:
  // Registration, in the order PyTorch's __init__ would do it (state-dict order follows it).
  const Tensor& register_parameter(const std::string& name, Tensor value, bool trainable = true);
  const Tensor& register_buffer(const std::string& name, Tensor value);
  template <typename M>
  std::shared_ptr<M> register_module(const std::string& name, std::shared_ptr<M> module) {
    for (const auto& [n, c] : children_)
      if (n == name) throw std::logic_error("register_module: '" + name + "' registered twice");
    children_.emplace_back(name, module);
    return module;
  }
  // Registers `module` under a dotted path ("0.module.module"), creating empty containers for
  // the intermediate names. The official code wraps blocks in Sequential / residual / LayerScale
  // wrappers that carry no parameters of their own; this reproduces their names without them.
  template <typename M>
  std::shared_ptr<M> register_module_at(const std::string& path, std::shared_ptr<M> module) {
    const size_t dot = path.find('.');
    if (dot == std::string::npos) return register_module(path, std::move(module));
    return container(path.substr(0, dot))->register_module_at(path.substr(dot + 1), std::move(module));
  }

 private:
  Module* container(const std::string& name);  // child `name`, created empty if absent
  void collect(const std::string& prefix, std::vector<std::pair<std::string, Module*>>& out) const;
  Tensor* find(const std::string& full_name);

  std::vector<std::pair<std::string, Tensor>> parameters_;
  std::vector<std::pair<std::string, Tensor>> buffers_;
  std::vector<std::pair<std::string, std::shared_ptr<Module>>> children_;
  bool training_ = true;
};

// An ordered list of children named "0", "1", ... (torch.nn.ModuleList / Sequential naming).
template <typename M>
class ModuleList : public Module {
 public:
  std::shared_ptr<M> append(std::shared_ptr<M> m) {
    items_.push_back(register_module(std::to_string(items_.size()), std::move(m)));
    return items_.back();
  }
  size_t size() const { return items_.size(); }
  M& operator[](size_t i) const { return *items_.at(i); }
  auto begin() const { return items_.begin(); }
  auto end() const { return items_.end(); }

 private:
  std::vector<std::shared_ptr<M>> items_;
};

}  // namespace vigt::nn
