#pragma once
// The model's configuration, read from the same JSON keys the official release and its fixtures
// use ("vigt_hf_config" = ViGTHFConfig's fields, "backbone_constructor" = DINOv2's constructor
// arguments, optional "projector_heads_override"), so a fixture's config.json builds its model.
#include <array>
#include <string>
#include <vector>

namespace vigt::model {

// Rig slots the camera-slot embedding and the routing bias tell apart (a rig has at most 8 cameras).
inline constexpr int64_t kMaxCameraSlots = 8;

struct BackboneConfig {        // DINOv2 ViT
  int64_t img_size = 518;      // pos-embed base grid = img_size / patch_size per side
  int64_t patch_size = 14;
  int64_t embed_dim = 1024;
  int64_t depth = 24;
  int64_t num_heads = 16;
  double mlp_ratio = 4.0;
  double init_values = 1.0;    // LayerScale init
  double interpolate_offset = 0.1;
  double ln_eps = 1e-6;
  // Not in the release: a convolutional stem in place of the one-layer patch embedding ("Early
  // convolutions help transformers see better", Xiao et al. 2021; domain.md 5.9 sizes the tiny
  // model with one). Each entry is a 3x3 stride-2 convolution + ReLU of that many channels, then a
  // 1x1 convolution to embed_dim; patch_size must be 2^(entries), the stem's stride. Empty: the
  // release's patch_embed.proj.
  std::vector<int64_t> conv_stem;
  // Not in the release (which loads pretrained weights): the standard deviation of pos_embed's
  // initial draw (DINOv2: 0.02). From scratch, 0.02 leaves a token's position a few percent of its
  // content, while the projectors' cross-attention must find each BEV cell's tokens by position.
  double pos_embed_init_std = 0.02;
  int64_t pos_grid() const { return img_size / patch_size; }
};

struct ViGTConfig {
  BackboneConfig backbone;
  std::vector<int64_t> intermediate_layers{20, 21, 22, 23};
  bool add_cls_tokens = true;
  int64_t cam2bev_num_layers = 4;
  int64_t cam2bev_input_channels = 1024;
  int64_t cam2bev_feature_size = 1024;
  std::array<int64_t, 2> cam2bev_bev_shape{32, 32};
  bool cam2bev_use_sa = false;
  std::array<int64_t, 2> projector_heads{16, 8};  // CA1, CA2 (BevProjector hard-codes 16/8)
  int64_t dpt_input_channels = 1024;
  int64_t dpt_output_channels = 256;
  std::array<int64_t, 4> dpt_out_channels{256, 512, 1024, 1024};
  std::array<int64_t, 2> dpt_original_shape{32, 32};
  std::array<int64_t, 2> dpt_output_shape{256, 256};
  bool dpt_pos_embed = true;
  int64_t implicit_f_channels = 256;
  int64_t implicit_width = 32;
  int64_t implicit_num_blocks = 5;
  int64_t implicit_n_input_dims = 3;
  std::array<double, 3> roi_min{-40, -40, -1};
  std::array<double, 3> roi_max{40, 40, 5.4};
  int64_t image_short_side = 192;  // the demo's Resize(S)
  // The release appends each camera's normed last-layer CLS token to every projector's queries and
  // hands the updated tokens on to the next projector. With use_sa off they cannot change the BEV
  // output (each query is processed alone), so they are off by default and kept only for parity.
  bool camera_token_queries = false;
  // Not in the release: a learned embedding per camera slot in rig order (domain.md 5.11), so a
  // small model need not infer each view's heading from content. Calibration-free: only the order.
  bool camera_slot_embedding = false;
  double camera_slot_embedding_init_std = 0.02;  // of its initial draw; the tokens it is added to have unit scale
  // Not in the release: a learned routing prior per BEV query, camera slot and image column, added to
  // the projectors' attention scores (BevProjector::routing_bias). Calibration-free: only the order.
  bool projector_routing_bias = false;
  int64_t projector_routing_bins = 8;  // across an image's width
  // Not in the release: when > 0, the decoder's occupancy bias starts at logit(occupancy_prior) instead of
  // PyTorch's default draw, so a fresh model predicts nearly empty space. Depth is rendered with the
  // probability as the alpha of every 5 cm step, so a free-space probability of a few percent stops a
  // ray within metres; BCE pulls it down only in proportion to itself (docs/learning.md, "fog").
  double occupancy_prior = 0;
  std::string name = "paper";

  // Reads a config file (ours in configs/, or a fixture's config.json); unknown keys inside the
  // model sections are errors naming the key, so a typo cannot silently fall back to a default.
  static ViGTConfig from_file(const std::string& path);
  static ViGTConfig from_json_text(const std::string& text, const std::string& source);
  void validate(const std::string& source) const;
};

}  // namespace vigt::model
