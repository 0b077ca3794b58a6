#include "nn/module.h"

#include <set>
#include <sstream>
#include <stdexcept>

#include "autograd/grad_mode.h"

namespace vigt::nn {

const Tensor& Module::register_parameter(const std::string& name, Tensor value, bool trainable) {
  for (const auto& [n, t] : parameters_)
    if (n == name) throw std::logic_error("register_parameter: '" + name + "' registered twice");
  if (value.defined() && trainable) value.set_requires_grad(true);
  parameters_.emplace_back(name, value);
  return parameters_.back().second;
}

const Tensor& Module::register_buffer(const std::string& name, Tensor value) {
  buffers_.emplace_back(name, value);
  return buffers_.back().second;
}

Module* Module::container(const std::string& name) {
  for (auto& [n, c] : children_)
    if (n == name) return c.get();
  children_.emplace_back(name, std::make_shared<Module>());
  return children_.back().second.get();
}

void Module::collect(const std::string& prefix, std::vector<std::pair<std::string, Module*>>& out) const {
  out.emplace_back(prefix, const_cast<Module*>(this));
  for (const auto& [name, child] : children_) child->collect(prefix.empty() ? name : prefix + "." + name, out);
}

std::vector<std::pair<std::string, Module*>> Module::named_modules() const {
  std::vector<std::pair<std::string, Module*>> out;
  collect("", out);
  return out;
}

std::vector<std::pair<std::string, Tensor>> Module::named_parameters(bool trainable_only) const {
  std::vector<std::pair<std::string, Tensor>> out;
  for (const auto& [prefix, m] : named_modules())
    for (const auto& [name, t] : m->parameters_) {
      if (!t.defined()) continue;  // an optional parameter left out (bias=false)
      if (trainable_only && !t.requires_grad()) continue;
      out.emplace_back(prefix.empty() ? name : prefix + "." + name, t);
    }
  return out;
}

std::vector<std::pair<std::string, Tensor>> Module::named_buffers() const {
  std::vector<std::pair<std::string, Tensor>> out;
  for (const auto& [prefix, m] : named_modules())
    for (const auto& [name, t] : m->buffers_)
      if (t.defined()) out.emplace_back(prefix.empty() ? name : prefix + "." + name, t);
  return out;
}

std::vector<Tensor> Module::parameters(bool trainable_only) const {
  std::vector<Tensor> out;
  for (auto& [n, t] : named_parameters(trainable_only)) out.push_back(t);
  return out;
}

int64_t Module::num_parameters(bool trainable_only) const {
  int64_t n = 0;
  for (auto& [name, t] : named_parameters(trainable_only)) n += t.numel();
  return n;
}

std::map<std::string, Tensor> Module::state_dict() const {
  std::map<std::string, Tensor> out;
  for (auto& [n, t] : named_parameters()) out[n] = t;
  for (auto& [n, t] : named_buffers()) out[n] = t;
  return out;
}

Tensor* Module::find(const std::string& full_name) {
  for (const auto& [prefix, m] : named_modules()) {
    const std::string p = prefix.empty() ? "" : prefix + ".";
    if (full_name.compare(0, p.size(), p) != 0) continue;
    const std::string local = full_name.substr(p.size());
    for (auto& [n, t] : m->parameters_)
      if (n == local && t.defined()) return &t;
    for (auto& [n, t] : m->buffers_)
      if (n == local && t.defined()) return &t;
  }
  return nullptr;
}

Tensor Module::get(const std::string& full_name) const {
  Tensor* t = const_cast<Module*>(this)->find(full_name);
  if (!t) throw std::out_of_range("module has no parameter or buffer named '" + full_name + "'");
  return *t;
}

void Module::load_state_dict(const std::map<std::string, Tensor>& state, const std::string& source) {
  const std::map<std::string, Tensor> own = state_dict();
  std::vector<std::string> missing, unexpected, mismatched;
  for (const auto& [name, t] : own)
    if (!state.count(name)) missing.push_back(name);
  for (const auto& [name, t] : state) {
    auto it = own.find(name);
    if (it == own.end()) unexpected.push_back(name);
    else if (it->second.shape() != t.shape())
      mismatched.push_back(name + ": expected " + shape_str(it->second.shape()) + ", found " + shape_str(t.shape()));
  }
  if (!missing.empty() || !unexpected.empty() || !mismatched.empty()) {
    std::ostringstream msg;
    msg << source << " does not match the model:";
    auto list = [&](const char* what, const std::vector<std::string>& v) {
      if (v.empty()) return;
      msg << "\n  " << v.size() << " " << what << ":";
      for (const auto& s : v) msg << "\n    " << s;
    };
    list("missing keys", missing);
    list("unexpected keys", unexpected);
    list("shape mismatches", mismatched);
    throw std::runtime_error(msg.str());
  }
  NoGradGuard no_grad;
  for (const auto& [name, t] : state) {
    const Tensor& dst = own.at(name);
    copy_into(dst, on_device(t, dst.device()));
  }
}

void Module::train(bool on) {
  for (auto& [prefix, m] : named_modules()) m->training_ = on;
}

void Module::freeze(const std::string& name) {
  bool found = name.empty();
  for (auto& [n, t] : named_parameters())
    if (name.empty() || n == name) { t.set_requires_grad(false); found = true; }
  if (!found) throw std::out_of_range("freeze: no parameter named '" + name + "'");
}

void Module::unfreeze(const std::string& name) {
  bool found = name.empty();
  for (auto& [n, t] : named_parameters())
    if (name.empty() || n == name) { t.set_requires_grad(true); found = true; }
  if (!found) throw std::out_of_range("unfreeze: no parameter named '" + name + "'");
}

void Module::to(Device device) {
  // Moves the data under each existing TensorImpl, so every handle to a parameter (a module's
  // member, an optimizer) stays valid.
  auto move = [device](const Tensor& t) {
    if (!t.defined() || t.device() == device) return;
    Tensor moved = to_device(t.detach(), device);
    TensorImpl* impl = t.impl();
    impl->storage = moved.storage();
    impl->strides = moved.strides();
    impl->offset = moved.offset();
    if (impl->autograd) impl->autograd->grad = Tensor();
  };
  for (auto& [prefix, m] : named_modules()) {
    for (auto& [n, t] : m->parameters_) move(t);
    for (auto& [n, t] : m->buffers_) move(t);
  }
}

}  // namespace vigt::nn
