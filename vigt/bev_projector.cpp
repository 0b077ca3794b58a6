#include "vigt/bev_projector.h"

#include <algorithm>
#include <stdexcept>
#include <string>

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

Tensor CrossAttentionLayer::forward(const Tensor& x, const Tensor& kv, const Tensor& key_padding_mask, const Tensor& score_bias) const {
  Tensor kvn = kv_norm->forward(kv);                                                    // [B, L, E]
  Tensor h = x + attention->forward(q_norm->forward(x), kvn, kvn, key_padding_mask, score_bias);  // [B, Q, E]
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
  if (c.projector_routing_bias) routing_bias = register_parameter("routing_bias", zeros({Q, kMaxCameraSlots, c.projector_routing_bins}));
}

Tensor BevProjector::routing_scores(const std::vector<std::vector<CameraGrid>>& layout, int64_t L) const {
  const int64_t Q = routing_bias.size(0), S = routing_bias.size(1), U = routing_bias.size(2);
  const DType dtype = routing_bias.dtype();
  const Device device = routing_bias.device();
  std::vector<Tensor> per_sample;
  for (const auto& cameras : layout) {
    std::vector<Tensor> parts;
    int64_t len = 0;
    for (const CameraGrid& g : cameras) {
      if (g.slot < 0 || g.slot >= S) throw std::invalid_argument("BevProjector: camera slot " + std::to_string(g.slot) + " outside [0, " + std::to_string(S) + ")");
      const Tensor w = column_weights_.get({U, g.grid_w, dtype, device}, [&] {
        std::vector<double> m(size_t(U * g.grid_w), 0.0);  // bin centres at (b + 0.5) / U; clamped at the edges
        for (int64_t j = 0; j < g.grid_w; ++j) {
          const double t = std::clamp((double(j) + 0.5) / double(g.grid_w) * double(U) - 0.5, 0.0, double(U - 1));
          const int64_t b0 = std::min<int64_t>(int64_t(t), U - 1), b1 = std::min<int64_t>(b0 + 1, U - 1);
          m[size_t(b0 * g.grid_w + j)] += 1.0 - (t - double(b0));
          m[size_t(b1 * g.grid_w + j)] += t - double(b0);
        }
        return on_device(from_vector(m, {U, g.grid_w}, dtype), device);
      });
      Tensor columns = matmul(select(routing_bias, 1, g.slot), w);                                 // [Q, grid_w]
      parts.push_back(reshape(expand(unsqueeze(columns, 1), {Q, g.grid_h, g.grid_w}), {Q, g.grid_h * g.grid_w}));  // [Q, patches]
      parts.push_back(zeros({Q, 1}, dtype, device));                                              // its CLS token
      len += g.grid_h * g.grid_w + 1;
    }
    if (len > L) throw std::invalid_argument("BevProjector: the camera layout holds more tokens than kv");
    if (len < L) parts.push_back(zeros({Q, L - len}, dtype, device));                             // padding
    per_sample.push_back(concat(parts, 1));                                                       // [Q, L]
  }
  return stack(per_sample, 0);                                                                    // [B, Q, L]
}

Tensor BevProjector::forward(const Tensor& kv, const Tensor& key_padding_mask, const Tensor& extra_queries,
                             const std::vector<std::vector<CameraGrid>>& layout) const {
  const int64_t B = kv.size(0);
  Tensor x = expand(unsqueeze(bev_queries, 0), {B, bev_queries.size(0), bev_queries.size(1)});  // [B, Q, E]
  if (extra_queries.defined()) x = concat({x, extra_queries}, 1);                                // [B, Q + X, E]
  Tensor prior;
  if (routing_bias.defined()) {
    if (int64_t(layout.size()) != B) throw std::invalid_argument("BevProjector: the routing bias needs each sample's camera layout");
    prior = routing_scores(layout, kv.size(1));                                                  // [B, Q, L]
  }
  x = attn_1->forward(x, kv, key_padding_mask, prior);                                           // [B, Q, E]
  if (self_attn) x = self_attn->forward(x);                                                      // [B, Q, E]
  return attn_2->forward(x, kv, key_padding_mask, prior);                                        // [B, Q, E]
}

}  // namespace vigt::model
