#include "vigt/apps/training.h"

#include "autograd/ops/ops.h"
#include "vigt/apps/evaluation.h"
#include "vigt/eval/model_field.h"
#include "vigt/summary.h"

namespace vigt::apps {

Device model_device(const model::ViGT& model) {
  const auto params = model.parameters();
  return params.empty() ? Device::cpu : params.front().device();
}

Tensor forward_loss(const model::ViGT& model, const Batch& host_batch) {
  const Batch batch = to_device(host_batch, model_device(model));  // the data pipeline runs on the host
  Tensor bev = model.encode(batch.cameras);                       // [B, F, H, W]
  Tensor logits = model.decode(bev, batch.queries);               // [B, N]
  return binary_cross_entropy_with_logits(logits, batch.labels);  // mean over B*N queries
}

double validation_loss(const model::ViGT& model, const std::vector<TrainSample>& samples) {
  NoGradGuard no_grad;
  double total = 0;
  for (const TrainSample& s : samples) total += forward_loss(model, collate({s})).item();
  return samples.empty() ? 0.0 : total / double(samples.size());
}

DepthValidation validation_depth(const model::ViGT& model, const std::vector<TrainSample>& samples,
                                 const std::vector<data::Frame>& frames, int64_t rays) {
  NoGradGuard no_grad;
  EvalOptions opt;
  opt.max_rays = rays;
  opt.voxels_enabled = false;
  opt.rays.roi.min = opt.voxels.grid.origin = model.config.roi_min;
  opt.rays.roi.max = model.config.roi_max;
  DepthValidation v;
  const size_t n = std::min(samples.size(), frames.size());
  for (size_t k = 0; k < n; ++k) {
    Tensor bev = model.encode({samples[k].cameras.to(model_device(model))});  // [1, F, H, W]
    const eval::LogitField field = eval::folded_field(std::make_shared<eval::FoldedDecoder>(*model.decoder, bev));
    const FrameMetrics m = evaluate_frame(field, frames[k], samples[k].info, nullptr, opt);
    v.absrel += m.absrel / double(n);
    v.chamfer += m.chamfer.chamfer / double(n);
  }
  return v;
}

double step_flops(const model::ViGTConfig& config, const Batch& batch) {
  double flops = 0;
  for (size_t b = 0; b < batch.cameras.size(); ++b)
    for (const Tensor& im : batch.cameras[b].images) {
      // Per camera: its share of the ViT; the projectors and DPT once per sample.
      const model::FlopCount one = model::forward_flops(config, 1, im.size(1), im.size(2));
      flops += one.vit;
    }
  const int64_t cams = batch.cameras.empty() ? 0 : int64_t(batch.cameras[0].images.size());
  const Tensor& first = batch.cameras[0].images[0];
  const model::FlopCount all = model::forward_flops(config, cams, first.size(1), first.size(2));
  flops += double(batch.cameras.size()) * (all.projectors + all.dpt);
  flops += all.decoder_per_point * double(batch.queries.size(0) * batch.queries.size(1));
  return 3.0 * flops;
}

}  // namespace vigt::apps
