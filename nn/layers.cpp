#include "nn/layers.h"

#include <cmath>

#include "autograd/ops/ops.h"
#include "nn/init.h"

namespace vigt::nn {

Linear::Linear(int64_t in_features, int64_t out_features, bool with_bias, Generator& gen) {
  weight = register_parameter("weight", empty({out_features, in_features}));
  init::kaiming_uniform_default_(weight, gen);
  if (with_bias) {
    bias = register_parameter("bias", empty({out_features}));
    init::bias_default_(bias, in_features, gen);
  }
}

Tensor Linear::forward(const Tensor& x) const { return linear(x, weight, bias); }

LayerNorm::LayerNorm(int64_t dim, double eps) : eps(eps) {
  weight = register_parameter("weight", ones({dim}));
  bias = register_parameter("bias", zeros({dim}));
}

Tensor LayerNorm::forward(const Tensor& x) const { return layer_norm(x, weight, bias, eps); }

Conv2d::Conv2d(int64_t in_channels, int64_t out_channels, int64_t kernel, int64_t stride, int64_t padding, bool with_bias, Generator& gen)
    : stride(stride), padding(padding) {
  weight = register_parameter("weight", empty({out_channels, in_channels, kernel, kernel}));
  init::kaiming_uniform_default_(weight, gen);
  if (with_bias) {
    bias = register_parameter("bias", empty({out_channels}));
    init::bias_default_(bias, in_channels * kernel * kernel, gen);
  }
}

Tensor Conv2d::forward(const Tensor& x) const { return conv2d(x, weight, bias, {stride, stride}, {padding, padding}); }

ConvTranspose2d::ConvTranspose2d(int64_t in_channels, int64_t out_channels, int64_t kernel, int64_t stride, int64_t padding, bool with_bias, Generator& gen)
    : stride(stride), padding(padding) {
  weight = register_parameter("weight", empty({in_channels, out_channels, kernel, kernel}));
  init::kaiming_uniform_default_(weight, gen);  // fan_in from dim 1 (out channels), as PyTorch
  if (with_bias) {
    bias = register_parameter("bias", empty({out_channels}));
    init::bias_default_(bias, init::fans(weight).first, gen);
  }
}

Tensor ConvTranspose2d::forward(const Tensor& x) const { return conv_transpose2d(x, weight, bias, {stride, stride}, {padding, padding}); }

MultiheadAttention::MultiheadAttention(int64_t embed_dim, int64_t num_heads, Generator& gen) : embed_dim(embed_dim), num_heads(num_heads) {
  if (embed_dim % num_heads != 0)
    throw std::invalid_argument("MultiheadAttention: embed_dim " + std::to_string(embed_dim) + " is not divisible by num_heads " + std::to_string(num_heads));
  in_proj_weight = register_parameter("in_proj_weight", empty({3 * embed_dim, embed_dim}));
  init::xavier_uniform_(in_proj_weight, gen);
  in_proj_bias = register_parameter("in_proj_bias", zeros({3 * embed_dim}));
  out_proj = register_module("out_proj", std::make_shared<Linear>(embed_dim, embed_dim, true, gen));
  init::zeros_(out_proj->bias);
}

Tensor MultiheadAttention::forward(const Tensor& query, const Tensor& key, const Tensor& value, const Tensor& key_padding_mask,
                                   const Tensor& score_bias) const {
  const int64_t E = embed_dim, H = num_heads, D = E / H;
  const int64_t B = query.size(0), Lq = query.size(1), Lk = key.size(1);
  // The packed projection, sliced without copies: rows [0,E) = Wq, [E,2E) = Wk, [2E,3E) = Wv.
  Tensor q = linear(query, narrow(in_proj_weight, 0, 0, E), narrow(in_proj_bias, 0, 0, E));       // [B, Lq, E]
  Tensor k = linear(key, narrow(in_proj_weight, 0, E, E), narrow(in_proj_bias, 0, E, E));         // [B, Lk, E]
  Tensor v = linear(value, narrow(in_proj_weight, 0, 2 * E, E), narrow(in_proj_bias, 0, 2 * E, E));  // [B, Lk, E]
  q = permute(reshape(q, {B, Lq, H, D}), {0, 2, 1, 3});                                            // [B, H, Lq, D]
  k = permute(reshape(k, {B, Lk, H, D}), {0, 2, 1, 3});                                            // [B, H, Lk, D]
  v = permute(reshape(v, {B, Lk, H, D}), {0, 2, 1, 3});                                            // [B, H, Lk, D]
  const double scale = 1.0 / std::sqrt(double(D));
  Tensor o = score_bias.defined() ? attention_composed(q, k, v, key_padding_mask, scale, score_bias)  // [B, H, Lq, D]
                                  : attention(q, k, v, key_padding_mask, scale);
  o = reshape(permute(o, {0, 2, 1, 3}), {B, Lq, E});                                               // [B, Lq, E]
  return out_proj->forward(o);                                                                     // [B, Lq, E]
}

LayerScale::LayerScale(int64_t dim, double init_value) { gamma = register_parameter("gamma", full({dim}, init_value)); }

Tensor LayerScale::forward(const Tensor& x) const { return x * gamma; }

Mlp::Mlp(int64_t in_features, int64_t hidden_features, Generator& gen) {
  fc1 = register_module("fc1", std::make_shared<Linear>(in_features, hidden_features, true, gen));
  fc2 = register_module("fc2", std::make_shared<Linear>(hidden_features, in_features, true, gen));
}

Tensor Mlp::forward(const Tensor& x) const { return fc2->forward(gelu(fc1->forward(x))); }

ResidualFullyConnected::ResidualFullyConnected(int64_t dim, Generator& gen) {
  fc1 = register_module("fc1", std::make_shared<Linear>(dim, dim, true, gen));
  fc2 = register_module("fc2", std::make_shared<Linear>(dim, dim, true, gen));
  init::zeros_(fc2->weight);
}

Tensor ResidualFullyConnected::forward(const Tensor& x) const {
  Tensor r = relu(x);                                      // the official in-place ReLU: the skip sees relu(x)
  return r + fc2->forward(relu(fc1->forward(r)));
}

}  // namespace vigt::nn
