#pragma once
// Training checkpoints: one safetensors file per save holding the model ("model/<name>"), the
// optimizer state ("optim/exp_avg/<name>", ...), and in its metadata the step, the seed, the data
// spec, the configs and the best validation loss. Written atomically (temp file + fsync + rename)
// by save_safetensors, so a crash mid-write leaves the previous checkpoints as they were.
#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "nn/optim.h"
#include "vigt/vigt_model.h"

namespace vigt::apps {

struct CheckpointMeta {
  int64_t step = 0;            // optimizer steps taken (= the next step to run)
  int64_t optimizer_steps = 0; // AdamW's own count (skipped non-finite steps excluded)
  uint64_t seed = 0;
  int64_t bad_steps = 0;
  double best_val_loss = 1e300;
  std::string data_spec, model_config_json, train_config_json;
};

std::filesystem::path checkpoint_path(const std::filesystem::path& dir, int64_t step);

void save_checkpoint(const std::filesystem::path& path, const model::ViGT& model, const nn::AdamW& optimizer,
                     const CheckpointMeta& meta);

// Reads only the metadata (cheap).
CheckpointMeta read_checkpoint_meta(const std::filesystem::path& path);
// Loads model weights and optimizer state; throws naming the file on any mismatch.
CheckpointMeta load_checkpoint(const std::filesystem::path& path, model::ViGT& model, nn::AdamW* optimizer);

// The checkpoints in `dir`, oldest first (by step), skipping files that do not validate (a
// checkpoint interrupted by a crash is never renamed into place, but be safe anyway).
std::vector<std::filesystem::path> list_checkpoints(const std::filesystem::path& dir);
// Deletes all but the newest `keep` checkpoints.
void prune_checkpoints(const std::filesystem::path& dir, int64_t keep);

}  // namespace vigt::apps
