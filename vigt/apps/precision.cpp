#include "vigt/apps/precision.h"

#include <stdexcept>

#include "autograd/autocast.h"
#include "kernels/cuda/runtime.h"

namespace vigt::apps {

void add_precision_flags(CLI::App& app, PrecisionFlags& flags) {
  app.add_flag("--tf32", flags.tf32, "with --device cuda: f32 matmuls, convolutions and attention on the TF32 tensor cores (~1e-3 relative)");
  app.add_flag("--bf16", flags.bf16,
               "with --device cuda: BF16 autocast - linear layers and convolutions on BF16 copies of their operands, f32 accumulation, "
               "f32 weights and activations (~1e-2 relative)");
}

void apply_precision_flags(const PrecisionFlags& flags, Device device) {
  if (flags.tf32 && device != Device::cuda) throw std::invalid_argument("--tf32 needs --device cuda");
  if (flags.bf16 && device != Device::cuda) throw std::invalid_argument("--bf16 needs --device cuda");
  if (flags.tf32) cuda::set_allow_tf32(true);
  autograd::set_autocast_bf16(flags.bf16);
}

}  // namespace vigt::apps
