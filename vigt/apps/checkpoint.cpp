#include "vigt/apps/checkpoint.h"

#include <algorithm>
#include <charconv>
#include <cstdlib>
#include <cstdio>
#include <stdexcept>

#include "tensor/safetensors.h"

namespace vigt::apps {

namespace fs = std::filesystem;

fs::path checkpoint_path(const fs::path& dir, int64_t step) {
  char name[64];
  std::snprintf(name, sizeof name, "ckpt-%08lld.safetensors", (long long)step);
  return dir / name;
}

namespace {
// 17 significant digits read back as the same double (std::to_string keeps 6 decimals: a resumed
// run would then compare validation losses against a rounded best and could save another best).
std::string round_trip(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}
}  // namespace

void save_checkpoint(const fs::path& path, const model::ViGT& model, const nn::AdamW& optimizer, const CheckpointMeta& meta) {
  std::vector<std::pair<std::string, Tensor>> tensors;
  for (const auto& [name, t] : model.state_dict()) tensors.emplace_back("model/" + name, t);
  for (const auto& [name, t] : optimizer.state()) tensors.emplace_back("optim/" + name, t);
  std::map<std::string, std::string> md = {
      {"format", "vigt-checkpoint/1"},
      {"step", std::to_string(meta.step)},
      {"optimizer_steps", std::to_string(meta.optimizer_steps)},
      {"seed", std::to_string(meta.seed)},
      {"bad_steps", std::to_string(meta.bad_steps)},
      {"best_val_loss", round_trip(meta.best_val_loss)},
      {"data", meta.data_spec},
      {"model_config", meta.model_config_json},
      {"train_config", meta.train_config_json},
  };
  save_safetensors(path.string(), tensors, md);
}

namespace {
CheckpointMeta meta_from(const SafetensorsFile& f) {
  const auto& md = f.metadata();
  auto need = [&](const char* key) -> const std::string& {
    auto it = md.find(key);
    if (it == md.end()) throw std::runtime_error(f.path() + ": not a vigt checkpoint (no '" + key + "' in its metadata)");
    return it->second;
  };
  if (need("format") != "vigt-checkpoint/1") throw std::runtime_error(f.path() + ": unknown checkpoint format " + need("format"));
  // Whole-string parses (std::stoll would take "12abc", and throw a bare "stoll" on "abc").
  auto number = [&](const char* key, auto& out) {
    const std::string& text = need(key);
    const char* end = text.data() + text.size();
    const auto r = std::from_chars(text.data(), end, out);
    if (r.ec != std::errc() || r.ptr != end)
      throw std::runtime_error(f.path() + ": checkpoint metadata '" + key + "' is \"" + text + "\", not a number");
  };
  CheckpointMeta m;
  number("step", m.step);
  number("optimizer_steps", m.optimizer_steps);
  number("seed", m.seed);
  number("bad_steps", m.bad_steps);
  {
    const std::string& text = need("best_val_loss");
    char* end = nullptr;
    m.best_val_loss = std::strtod(text.c_str(), &end);
    if (text.empty() || end != text.c_str() + text.size())
      throw std::runtime_error(f.path() + ": checkpoint metadata 'best_val_loss' is \"" + text + "\", not a number");
  }
  if (m.step < 0 || m.optimizer_steps < 0 || m.bad_steps < 0)
    throw std::runtime_error(f.path() + ": checkpoint metadata has a negative step count");
  m.data_spec = need("data");
  m.model_config_json = need("model_config");
  m.train_config_json = need("train_config");
  return m;
}
}  // namespace

CheckpointMeta read_checkpoint_meta(const fs::path& path) { return meta_from(SafetensorsFile::open(path.string())); }

CheckpointMeta load_checkpoint(const fs::path& path, model::ViGT& model, nn::AdamW* optimizer) {
  SafetensorsFile f = SafetensorsFile::open(path.string());
  CheckpointMeta meta = meta_from(f);
  std::map<std::string, Tensor> weights, optim;
  for (const std::string& name : f.names()) {
    if (name.rfind("model/", 0) == 0) weights[name.substr(6)] = f.get(name);
    else if (name.rfind("optim/", 0) == 0) optim[name.substr(6)] = f.get(name);
    else throw std::runtime_error(path.string() + ": unexpected tensor '" + name + "' in a checkpoint");
  }
  model.load_state_dict(weights, path.string());
  if (optimizer) optimizer->load_state(optim, meta.optimizer_steps);
  return meta;
}

std::vector<fs::path> list_checkpoints(const fs::path& dir) {
  std::vector<std::pair<int64_t, fs::path>> found;
  if (!fs::exists(dir)) return {};
  for (const auto& e : fs::directory_iterator(dir)) {
    const std::string n = e.path().filename().string();
    if (n.rfind("ckpt-", 0) != 0 || e.path().extension() != ".safetensors") continue;
    try {
      found.emplace_back(read_checkpoint_meta(e.path()).step, e.path());
    } catch (const std::exception&) {
      // not a complete checkpoint: ignored (list it to the user? the trainer warns)
    }
  }
  std::sort(found.begin(), found.end());
  std::vector<fs::path> out;
  for (auto& [s, p] : found) out.push_back(p);
  return out;
}

void prune_checkpoints(const fs::path& dir, int64_t keep) {
  auto all = list_checkpoints(dir);
  for (size_t i = 0; i + size_t(keep) < all.size(); ++i) fs::remove(all[i]);
}

}  // namespace vigt::apps
