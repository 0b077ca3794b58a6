#include "vigt/image_encoder.h"

#include <cmath>

#include "autograd/grad_mode.h"
#include "autograd/ops/ops.h"
#include "nn/init.h"

namespace vigt::model {

VitAttention::VitAttention(int64_t dim, int64_t heads, Generator& gen) : heads(heads) {
  qkv = register_module("qkv", std::make_shared<nn::Linear>(dim, 3 * dim, true, gen));
  proj = register_module("proj", std::make_shared<nn::Linear>(dim, dim, true, gen));
}

Tensor VitAttention::forward(const Tensor& x) const {
  const int64_t B = x.size(0), N = x.size(1), E = x.size(2), D = E / heads;
  // CPU: the fused kernel straight on the packed projection (no select/permute copies; bitwise the same values).
  if (x.device() == Device::cpu && (x.dtype() == DType::f32 || x.dtype() == DType::f64))
    return proj->forward(attention_qkv(qkv->forward(x), heads, Tensor(), 1.0 / std::sqrt(double(D))));  // [B, N, E]
  Tensor t = reshape(qkv->forward(x), {B, N, 3, heads, D});            // [B, N, 3, H, D]
  t = permute(t, {2, 0, 3, 1, 4});                                     // [3, B, H, N, D] (a view)
  Tensor o = attention(select(t, 0, 0), select(t, 0, 1), select(t, 0, 2), Tensor(), 1.0 / std::sqrt(double(D)));  // [B, H, N, D]
  o = reshape(permute(o, {0, 2, 1, 3}), {B, N, E});                    // [B, N, E]
  return proj->forward(o);                                             // [B, N, E]
}

VitBlock::VitBlock(const BackboneConfig& c, Generator& gen) {
  const int64_t E = c.embed_dim;
  norm1 = register_module("norm1", std::make_shared<nn::LayerNorm>(E, c.ln_eps));
  attn = register_module("attn", std::make_shared<VitAttention>(E, c.num_heads, gen));
  ls1 = register_module("ls1", std::make_shared<nn::LayerScale>(E, c.init_values));
  norm2 = register_module("norm2", std::make_shared<nn::LayerNorm>(E, c.ln_eps));
  mlp = register_module("mlp", std::make_shared<nn::Mlp>(E, int64_t(double(E) * c.mlp_ratio), gen));
  ls2 = register_module("ls2", std::make_shared<nn::LayerScale>(E, c.init_values));
}

Tensor VitBlock::forward(const Tensor& x) const {
  Tensor h = x + ls1->forward(attn->forward(norm1->forward(x)));  // [B, N, E]
  return h + ls2->forward(mlp->forward(norm2->forward(h)));       // [B, N, E]
}

Backbone::Backbone(const BackboneConfig& c, Generator& gen) : config(c) {
  const int64_t E = c.embed_dim, M = c.pos_grid();
  // Registration order follows DINOv2's __init__ (the state-dict order).
  cls_token = register_parameter("cls_token", empty({1, 1, E}), /*trainable=*/false);
  pos_embed = register_parameter("pos_embed", empty({1, 1 + M * M, E}));
  mask_token = register_parameter("mask_token", zeros({1, E}), /*trainable=*/false);
  nn::init::trunc_normal_(pos_embed, 0, c.pos_embed_init_std, -2, 2, gen);
  nn::init::normal_(cls_token, 0, 1e-6, gen);
  if (c.conv_stem.empty())
    patch_embed = register_module_at("patch_embed.proj", std::make_shared<nn::Conv2d>(3, E, c.patch_size, c.patch_size, 0, true, gen));
  else
    conv_stem = register_module("patch_embed", std::make_shared<ConvStem>(c.conv_stem, E, gen));
  blocks = register_module("blocks", std::make_shared<nn::ModuleList<VitBlock>>());
  for (int64_t i = 0; i < c.depth; ++i) blocks->append(std::make_shared<VitBlock>(c, gen));
  norm = register_module("norm", std::make_shared<nn::LayerNorm>(E, c.ln_eps));
}

ConvStem::ConvStem(const std::vector<int64_t>& channels, int64_t embed_dim, Generator& gen) {
  stem = register_module("stem", std::make_shared<nn::ModuleList<nn::Conv2d>>());
  int64_t in = 3;
  for (int64_t ch : channels) {
    stem->append(std::make_shared<nn::Conv2d>(in, ch, 3, 2, 1, true, gen));
    in = ch;
  }
  proj = register_module("stem_proj", std::make_shared<nn::Conv2d>(in, embed_dim, 1, 1, 0, true, gen));
}

Tensor ConvStem::forward(const Tensor& images) const {
  Tensor x = images;                              // [C, 3, H, W]
  for (const auto& conv : *stem) x = relu(conv->forward(x));  // [C, ch_i, H/2^(i+1), W/2^(i+1)]
  return proj->forward(x);                        // [C, E, H/s, W/s]
}

Tensor Backbone::embed_patches(const Tensor& images) const {
  return conv_stem ? conv_stem->forward(images) : patch_embed->forward(images);  // [C, E, h0, w0]
}

Tensor Backbone::interpolate_pos_encoding(int64_t h0, int64_t w0) const {
  if (autograd::grad_enabled() && pos_embed.requires_grad()) return resample_pos_encoding(h0, w0);  // training: part of the graph
  return resampled_pos_.get({h0, w0}, [&] { return resample_pos_encoding(h0, w0); },
                           {pos_embed.raw_data(), pos_embed.version()});
}

Tensor Backbone::resample_pos_encoding(int64_t h0, int64_t w0) const {
  const int64_t E = config.embed_dim, M = config.pos_grid();
  Tensor cls_pos = narrow(select(pos_embed, 0, 0), 0, 0, 1);                        // [1, E]
  Tensor grid = narrow(select(pos_embed, 0, 0), 0, 1, M * M);                       // [M*M, E]
  if (h0 == M && w0 == M) return concat({cls_pos, grid}, 0);                        // no resampling at the base size
  grid = unsqueeze(permute(reshape(grid, {M, M, E}), {2, 0, 1}), 0);               // [1, E, M, M]
  const double off = config.interpolate_offset;
  Tensor resampled = interpolate_bicubic_scale(grid, {(double(h0) + off) / double(M), (double(w0) + off) / double(M)}, false);  // [1, E, h0, w0]
  if (resampled.size(2) != h0 || resampled.size(3) != w0)
    throw std::logic_error("pos-embed resample gave " + shape_str(resampled.shape()) + " for a " + std::to_string(h0) + "x" + std::to_string(w0) + " grid");
  Tensor patches = reshape(permute(select(resampled, 0, 0), {1, 2, 0}), {h0 * w0, E});  // [h0*w0, E]
  return concat({cls_pos, patches}, 0);                                                 // [1 + h0*w0, E]
}

ImageEncoder::ImageEncoder(const ViGTConfig& c, Generator& gen) : config(c) {
  backbone = register_module("backbone", std::make_shared<Backbone>(c.backbone, gen));
  // ViGT's two CLS tokens start as copies of the pretrained CLS plus N(0, 1e-3^2) noise
  // (moge.py); from scratch: small normal values.
  cls_token = register_parameter("cls_token", empty({1, 2, c.backbone.embed_dim}));
  nn::init::normal_(cls_token, 0, 1e-3, gen);
}

Tensor ImageEncoder::prepare_tokens(const Tensor& images_in, int64_t front_index) const {
  const int64_t C = images_in.size(0), p = config.backbone.patch_size;
  const int64_t H = images_in.size(2) / p * p, W = images_in.size(3) / p * p;
  if (H == 0 || W == 0) throw std::invalid_argument("image encoder: images of " + shape_str(images_in.shape()) + " are smaller than one " + std::to_string(p) + "x" + std::to_string(p) + " patch");
  Tensor images = images_in;
  if (H != images_in.size(2) || W != images_in.size(3)) images = interpolate_bilinear_antialias(images_in, {H, W});  // [C, 3, H, W]
  const int64_t h0 = H / p, w0 = W / p, E = config.backbone.embed_dim;
  Tensor x = backbone->embed_patches(images);                                 // [C, E, h0, w0]
  x = permute(reshape(x, {C, E, h0 * w0}), {0, 2, 1});                        // [C, h0*w0, E]
  // One CLS per camera: index 1 for the front camera, 0 for the others.
  std::vector<Tensor> cls;
  Tensor other = select(cls_token, 1, 0), front = select(cls_token, 1, 1);    // [1, E] each
  for (int64_t c = 0; c < C; ++c) cls.push_back(c == front_index ? front : other);
  Tensor cls_rows = unsqueeze(concat(cls, 0), 1);                             // [C, 1, E]
  x = concat({cls_rows, x}, 1);                                               // [C, 1 + h0*w0, E]
  return x + backbone->interpolate_pos_encoding(h0, w0);                      // [C, 1 + h0*w0, E]
}

CameraTaps ImageEncoder::forward(const Tensor& images, int64_t front_index) const {
  Tensor x = prepare_tokens(images, front_index);                             // [C, L, E]
  const int64_t L = x.size(1);
  CameraTaps taps;
  for (int64_t i = 0; i < int64_t(backbone->blocks->size()); ++i) {
    x = (*backbone->blocks)[i].forward(x);                                    // [C, L, E]
    for (int64_t tap : config.intermediate_layers) {
      if (tap != i) continue;
      Tensor normed = backbone->norm->forward(x);                             // [C, L, E]
      // Official order of the tapped outputs: patch tokens first, the CLS last.
      taps.layers.push_back(concat({narrow(normed, 1, 1, L - 1), narrow(normed, 1, 0, 1)}, 1));  // [C, L, E]
    }
  }
  return taps;
}

}  // namespace vigt::model
