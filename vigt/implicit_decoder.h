#pragma once
// The implicit decoder (vigt-reference.md 2.6): BEV features + 3-D query points -> occupancy logits.
// Names match "model.decoder.".
#include <array>
#include <memory>
#include <tuple>
#include <utility>
#include <vector>

#include "nn/constant_cache.h"
#include "nn/layers.h"
#include "vigt/config.h"

namespace vigt::model {

struct DecoderTrace {
  Tensor dq;  // [B, N, 2] the learned offset (normalised ROI units, order (x_n, y_n))
};

class ImplicitDecoder : public nn::Module {
 public:
  ImplicitDecoder(const ViGTConfig& c, Generator& gen);
  // bev [B, F, H, W] (row = ego x, col = ego y); queries [B, N, 3] ego-frame metres -> logits [B, N].
  Tensor forward(const Tensor& bev, const Tensor& queries, DecoderTrace* trace = nullptr) const;
  // qn = clamp((q - roi_min) / (roi_max - roi_min), 0, 1) in float32 with float32 ROI constants.
  Tensor normalize_queries(const Tensor& queries) const;
  // grid_sample of bev at normalised (x_n, y_n) [B, N, 2] (bilinear, border, align_corners=False;
  // x_n indexes H, y_n indexes W) -> [B, N, F].
  static Tensor sample(const Tensor& bev, const Tensor& xy);

  const std::array<double, 3> roi_min, roi_max;  // held as float32 constants, not saved (official: non-persistent buffers)
  std::shared_ptr<nn::Linear> zq_projection, q_projection;      // no bias
  std::shared_ptr<nn::ResidualFullyConnected> dq_block;         // "dq_predictor.0"
  std::shared_ptr<nn::Linear> dq_head;                          // "dq_predictor.1", no bias, N(0, 0.01^2)
  std::shared_ptr<nn::Linear> query_projection;                 // "occ_predictor.query_projection"
  std::vector<std::shared_ptr<nn::Linear>> feature_projections;  // "occ_predictor.feature_projections.k"
  std::vector<std::shared_ptr<nn::ResidualFullyConnected>> residuals;  // "occ_predictor.residuals.k"
  std::shared_ptr<nn::Linear> occupancy;                        // "occ_predictor.occupancy"

 private:
  // roi_min and roi_max as [3] tensors of one dtype on one device, made once: a host->device copy
  // from pageable memory waits for the device (CUDA syncs the stream before it), so making them per
  // forward held the host back until the GPU had run everything before the decoder.
  nn::ConstantCache<std::tuple<DType, Device>, std::pair<Tensor, Tensor>> roi_constants_;  // (lo, hi) [3] each
};

}  // namespace vigt::model
