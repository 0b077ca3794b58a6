#pragma once
// Optimisation: AdamW with parameter groups, the warmup + cosine schedule, gradient clipping.
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "nn/module.h"

namespace vigt::nn {

struct ParamGroup {
  std::vector<std::pair<std::string, Tensor>> params;  // named, so optimizer state can be saved by name
  double weight_decay = 0.0;
};

// The paper's grouping: no decay on norms, biases, LayerScales (every parameter with <= 1 dim) and
// on learned tokens and embeddings (cls_token, mask_token, pos_embed, bev_queries); frozen
// parameters are left out.
std::vector<ParamGroup> decay_groups(const Module& model, double weight_decay);
// One group with every trainable parameter (torch.optim.AdamW(model.parameters(), ...)).
std::vector<ParamGroup> single_group(const Module& model, double weight_decay);

struct AdamWConfig {
  double lr = 1e-3, beta1 = 0.9, beta2 = 0.999, eps = 1e-8;
};

class AdamW {
 public:
  AdamW(std::vector<ParamGroup> groups, AdamWConfig config);

  // One update of every parameter that has a gradient (a parameter without one is skipped, as in
  // PyTorch). `lr` overrides config.lr for this step (the schedule's value).
  void step(double lr);
  void step() { step(config_.lr); }
  // Sets every parameter's gradient to undefined (the next backward writes fresh ones).
  void zero_grad();

  int64_t steps_taken() const { return steps_; }
  // Optimizer state by name ("exp_avg/<param>", "exp_avg_sq/<param>") for checkpoints; load_state
  // checks every name and shape.
  std::map<std::string, Tensor> state() const;
  void load_state(const std::map<std::string, Tensor>& state, int64_t steps_taken);
  const std::vector<ParamGroup>& groups() const { return groups_; }

 private:
  struct Slot {
    Tensor param, exp_avg, exp_avg_sq;
    std::string name;
    double weight_decay;
  };
  std::vector<ParamGroup> groups_;
  std::vector<Slot> slots_;
  AdamWConfig config_;
  int64_t steps_ = 0;
};

// Linear warmup to base_lr over warmup_steps (step s < warmup gets base_lr * (s+1)/warmup, so the
// first update is not wasted at lr 0), then cosine decay from base_lr to min_lr at total_steps.
struct WarmupCosine {
  double base_lr, min_lr;
  int64_t warmup_steps, total_steps;
  double lr(int64_t step) const;  // step counts from 0 (the first update uses lr(0))
};

// Scales every gradient so their global L2 norm is at most max_norm (PyTorch's clip_grad_norm_:
// coefficient max_norm / (norm + 1e-6), only when below 1). Returns the norm before clipping
// (NaN or Inf if a gradient is not finite; nothing is scaled then).
double clip_grad_norm(const std::vector<Tensor>& params, double max_norm);
double grad_norm(const std::vector<Tensor>& params);

}  // namespace vigt::nn
