#pragma once
// Training settings: the "train" section of a config file, overridable from the command line.
#include <cstdint>
#include <string>

#include "data/query_sampler.h"

namespace vigt::apps {

struct TrainConfig {
  int64_t steps = 1000;
  int64_t batch_size = 1;        // samples per optimizer step (each its own camera set)
  int64_t grad_accum = 1;        // micro-batches summed per step
  double lr = 5e-4, min_lr = 0.0;
  double warmup_fraction = 0.05; // of the steps, linear warmup
  double weight_decay = 0.05;
  double clip_grad_norm = 1.0;   // paper: 1.0; <= 0 disables
  double beta1 = 0.9, beta2 = 0.999, eps = 1e-8;
  data::QuerySamplerConfig queries;  // positives / negatives / tau / bins per sample
  double camera_dropout = 0.0;   // probability to drop each non-front camera (augmentation)
  int64_t val_every = 100;       // steps between validations (0: never)
  int64_t val_samples = 4;
  int64_t checkpoint_every = 100;
  int64_t keep_last = 3;
  int64_t max_bad_steps = 20;    // non-finite losses/gradients tolerated (skipped) before stopping
  double peak_gflops = 450.0;    // for the model FLOP utilisation column (2-thread FMA peak of the dev machine)
  bool zero_images = false;      // the image-blind control of the learning test

  // Reads the "train" object of a config file (unknown keys are errors naming the file).
  static TrainConfig from_file(const std::string& path);
  static TrainConfig from_json_text(const std::string& text, const std::string& source);
  std::string to_json() const;
};

}  // namespace vigt::apps
