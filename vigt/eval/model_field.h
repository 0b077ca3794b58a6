#pragma once
// The trained model as a LogitField for the renderers: the plain path (ViGT::decode on batches of
// points) and the folded fast path of domain.md 4.5.
//
// Folding: bilinear weights sum to 1 (border clamping included), so for any linear map A with bias
// b, A * bilinear(F) + b = bilinear(A F + b). The decoder applies six such maps to sampled features
// (zq_projection on zq; each feature_projection k on concat(zq, zr), split into its zq half and its
// zr half). Precomputing them per BEV cell turns each query's 2F x W products per block into
// W-wide bilinear reads: per query the cost drops from ~(F + 10 F) W to ~11 * 4 W multiply-adds
// for the features, leaving the W x W residual MLPs (done as small GEMMs over blocks of queries).
#include <cstdint>
#include <memory>
#include <vector>

#include "tensor/tensor.h"
#include "vigt/eval/render.h"
#include "vigt/vigt_model.h"

namespace vigt::eval {

// The plain path: model.decode(bev, points) in the field's batches (no sigmoid, no ego box: the
// renderers apply the ego box). bev: [1, F, H, W] from model.encode of one sample. Holds references:
// the model must outlive the field.
LogitField model_field(const model::ViGT& model, const Tensor& bev);

class FoldedDecoder {
 public:
  // decoder: the trained ImplicitDecoder; bev: [1, F, H, W] or [F, H, W] f32 (row = ego x, col = ego y).
  FoldedDecoder(const model::ImplicitDecoder& decoder, const Tensor& bev);
  // points [n, 3] f32 ego metres -> logits [n]. Blocks of 256 points run in parallel over OpenMP
  // threads; each block's result depends only on its points, so any thread count gives the same bits.
  void operator()(const float* points, int64_t n, float* logits) const;
  int64_t height() const { return H_; }
  int64_t width() const { return W_; }

 private:
  void block(const float* points, int64_t n, float* logits, float* scratch) const;
  int64_t F_, H_, W_, D_, blocks_;
  float lo_[3], range_[3];
  // Per BEV cell: m1 = [Z | Gq_0 .. Gq_{K-1}] (bias of each feature projection folded in here),
  // m2 = [Gr_0 .. Gr_{K-1}]; row-major [H*W, (1+K) D] and [H*W, K D].
  std::vector<float> m1_, m2_;
  // The decoder's dense weights, row-major as in nn::Linear ([out, in]).
  std::vector<float> aq_, dq_w1_, dq_b1_, dq_w2_, dq_b2_, off_, p_w_, p_b_, res_w1_, res_b1_, res_w2_, res_b2_, o_w_;
  float o_b_ = 0;
};

// The fast path as a field (shares the decoder tables).
LogitField folded_field(std::shared_ptr<const FoldedDecoder> decoder);

}  // namespace vigt::eval
