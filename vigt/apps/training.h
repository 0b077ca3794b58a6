#pragma once
// The pieces of a training step that vigt-train and the tests share.
#include <vector>

#include "vigt/apps/dataset.h"
#include "vigt/vigt_model.h"

namespace vigt::apps {

// encode -> decode -> mean BCE over every query of the batch.
Tensor forward_loss(const model::ViGT& model, const Batch& batch);

// Mean BCE over the samples, without gradients.
double validation_loss(const model::ViGT& model, const std::vector<TrainSample>& samples);

// Model FLOPs of one training step on `batch` (forward + backward ~ 3x forward).
double step_flops(const model::ViGTConfig& config, const Batch& batch);

}  // namespace vigt::apps
