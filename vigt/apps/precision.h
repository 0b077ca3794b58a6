#pragma once
// The GPU math modes every binary that runs the network offers: --tf32 (f32 products and attention on
// the TF32 tensor cores, kernels/cuda/runtime.h) and --bf16 (BF16 autocast, autograd/autocast.h).
#include <CLI/CLI.hpp>

#include "tensor/dtype.h"

namespace vigt::apps {

struct PrecisionFlags {
  bool tf32 = false;
  bool bf16 = false;
};

void add_precision_flags(CLI::App& app, PrecisionFlags& flags);

// Refuses either flag off the GPU (std::invalid_argument), then sets the modes: TF32 for the
// process, autocast for the calling thread (the one that runs every forward).
void apply_precision_flags(const PrecisionFlags& flags, Device device);

}  // namespace vigt::apps
