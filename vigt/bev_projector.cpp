#include "vigt/bev_projector.h"

#include "autograd/ops/ops.h"
#include "nn/init.h"

namespace vigt::model {

CrossAttentionLayer::CrossAttentionLayer(int64_t dim, int64_t heads, Generator& gen) {
  // The official block is Sequential(Residual(LayerScale(CrossAttention)), Residual(LayerScale(MLP)))
  // with LayerScale disabled: the wrappers hold no parameters, only names.
  q_norm = register_module_at("0.module.module.q_norm", std::make_shared<nn::LayerNorm>(dim, 1e-5));
  kv_norm = register_module_at("0.module.module.kv_norm", std::make_shared<nn::LayerNorm>(dim, 1e-5));
  attention = register_module_at("0.module.module.attention.attention", std::make_shared<nn::MultiheadAttention>(dim, heads, gen));
  mlp_norm = register_module_at("1.module.module.0", std::make_shared<nn::LayerNorm>(dim, 1e-5));
  mlp_fc1 = register_module_at("1.module.module.1", std::make_shared<nn::Linear>(dim, dim, true, gen));
  mlp_fc2 = register_module_at("1.module.module.3", std::make_shared<nn::Linear>(dim, dim, true, gen));
}

Tensor CrossAttentionLayer::forward(const Tensor& x, const Tensor& kv, const Tensor& key_padding_mask) const {
  Tensor kvn = kv_norm->forward(kv);                                                    // [B, L, E]
  Tensor h = x + attention->forward(q_norm->forward(x), kvn, kvn, key_padding_mask);    // [B, Q, E]
  return h + mlp_fc2->forward(gelu(mlp_fc1->forward(mlp_norm->forward(h))));            // [B, Q, E]
}

SelfAttentionLayer::SelfAttentionLayer(int64_t dim, int64_t heads, Generator& gen) {
  norm = register_module_at("0.module.module.norm", std::make_shared<nn::LayerNorm>(dim, 1e-5));
  attention = register_module_at("0.module.module.attention.attention", std::make_shared<nn::MultiheadAttention>(dim, heads, gen));
  mlp_norm = register_module_at("1.module.module.0", std::make_shared<nn::LayerNorm>(dim, 1e-5));
  mlp_fc1 = register_module_at("1.module.module.1", std::make_shared<nn::Linear>(dim, dim, true, gen));
  mlp_fc2 = register_module_at("1.module.module.3", std::make_shared<nn::Linear>(dim, dim, true, gen));
}

Tensor SelfAttentionLayer::forward(const Tensor& x) const {
  Tensor n = norm->forward(x);                                                          // [B, Q, E]
  Tensor h = x + attention->forward(n, n, n);                                           // [B, Q, E]
  return h + mlp_fc2->forward(gelu(mlp_fc1->forward(mlp_norm->forward(h))));            // [B, Q, E]
}

BevProjector::BevProjector(const ViGTConfig& c, Generator& gen) {
  const int64_t E = c.cam2bev_feature_size, Q = c.cam2bev_bev_shape[0] * c.cam2bev_bev_shape[1];
  bev_queries = register_parameter("bev_queries", empty({Q, E}));
  nn::init::normal_(bev_queries, 0, 1, gen);
  attn_1 = register_module("attn_1", std::make_shared<CrossAttentionLayer>(E, c.projector_heads[0], gen));
  if (c.cam2bev_use_sa) self_attn = register_module("self_attn", std::make_shared<SelfAttentionLayer>(E, c.projector_heads[1], gen));
  attn_2 = register_module("attn_2", std::make_shared<CrossAttentionLayer>(E, c.projector_heads[1], gen));
}

Tensor BevProjector::forward(const Tensor& kv, const Tensor& key_padding_mask, const Tensor& extra_queries) const {
  const int64_t B = kv.size(0);
  Tensor x = expand(unsqueeze(bev_queries, 0), {B, bev_queries.size(0), bev_queries.size(1)});  // [B, Q, E]
  if (extra_queries.defined()) x = concat({x, extra_queries}, 1);                                // [B, Q + X, E]
  x = attn_1->forward(x, kv, key_padding_mask);                                                  // [B, Q, E]
  if (self_attn) x = self_attn->forward(x);                                                      // [B, Q, E]
  return attn_2->forward(x, kv, key_padding_mask);                                               // [B, Q, E]
}

}  // namespace vigt::model
