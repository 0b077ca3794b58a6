#pragma once
// The image encoder: a DINOv2 ViT/14 (MoGe's copy) with ViGT's two learned CLS tokens.
// Names match the official state dict under "model.encoder.cam_encoder." (vigt-reference.md 2.2).
#include <memory>
#include <tuple>
#include <utility>
#include <vector>

#include "nn/constant_cache.h"
#include "nn/layers.h"
#include "vigt/config.h"

namespace vigt::model {

// DINOv2 Attention: qkv Linear (E -> 3E, laid out [q | k | v], heads of D contiguous channels), proj.
class VitAttention : public nn::Module {
 public:
  VitAttention(int64_t dim, int64_t heads, Generator& gen);
  Tensor forward(const Tensor& x) const;  // [B, N, E] -> [B, N, E]
  int64_t heads;
  std::shared_ptr<nn::Linear> qkv, proj;
};

// x <- x + ls1(attn(norm1(x)));  x <- x + ls2(mlp(norm2(x)))
class VitBlock : public nn::Module {
 public:
  VitBlock(const BackboneConfig& c, Generator& gen);
  Tensor forward(const Tensor& x) const;
  std::shared_ptr<nn::LayerNorm> norm1, norm2;
  std::shared_ptr<VitAttention> attn;
  std::shared_ptr<nn::LayerScale> ls1, ls2;
  std::shared_ptr<nn::Mlp> mlp;
};

// The convolutional stem (BackboneConfig::conv_stem): per entry a 3x3 stride-2 convolution (padding
// 1) + ReLU, then a 1x1 convolution to the embedding width. Keys "patch_embed.stem.<i>" and
// "patch_embed.stem_proj".
class ConvStem : public nn::Module {
 public:
  ConvStem(const std::vector<int64_t>& channels, int64_t embed_dim, Generator& gen);
  Tensor forward(const Tensor& images) const;  // [C, 3, H, W] (H, W multiples of the stride) -> [C, E, H/s, W/s]
  std::shared_ptr<nn::ModuleList<nn::Conv2d>> stem;
  std::shared_ptr<nn::Conv2d> proj;
};

class Backbone : public nn::Module {
 public:
  Backbone(const BackboneConfig& c, Generator& gen);
  // images [C, 3, H, W], H and W multiples of patch_size -> patch features [C, E, H/p, W/p]
  Tensor embed_patches(const Tensor& images) const;
  // The learned position embedding resampled for an h0 x w0 patch grid: [1 + h0*w0, E]
  // (row 0 = the CLS slot). Bicubic with scale factor ((h0 + offset)/M, (w0 + offset)/M).
  // Cached per grid size while no graph goes through it (no-grad mode, or pos_embed frozen) and
  // pos_embed is unchanged (same storage, same version): inference resamples once per image size,
  // not once per forward (the resample is 41 % of the official forward's GPU time).
  Tensor interpolate_pos_encoding(int64_t h0, int64_t w0) const;
  BackboneConfig config;
  std::shared_ptr<nn::Conv2d> patch_embed;  // registered as "patch_embed.proj" (null with a conv stem)
  std::shared_ptr<ConvStem> conv_stem;      // registered as "patch_embed" (null without)
  Tensor cls_token, pos_embed, mask_token;  // cls_token and mask_token: unused by ViGT, frozen
  std::shared_ptr<nn::ModuleList<VitBlock>> blocks;
  std::shared_ptr<nn::LayerNorm> norm;

 private:
  Tensor resample_pos_encoding(int64_t h0, int64_t w0) const;
  // Per grid (h0, w0), stamped with pos_embed's storage and version when the value was made.
  nn::ConstantCache<std::tuple<int64_t, int64_t>, Tensor, std::pair<const void*, uint64_t>> resampled_pos_;
};

struct CameraTaps {
  // Per tapped layer: [C, 1 + h0*w0, E], after the final LayerNorm, ordered [patches row-major, CLS].
  std::vector<Tensor> layers;
};

class ImageEncoder : public nn::Module {
 public:
  ImageEncoder(const ViGTConfig& c, Generator& gen);
  // images [C, 3, H, W] (normalised, one size), front_index in [0, C) or -1 for none. Resizes to
  // (H//14*14, W//14*14) with antialiased bilinear when needed, then runs every camera as its own
  // sequence (attention never crosses cameras).
  CameraTaps forward(const Tensor& images, int64_t front_index) const;
  // The ViT's input tokens [C, 1 + h0*w0, E] (CLS first, position embedding added).
  Tensor prepare_tokens(const Tensor& images, int64_t front_index) const;

  ViGTConfig config;
  std::shared_ptr<Backbone> backbone;
  Tensor cls_token;  // [1, 2, E]: index 1 for the front camera, index 0 for every other
};

}  // namespace vigt::model
