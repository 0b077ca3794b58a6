#include "vigt/apps/train_config.h"

#include <climits>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <stdexcept>
#include <type_traits>

namespace vigt::apps {

using nlohmann::json;

TrainConfig TrainConfig::from_file(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot open the config file");
  std::stringstream ss;
  ss << in.rdbuf();
  return from_json_text(ss.str(), path);
}

TrainConfig TrainConfig::from_json_text(const std::string& text, const std::string& source) {
  json root;
  try {
    root = json::parse(text);
  } catch (const json::exception& e) {
    throw std::runtime_error(source + ": not valid JSON: " + e.what());
  }
  if (!root.is_object()) throw std::runtime_error(source + ": the config must be a JSON object, not a JSON " + std::string(root.type_name()));
  TrainConfig c;
  if (!root.contains("train")) return c;
  const json& t = root["train"];
  if (!t.is_object()) throw std::runtime_error(source + ": \"train\" must be an object");
  std::set<std::string> used;
  auto get = [&](const char* key, auto& out) {
    used.insert(key);
    if (!t.contains(key)) return;
    using T = std::decay_t<decltype(out)>;
    // nlohmann casts a JSON float to an integer: undefined beyond int64's range, a silent truncation
    // within it. Integer settings take JSON integers only.
    if constexpr (std::is_integral_v<T> && !std::is_same_v<T, bool>) {
      const json& v = t.at(key);
      if (v.is_number_float() || (v.is_number_unsigned() && v.get<uint64_t>() > uint64_t(INT64_MAX)))
        throw std::runtime_error(source + ": train." + key + ": " + v.dump() + " is not an integer (or not one that fits in 64 bits)");
    }
    try {
      out = t.at(key).get<T>();
    } catch (const json::exception& e) {
      throw std::runtime_error(source + ": train." + key + ": " + e.what());
    }
  };
  get("steps", c.steps);
  get("batch_size", c.batch_size);
  get("grad_accum", c.grad_accum);
  get("lr", c.lr);
  get("min_lr", c.min_lr);
  get("warmup_fraction", c.warmup_fraction);
  get("weight_decay", c.weight_decay);
  get("clip_grad_norm", c.clip_grad_norm);
  get("beta1", c.beta1);
  get("beta2", c.beta2);
  get("eps", c.eps);
  get("positives", c.queries.positives);
  get("negatives", c.queries.negatives);
  get("symmetric_fraction", c.queries.symmetric_fraction);
  get("bins", c.queries.bins);
  get("tau", c.queries.tau);
  get("negatives_from_outside_returns", c.queries.negatives_from_outside_returns);
  get("camera_dropout", c.camera_dropout);
  get("val_every", c.val_every);
  get("val_samples", c.val_samples);
  get("checkpoint_every", c.checkpoint_every);
  get("keep_last", c.keep_last);
  get("max_bad_steps", c.max_bad_steps);
  get("peak_gflops", c.peak_gflops);
  get("zero_images", c.zero_images);
  for (auto it = t.begin(); it != t.end(); ++it)
    if (!used.count(it.key())) throw std::runtime_error(source + ": train: unknown key '" + it.key() + "'");
  if (c.steps < 0 || c.batch_size < 1 || c.grad_accum < 1 || c.lr <= 0 || c.keep_last < 1 || c.warmup_fraction < 0 || c.warmup_fraction > 1)
    throw std::runtime_error(source + ": train: steps >= 0, batch_size >= 1, grad_accum >= 1, lr > 0, keep_last >= 1 and warmup_fraction in [0, 1] are required");
  // The rest, each named: a zero bin count would divide by zero in the query sampler, a negative
  // count would allocate a negative size, a beta of 1 would divide by zero in AdamW's bias correction.
  auto require = [&](bool ok, const char* what) {
    if (!ok) throw std::runtime_error(source + ": train: " + what);
  };
  require(c.queries.positives >= 0 && c.queries.negatives >= 0 && c.queries.positives + c.queries.negatives > 0,
          "positives and negatives must be >= 0 and not both 0");
  require(c.queries.bins >= 1, "bins must be >= 1");
  require(c.queries.tau > 0 && std::isfinite(c.queries.tau), "tau must be a positive number of metres");
  require(c.queries.symmetric_fraction >= 0 && c.queries.symmetric_fraction <= 1, "symmetric_fraction must be in [0, 1]");
  require(c.camera_dropout >= 0 && c.camera_dropout <= 1, "camera_dropout must be in [0, 1]");
  require(c.min_lr >= 0 && c.min_lr <= c.lr, "min_lr must be in [0, lr]");
  require(c.weight_decay >= 0, "weight_decay must be >= 0");
  require(c.beta1 >= 0 && c.beta1 < 1 && c.beta2 >= 0 && c.beta2 < 1, "beta1 and beta2 must be in [0, 1)");
  require(c.eps > 0, "eps must be > 0");
  require(c.val_every >= 0 && c.val_samples >= 0 && c.checkpoint_every >= 0 && c.max_bad_steps >= 0,
          "val_every, val_samples, checkpoint_every and max_bad_steps must be >= 0");
  require(c.peak_gflops > 0, "peak_gflops must be > 0");
  return c;
}

std::string TrainConfig::to_json() const {
  json t = {{"steps", steps}, {"batch_size", batch_size}, {"grad_accum", grad_accum}, {"lr", lr}, {"min_lr", min_lr},
            {"warmup_fraction", warmup_fraction}, {"weight_decay", weight_decay}, {"clip_grad_norm", clip_grad_norm},
            {"beta1", beta1}, {"beta2", beta2}, {"eps", eps}, {"positives", queries.positives}, {"negatives", queries.negatives},
            {"symmetric_fraction", queries.symmetric_fraction}, {"bins", queries.bins}, {"tau", queries.tau},
            {"negatives_from_outside_returns", queries.negatives_from_outside_returns}, {"camera_dropout", camera_dropout},
            {"val_every", val_every}, {"val_samples", val_samples}, {"checkpoint_every", checkpoint_every},
            {"keep_last", keep_last}, {"max_bad_steps", max_bad_steps}, {"peak_gflops", peak_gflops}, {"zero_images", zero_images}};
  return t.dump();
}

}  // namespace vigt::apps
