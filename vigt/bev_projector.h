#pragma once
// The implicit BEV projector: learned BEV queries cross-attend to the camera tokens twice
// (vigt-reference.md 2.4). Names match "model.encoder.latent_encoder.projectors.{p}.".
#include <memory>
#include <tuple>
#include <vector>

#include "nn/constant_cache.h"
#include "nn/layers.h"
#include "vigt/config.h"

namespace vigt::model {

// X <- X + MHA(LN_q(X), LN_kv(KV), LN_kv(KV))   (official: "<name>.0.module.module.{q_norm,kv_norm,attention.attention}")
// X <- X + L3(GELU(L1(LN(X))))                   (official: "<name>.1.module.module.{0,1,3}", MLP ratio 1)
class CrossAttentionLayer : public nn::Module {
 public:
  CrossAttentionLayer(int64_t dim, int64_t heads, Generator& gen);
  // x [B, Q, E] queries; kv [B, L, E]; key_padding_mask u8 [B, L] (1 = padding) or undefined;
  // score_bias [B, Q, L] (BevProjector::routing_scores) or undefined.
  Tensor forward(const Tensor& x, const Tensor& kv, const Tensor& key_padding_mask, const Tensor& score_bias = Tensor()) const;
  std::shared_ptr<nn::LayerNorm> q_norm, kv_norm, mlp_norm;
  std::shared_ptr<nn::MultiheadAttention> attention;
  std::shared_ptr<nn::Linear> mlp_fc1, mlp_fc2;
};

// The optional self-attention block (use_sa; off in the release): pre-LN self-attention + MLP.
class SelfAttentionLayer : public nn::Module {
 public:
  SelfAttentionLayer(int64_t dim, int64_t heads, Generator& gen);
  Tensor forward(const Tensor& x) const;
  std::shared_ptr<nn::LayerNorm> norm, mlp_norm;
  std::shared_ptr<nn::MultiheadAttention> attention;
  std::shared_ptr<nn::Linear> mlp_fc1, mlp_fc2;
};

// One camera's place in a sample's token sequence: its rig slot and its patch grid (its tokens are
// the grid row-major, then its CLS token).
struct CameraGrid {
  int64_t slot = 0, grid_h = 0, grid_w = 0;
};

class BevProjector : public nn::Module {
 public:
  BevProjector(const ViGTConfig& c, Generator& gen);
  // kv [B, L, E] camera tokens of one tapped layer -> BEV tokens [B, Qh*Qw, E], query q = Qw*row + col.
  // extra_queries [B, X, E] (the release's camera-token queries) are appended after the BEV queries
  // and returned after them: the result is then [B, Qh*Qw + X, E]. layout: per sample its cameras in
  // token order, needed with the routing bias (config.projector_routing_bias).
  Tensor forward(const Tensor& kv, const Tensor& key_padding_mask, const Tensor& extra_queries = Tensor(),
                 const std::vector<std::vector<CameraGrid>>& layout = {}) const;
  // The routing prior [B, Q, L]: query q's score for a patch of the camera in slot s at column j is
  // routing_bias[q, s, :] linearly interpolated at (j + 0.5) / grid_w across the bins (every row the
  // same: the depth is for the attention to find); 0 for CLS tokens and padding.
  Tensor routing_scores(const std::vector<std::vector<CameraGrid>>& layout, int64_t L) const;
  Tensor bev_queries;  // [Qh*Qw, E], N(0, 1)
  // Not in the release (config.projector_routing_bias): [Qh*Qw, slots, bins], zeros at the start, so a
  // fresh model attends exactly as without it. Where each BEV cell looks in each camera slot, learned
  // directly instead of through q . k: with a from-scratch ViT the projectors of the 3000-sample runs
  // had not learned it (docs/learning.md). Calibration-free like the slot embedding: only the rig order.
  Tensor routing_bias;
  std::shared_ptr<CrossAttentionLayer> attn_1, attn_2;
  std::shared_ptr<SelfAttentionLayer> self_attn;  // only when use_sa

 private:
  // [bins, grid_w]: column j's interpolation weights over the bins, per (bins, grid_w, dtype, device).
  nn::ConstantCache<std::tuple<int64_t, int64_t, DType, Device>, Tensor> column_weights_;
};

}  // namespace vigt::model
