#pragma once
// The pieces of a training step that vigt-train and the tests share.
#include <vector>

#include "vigt/apps/dataset.h"
#include "vigt/vigt_model.h"

namespace vigt::apps {

// Where the model's parameters live (vigt-train --device moves them all there).
Device model_device(const model::ViGT& model);

// encode -> decode -> mean BCE over every query of the batch (moved to the model's device first).
Tensor forward_loss(const model::ViGT& model, const Batch& batch);

// Mean BCE over the samples, without gradients.
double validation_loss(const model::ViGT& model, const std::vector<TrainSample>& samples);

// Depth along each validation frame's own LiDAR rays, rendered as vigt-eval renders them (folded
// decoder, 0.05 m steps, normalized depth, voxels off): the means of AbsRel and Chamfer over the
// frames, `rays` rays per frame. samples[k] holds frames[k]'s cameras as the model sees them
// (so the image-blind control is scored blind).
struct DepthValidation {
  double absrel = 0, chamfer = 0;
};
DepthValidation validation_depth(const model::ViGT& model, const std::vector<TrainSample>& samples,
                                 const std::vector<data::Frame>& frames, int64_t rays);

// Model FLOPs of one training step on `batch` (forward + backward ~ 3x forward).
double step_flops(const model::ViGTConfig& config, const Batch& batch);

}  // namespace vigt::apps
