#pragma once
// The DPT head as released (vigt-reference.md 2.5): four BEV token maps -> one BEV feature map.
// Names match "model.encoder.latent_decoder.dpt.".
#include <memory>
#include <tuple>
#include <vector>

#include "nn/constant_cache.h"
#include "nn/layers.h"
#include "vigt/config.h"

namespace vigt::model {

// The sin-cos UV embedding (VGGT's position_grid_to_embed on create_uv_grid) for a C x h x w map
// of an image with aspect ratio `aspect` (width / height): [C, h, w], channels
// [sin(u w_k), cos(u w_k), sin(v w_k), cos(v w_k)] with w_k = 100^(-k/(C/4)); u along w, v along h.
// Computed on the host (float32, as the official code), then placed on `device`.
Tensor sincos_uv_embedding(int64_t channels, int64_t h, int64_t w, double aspect, Device device = Device::cpu);

// relu(x) + conv2(relu(conv1(relu(x)))): the official in-place ReLU makes the skip carry relu(x).
class ResidualConvUnit : public nn::Module {
 public:
  ResidualConvUnit(int64_t features, Generator& gen);
  Tensor forward(const Tensor& x) const;
  std::shared_ptr<nn::Conv2d> conv1, conv2;
};

// out_conv(up(res2(x0 [+ res1(x1)]))): RefineNet fusion; res1 only when there is a skip input.
class FeatureFusionBlock : public nn::Module {
 public:
  FeatureFusionBlock(int64_t features, bool has_skip, Generator& gen);
  // size: the output size (bilinear, align_corners=True); {0,0} doubles the input.
  Tensor forward(const Tensor& x, const Tensor& skip, std::array<int64_t, 2> size) const;
  std::shared_ptr<ResidualConvUnit> res1, res2;
  std::shared_ptr<nn::Conv2d> out_conv;
};

class DptHead : public nn::Module {
 public:
  DptHead(const ViGTConfig& c, Generator& gen);
  // The four projector outputs [B, Qh*Qw, E] -> BEV features [B, F, Ho, Wo] (row = ego x, col = ego y).
  Tensor forward(const std::vector<Tensor>& bev_tokens) const;
  // DPTWrapper._resize_level_tokens: [B, Qh*Qw, E] -> [B, hi*wi, E] on the intermediate grid.
  Tensor resize_level_tokens(const Tensor& tokens) const;
  // 0.1 * sincos_uv_embedding(channels, h, w): a constant of the configuration, made once per size and
  // device and kept. Made per forward, its ~28M sines and cosines at the paper size (and the copy to
  // the GPU) were most of the host's 78 ms of a 88 ms GPU forward.
  Tensor scaled_uv_embedding(int64_t channels, int64_t h, int64_t w, Device device) const;

  ViGTConfig config;
  std::shared_ptr<nn::LayerNorm> norm;
  std::vector<std::shared_ptr<nn::Conv2d>> projects;
  std::shared_ptr<nn::ConvTranspose2d> resize0, resize1;
  std::shared_ptr<nn::Conv2d> resize3;
  std::vector<std::shared_ptr<nn::Conv2d>> layer_rn;
  std::vector<std::shared_ptr<FeatureFusionBlock>> refinenet;  // refinenet[i] = "refinenet{i+1}"
  std::shared_ptr<nn::Conv2d> output_conv1;

 private:
  // (channels, h, w, device): five entries per device at most, the four levels and the output.
  nn::ConstantCache<std::tuple<int64_t, int64_t, int64_t, Device>, Tensor> uv_embeddings_;
};

}  // namespace vigt::model
