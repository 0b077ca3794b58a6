#pragma once
// Parameter counts per module and analytic forward FLOPs (2 x multiply-adds of every matmul and
// conv; softmax, norms, activations and interpolation are left out, as vigt-reference.md 7 does).
#include <string>
#include <vector>

#include "vigt/vigt_model.h"

namespace vigt::model {

struct ModuleCount {
  std::string name;
  int64_t parameters;
};
// The top-level modules (cam_encoder, each projector, dpt, decoder) and their parameter counts.
std::vector<ModuleCount> parameter_summary(const ViGT& model);

struct FlopCount {
  double vit = 0, projectors = 0, dpt = 0, decoder_per_point = 0;
  double encode() const { return vit + projectors + dpt; }
};
// For `cameras` images of H x W (before the floor to a multiple of the patch size).
FlopCount forward_flops(const ViGTConfig& c, int64_t cameras, int64_t height, int64_t width);

// The text `vigt-infer --summary` prints (one line per module, then totals and FLOPs).
std::string summary_text(const ViGT& model, int64_t cameras, int64_t height, int64_t width, int64_t points);

}  // namespace vigt::model
