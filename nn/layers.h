#pragma once
// The building blocks, each named and laid out exactly like its torch.nn counterpart so that a
// PyTorch state dict loads without renaming. Every constructor initialises as PyTorch does by
// default (kaiming-uniform weights, fan-in-uniform biases) from the given generator.
#include <array>
#include <memory>

#include "nn/module.h"
#include "tensor/random.h"

namespace vigt::nn {

// y = x W^T + b.   weight [out, in], bias [out] (optional).
class Linear : public Module {
 public:
  Linear(int64_t in_features, int64_t out_features, bool bias, Generator& gen);
  Tensor forward(const Tensor& x) const;  // x [..., in] -> [..., out]
  Tensor weight, bias;
};

// Over the last dim; weight/bias [dim] (elementwise affine on, as torch's default).
class LayerNorm : public Module {
 public:
  explicit LayerNorm(int64_t dim, double eps = 1e-5);
  Tensor forward(const Tensor& x) const;
  Tensor weight, bias;
  double eps;
};

// weight [out, in, kh, kw], bias [out] (optional).
class Conv2d : public Module {
 public:
  Conv2d(int64_t in_channels, int64_t out_channels, int64_t kernel, int64_t stride, int64_t padding, bool bias, Generator& gen);
  Tensor forward(const Tensor& x) const;  // [N, in, H, W] -> [N, out, Ho, Wo]
  Tensor weight, bias;
  int64_t stride, padding;
};

// weight [in, out, kh, kw] (PyTorch's transposed layout), bias [out] (optional).
class ConvTranspose2d : public Module {
 public:
  ConvTranspose2d(int64_t in_channels, int64_t out_channels, int64_t kernel, int64_t stride, int64_t padding, bool bias, Generator& gen);
  Tensor forward(const Tensor& x) const;
  Tensor weight, bias;
  int64_t stride, padding;
};

// torch.nn.MultiheadAttention(embed_dim, num_heads, batch_first=True) with kdim = vdim = embed_dim:
// in_proj_weight [3E, E] = rows [Wq; Wk; Wv], in_proj_bias [3E], out_proj (Linear E -> E).
// PyTorch's init: xavier-uniform in_proj_weight, zero biases.
class MultiheadAttention : public Module {
 public:
  MultiheadAttention(int64_t embed_dim, int64_t num_heads, Generator& gen);
  // query [B, Lq, E], key/value [B, Lk, E], key_padding_mask u8 [B, Lk] (1 = ignore) or undefined;
  // score_bias [B, Lq, Lk] added to every head's scores (then the composed attention runs) or undefined.
  Tensor forward(const Tensor& query, const Tensor& key, const Tensor& value, const Tensor& key_padding_mask = Tensor(),
                 const Tensor& score_bias = Tensor()) const;
  int64_t embed_dim, num_heads;
  Tensor in_proj_weight, in_proj_bias;
  std::shared_ptr<Linear> out_proj;
};

// x * gamma, gamma [dim] (DINOv2's LayerScale, key "gamma").
class LayerScale : public Module {
 public:
  LayerScale(int64_t dim, double init_value);
  Tensor forward(const Tensor& x) const;
  Tensor gamma;
};

// fc2(gelu(fc1(x))): DINOv2's Mlp (keys fc1, fc2).
class Mlp : public Module {
 public:
  Mlp(int64_t in_features, int64_t hidden_features, Generator& gen);
  Tensor forward(const Tensor& x) const;
  std::shared_ptr<Linear> fc1, fc2;
};

// ViGT's ResidualFullyConnected (ConvONet's ResnetBlockFC with an in-place ReLU on the input):
//   y = relu(x) + fc2(relu(fc1(relu(x))))     (vigt-reference.md 2.9: the skip carries relu(x))
// fc2's weight starts at zero, as ConvONet does.
class ResidualFullyConnected : public Module {
 public:
  ResidualFullyConnected(int64_t dim, Generator& gen);
  Tensor forward(const Tensor& x) const;
  std::shared_ptr<Linear> fc1, fc2;
};

}  // namespace vigt::nn
