#include "vigt/apps/train_config.h"

#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <stdexcept>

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
  TrainConfig c;
  if (!root.contains("train")) return c;
  const json& t = root["train"];
  if (!t.is_object()) throw std::runtime_error(source + ": \"train\" must be an object");
  std::set<std::string> used;
  auto get = [&](const char* key, auto& out) {
    used.insert(key);
    if (!t.contains(key)) return;
    try {
      out = t.at(key).get<std::decay_t<decltype(out)>>();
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
