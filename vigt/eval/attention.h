#pragma once
// Attention maps of the implicit BEV projectors (paper Fig. 3 and 5), recomputed from the model's
// tensors rather than by changing the attention op: for projector p's first cross-attention,
//   q = LN_q(bev_queries) Wq + bq,  k = LN_kv(kv) Wk + bk   (the packed in_proj rows [q | k | v]),
//   A_h = softmax(q_h k_h^T / sqrt(D)) per head, A = mean over heads   -> [Q, L].
// kv is the tapped layer's camera-token sequence (EncodeTrace::kv[p]): per camera its patch tokens
// row-major, then its CLS token, cameras in CameraSet order.
#include <array>
#include <cstdint>
#include <vector>

#include "tensor/tensor.h"
#include "vigt/vigt_model.h"

namespace vigt::eval {

struct CameraTokens {
  int64_t offset = 0;          // first token of this camera in the kv sequence
  int64_t grid_h = 0, grid_w = 0;  // patch grid (image size // patch size)
};

struct AttentionMaps {
  int64_t bev_h = 0, bev_w = 0;      // BEV query grid (query q = bev_w * row + col)
  std::vector<CameraTokens> cameras;
  Tensor weights;                    // f32 [Q, L] head-averaged attention of each BEV query over the tokens
  // Camera to BEV: how much attention each BEV query gives camera c's patch tokens (sum) -> [bev_h, bev_w].
  std::vector<float> camera_to_bev(int64_t camera) const;
  // BEV to camera: the weights one BEV query gives camera c's patches -> [grid_h, grid_w].
  std::vector<float> bev_to_camera(int64_t query, int64_t camera) const;
  // How selective the attention is, each in [0, 1]. entropy: the mean over queries of
  // H(A_q) / log L (1 = every query spreads evenly over all L tokens). spread: the mean over
  // queries of the total-variation distance between A_q and the queries' mean distribution
  // (0 = every BEV cell looks at the same tokens, so the projector cannot place anything).
  struct Selectivity { double entropy = 0, spread = 0; };
  Selectivity selectivity() const;

  // Whether the queries look where their cell is, scored with the calibration the model never sees.
  // BEV query (row r, col c) stands for the ego point x = roi_min.x + r / (bev_h - 1) * extent.x (rows
  // follow ego x, as the decoder samples the BEV map; likewise col and y) at height z; the cell's
  // tokens are, for each camera whose image it projects into, the patch column it lands in (every row:
  // depth is what the projector must find out). learned: the attention mass on those tokens, averaged
  // over the cells some camera sees; uniform: the same for attention spread evenly over all patch and
  // CLS tokens. learned / uniform = 1 means no routing; a projector that reads only its cell's columns
  // gets learned = 1.
  struct CameraGeometry {
    std::array<double, 9> k{};            // intrinsics in this camera's network-input pixels, row-major
    std::array<double, 16> ego_to_cam{};  // ego frame -> camera frame (x right, y down, z forward), row-major
  };
  struct Routing { double learned = 0, uniform = 0; int64_t cells = 0; };
  Routing geometric_routing(const std::vector<CameraGeometry>& geometry, const std::array<double, 3>& roi_min,
                            const std::array<double, 3>& roi_max, double z, int64_t patch) const;
};

// cameras: the preprocessed sample that trace came from (for the patch grids); projector: which one.
AttentionMaps projector_attention(const model::ViGT& model, const model::CameraSet& cameras,
                                  const model::EncodeTrace& trace, int64_t projector);

}  // namespace vigt::eval
