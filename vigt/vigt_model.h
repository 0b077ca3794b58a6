#pragma once
// ViGT: camera images -> BEV features -> occupancy at any 3-D point.
//
//   encode:  per camera a DINOv2 ViT; the tapped layers' tokens of all cameras of a sample form
//            one key/value sequence; four BEV projectors cross-attend to them; the DPT head fuses
//            the four BEV token maps into one feature map [F, H, W] over the ROI.
//   decode:  for each query point, two bilinear taps of that map and a small ResNet-FC -> a logit.
//
// Names match the official state dict ("model.encoder...", "model.decoder...").
#include <memory>
#include <vector>

#include "nn/layers.h"
#include "vigt/bev_projector.h"
#include "vigt/config.h"
#include "vigt/dpt_head.h"
#include "vigt/image_encoder.h"
#include "vigt/implicit_decoder.h"

namespace vigt::model {

// One sample's cameras: each image [3, H, W] normalised; cameras may differ in size (AV2's front
// camera is portrait) and samples in camera count. front_index: the front camera (-1 if none).
struct CameraSet {
  std::vector<Tensor> images;
  int64_t front_index = -1;
  // Per image, its rig slot (data::rig_slots: 0 = front, then counter-clockwise); read only by a
  // model with the camera-slot embedding, which refuses a set without them.
  std::vector<int64_t> slots;
  // The same set with its images on `device` (the set itself where they are there already).
  CameraSet to(Device device) const;
  // From a stack [C, 3, H, W] of same-size images.
  static CameraSet from_stacked(const Tensor& images, int64_t front_index);
};

// Intermediate tensors of encode(), for parity tests and attention maps.
struct EncodeTrace {
  std::vector<Tensor> tokens_in;   // per sample and camera-size group [C_group, L, E]
  std::vector<Tensor> kv;          // per tapped layer [B, Lmax, E]
  Tensor key_padding_mask;         // [B, Lmax] u8, 1 = padding (undefined when no padding)
  std::vector<Tensor> bev_tokens;  // per projector [B, Q, E]
};

class ViGT : public nn::Module {
 public:
  ViGT(const ViGTConfig& config, uint64_t seed);

  Tensor encode(const std::vector<CameraSet>& batch, EncodeTrace* trace = nullptr) const;    // -> [B, F, Ho, Wo]
  Tensor decode(const Tensor& bev, const Tensor& queries, DecoderTrace* trace = nullptr) const;  // [B, N, 3] -> logits [B, N]
  // sigmoid(logit), set to 0 inside the ego box -1 < x < 3.5, |y| < 1 (strict, no z test).
  Tensor occupancy(const Tensor& bev, const Tensor& queries) const;

  // Joins per-sample token sequences [L_b, E] into [B, Lmax, E] with zero rows after each and a
  // mask that is 1 on exactly those rows (the release masks one row too few: not copied).
  static Tensor pad_sequences(const std::vector<Tensor>& seqs, Tensor* key_padding_mask);
  // The sample's cameras in token order, each with its rig slot and patch grid (what the routing bias
  // reads); throws when the sample has no slot per camera.
  std::vector<CameraGrid> camera_grids(const CameraSet& s) const;

  ViGTConfig config;
  std::shared_ptr<ImageEncoder> cam_encoder;
  std::shared_ptr<nn::ModuleList<BevProjector>> projectors;
  std::shared_ptr<DptHead> dpt;
  std::shared_ptr<ImplicitDecoder> decoder;
  // [kMaxCameraSlots, E], added to every token of the camera in that slot, at every tapped layer
  // (config.camera_slot_embedding; undefined otherwise, so the release's state dict is unchanged).
  Tensor camera_slot_embed;
  static constexpr int64_t kMaxCameraSlots = model::kMaxCameraSlots;
};

}  // namespace vigt::model
