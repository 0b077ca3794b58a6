#pragma once
// The implicit BEV projector: learned BEV queries cross-attend to the camera tokens twice
// (vigt-reference.md 2.4). Names match "model.encoder.latent_encoder.projectors.{p}.".
#include <memory>

#include "nn/layers.h"
#include "vigt/config.h"

namespace vigt::model {

// X <- X + MHA(LN_q(X), LN_kv(KV), LN_kv(KV))   (official: "<name>.0.module.module.{q_norm,kv_norm,attention.attention}")
// X <- X + L3(GELU(L1(LN(X))))                   (official: "<name>.1.module.module.{0,1,3}", MLP ratio 1)
class CrossAttentionLayer : public nn::Module {
 public:
  CrossAttentionLayer(int64_t dim, int64_t heads, Generator& gen);
  // x [B, Q, E] queries; kv [B, L, E]; key_padding_mask u8 [B, L] (1 = padding) or undefined.
  Tensor forward(const Tensor& x, const Tensor& kv, const Tensor& key_padding_mask) const;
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

class BevProjector : public nn::Module {
 public:
  BevProjector(const ViGTConfig& c, Generator& gen);
  // kv [B, L, E] camera tokens of one tapped layer -> BEV tokens [B, Qh*Qw, E], query q = Qw*row + col.
  // extra_queries [B, X, E] (the release's camera-token queries) are appended after the BEV queries
  // and returned after them: the result is then [B, Qh*Qw + X, E].
  Tensor forward(const Tensor& kv, const Tensor& key_padding_mask, const Tensor& extra_queries = Tensor()) const;
  Tensor bev_queries;  // [Qh*Qw, E], N(0, 1)
  std::shared_ptr<CrossAttentionLayer> attn_1, attn_2;
  std::shared_ptr<SelfAttentionLayer> self_attn;  // only when use_sa
};

}  // namespace vigt::model
