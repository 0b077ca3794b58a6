// Derivation: docs/derivations/adamw.md
#include "nn/optim.h"

#include <cmath>
#include <sstream>
#include <stdexcept>

#include "autograd/grad_mode.h"
#include "autograd/ops/elementwise.h"
#include "kernels/cpu/adamw.h"
#include "kernels/cpu/reduce.h"
#include "kernels/cuda/adamw.h"
#include "kernels/cuda/reduce.h"

namespace vigt::nn {

namespace {
bool is_no_decay(const std::string& name, const Tensor& t) {
  if (t.dim() <= 1) return true;
  for (const char* token : {"cls_token", "mask_token", "pos_embed", "bev_queries", "slot_embed", "routing_bias"})
    if (name.find(token) != std::string::npos) return true;
  return false;
}
}  // namespace

std::vector<ParamGroup> decay_groups(const Module& model, double weight_decay) {
  ParamGroup decay{{}, weight_decay}, no_decay{{}, 0.0};
  for (auto& [name, t] : model.named_parameters(/*trainable_only=*/true))
    (is_no_decay(name, t) ? no_decay : decay).params.emplace_back(name, t);
  return {decay, no_decay};
}

std::vector<ParamGroup> single_group(const Module& model, double weight_decay) {
  return {ParamGroup{model.named_parameters(true), weight_decay}};
}

AdamW::AdamW(std::vector<ParamGroup> groups, AdamWConfig config) : groups_(std::move(groups)), config_(config) {
  for (const ParamGroup& g : groups_)
    for (const auto& [name, p] : g.params) {
      if (p.dtype() != DType::f32) throw std::invalid_argument("AdamW: parameter " + name + " is " + dtype_name(p.dtype()) + "; master weights are f32");
      slots_.push_back({p, zeros(p.shape(), DType::f32, p.device()), zeros(p.shape(), DType::f32, p.device()), name, g.weight_decay});
    }
}

void AdamW::step(double lr) {
  NoGradGuard no_grad;
  ++steps_;
  const cpu::AdamWStep base{lr, config_.beta1, config_.beta2, config_.eps, 0.0, steps_};
  std::vector<cuda::AdamWTensors> on_gpu;  // every device parameter in one fused launch
  for (Slot& s : slots_) {
    Tensor g = s.param.grad();
    if (!g.defined()) continue;
    if (!g.is_contiguous()) g = contiguous_copy(g);
    if (s.param.device() == Device::cuda) {
      on_gpu.push_back({s.param, g, s.exp_avg, s.exp_avg_sq, s.weight_decay});
      continue;
    }
    cpu::AdamWStep st = base;
    st.weight_decay = s.weight_decay;
    cpu::adamw_update(st, s.param, g, s.exp_avg, s.exp_avg_sq);
  }
  if (!on_gpu.empty()) cuda::adamw_update_multi(base, on_gpu);
}

void AdamW::zero_grad() {
  for (Slot& s : slots_) s.param.set_grad(Tensor());
}

std::map<std::string, Tensor> AdamW::state() const {
  std::map<std::string, Tensor> out;
  for (const Slot& s : slots_) {
    out["exp_avg/" + s.name] = s.exp_avg;
    out["exp_avg_sq/" + s.name] = s.exp_avg_sq;
  }
  return out;
}

void AdamW::load_state(const std::map<std::string, Tensor>& state, int64_t steps_taken) {
  std::ostringstream problems;
  for (const Slot& s : slots_)
    for (const std::string& key : {"exp_avg/" + s.name, "exp_avg_sq/" + s.name}) {
      auto it = state.find(key);
      if (it == state.end()) problems << "\n  missing " << key;
      else if (it->second.shape() != s.param.shape()) problems << "\n  " << key << ": expected " << shape_str(s.param.shape()) << ", found " << shape_str(it->second.shape());
    }
  if (state.size() != 2 * slots_.size()) problems << "\n  " << state.size() << " state tensors for " << 2 * slots_.size() << " expected";
  if (!problems.str().empty()) throw std::runtime_error("optimizer state does not match the parameters:" + problems.str());
  for (Slot& s : slots_) {
    copy_into(s.exp_avg, state.at("exp_avg/" + s.name));
    copy_into(s.exp_avg_sq, state.at("exp_avg_sq/" + s.name));
  }
  steps_ = steps_taken;
}

double WarmupCosine::lr(int64_t step) const {
  if (step < warmup_steps) return base_lr * double(step + 1) / double(warmup_steps);
  if (step >= total_steps) return min_lr;
  const double progress = double(step - warmup_steps) / double(std::max<int64_t>(1, total_steps - warmup_steps));
  return min_lr + 0.5 * (base_lr - min_lr) * (1.0 + std::cos(M_PI * progress));
}

double grad_norm(const std::vector<Tensor>& params) {
  // In double: a sum of ~4e8 squares (paper config) in f32 would lose digits. The GPU's gradients
  // are summed in one call (one wait for the device, not one per parameter), in the same order.
  double total = 0;
  std::vector<Tensor> on_gpu;
  for (const Tensor& p : params)
    if (p.grad().defined()) {
      if (p.grad().device() == Device::cuda) on_gpu.push_back(p.grad());
      else total += cpu::sum_of_squares(p.grad());
    }
  if (!on_gpu.empty()) total += cuda::sum_of_squares(on_gpu);
  return std::sqrt(total);
}

double clip_grad_norm(const std::vector<Tensor>& params, double max_norm) {
  const double norm = grad_norm(params);
  if (!std::isfinite(norm)) return norm;
  const double coef = max_norm / (norm + 1e-6);
  if (coef < 1.0) {
    NoGradGuard no_grad;
    for (const Tensor& p : params)
      if (p.grad().defined()) mul_(p.grad(), coef);
  }
  return norm;
}

}  // namespace vigt::nn
