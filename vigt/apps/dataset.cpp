#include "vigt/apps/dataset.h"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <omp.h>
#include <stdexcept>
#include <unordered_map>

#include "autograd/ops/ops.h"
#include "data/preprocess.h"
#include "data/synth/sample.h"
#include "tensor/random.h"

namespace vigt::apps {

namespace fs = std::filesystem;

std::vector<int64_t> FrameSource::indices(const std::string& split) const {
  std::vector<int64_t> out;
  for (int64_t i = 0; i < size(); ++i)
    if (info(i).split == split) out.push_back(i);
  if (out.empty() && split == "train" && size() == 1) out.push_back(0);  // a single frame: overfit it
  return out;
}

namespace {

uint64_t mix(uint64_t a, uint64_t b) {
  uint64_t x = a ^ (b + 0x9E3779B97F4A7C15ull + (a << 6) + (a >> 2));
  x ^= x >> 30; x *= 0xBF58476D1CE4E5B9ull;
  x ^= x >> 27; x *= 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

int64_t frame_bytes(const data::Frame& f) {
  int64_t bytes = 0;
  for (const data::CameraView& c : f.cameras) bytes += c.image.defined() ? c.image.numel() * int64_t(c.image.element_size()) : 0;
  for (const Tensor* t : {&f.points, &f.intensity, &f.ring, &f.ray_origins})
    if (t->defined()) bytes += t->numel() * int64_t(t->element_size());
  return bytes;
}

// A frame is a pure function of its index (a render of (seed, index), or the files of a folder), so
// frames are kept, up to a byte budget, first come first kept, instead of made again on every visit:
// 3000 steps over 456 synthetic scenes visit each ~7 times, the overfit run visits one real frame 10000
// times, and a render (~50 ms) or six JPEG decodes on the loader thread take a core from the step.
// Tensors are shared, never written: make_sample only reads the frame.
class FrameCache {
 public:
  explicit FrameCache(int64_t budget_bytes) : budget_(budget_bytes) {}
  template <typename Make>
  data::Frame get(int64_t index, Make&& make) const {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (auto it = frames_.find(index); it != frames_.end()) return it->second;
    }
    data::Frame f = make();  // made outside the lock: loader workers make different frames at once
    std::lock_guard<std::mutex> lock(mutex_);
    const int64_t bytes = frame_bytes(f);
    if (used_ + bytes <= budget_ && frames_.emplace(index, f).second) used_ += bytes;
    return f;
  }

 private:
  int64_t budget_;
  mutable std::mutex mutex_;
  mutable std::unordered_map<int64_t, data::Frame> frames_;
  mutable int64_t used_ = 0;
};

class SynthSource final : public FrameSource {
 public:
  SynthSource(uint64_t seed, int64_t scenes, synth::SynthConfig config, std::string family, int64_t cache_bytes)
      : seed_(seed), scenes_(scenes), config_(config), family_(std::move(family)), cache_(cache_bytes) {
    config_.ground_truth = synth::SynthConfig::GroundTruth::never;  // training needs LiDAR, not voxels
  }
  int64_t size() const override { return scenes_; }
  SampleInfo info(int64_t i) const override {
    SampleInfo s{synth::scene_name(i), synth::family_name(synth::family_of(i)), synth::split_name(synth::split_of(i))};
    if (!family_.empty() && s.family != family_) s.split = "excluded";  // family=F: the other families' scenes are in no split
    return s;
  }
  data::Frame frame(int64_t i) const override {
    return cache_.get(i, [&] { return synth::generate_sample(seed_, i, config_).frame; });
  }

 private:
  uint64_t seed_;
  int64_t scenes_;
  synth::SynthConfig config_;
  std::string family_;
  FrameCache cache_;
};

class FolderSource final : public FrameSource {
 public:
  explicit FolderSource(const fs::path& root) : cache_(kFrameCacheMb << 20) {
    if (fs::exists(root / "calib.json")) {
      dirs_.push_back(root);
      infos_.push_back({root.filename().string(), "folder", "train"});
      return;
    }
    std::map<std::string, SampleInfo> indexed;  // vigt-synth's scenes.json: family and split per scene
    if (fs::exists(root / "scenes.json")) {
      nlohmann::json j;
      std::ifstream(root / "scenes.json") >> j;
      for (const auto& s : j.at("scenes"))
        indexed[s.at("name").get<std::string>()] = {s.at("name").get<std::string>(), s.value("family", "folder"), s.value("split", "train")};
    }
    std::vector<fs::path> found;
    for (const auto& e : fs::directory_iterator(root))
      if (e.is_directory() && fs::exists(e.path() / "calib.json")) found.push_back(e.path());
    std::sort(found.begin(), found.end());
    for (const auto& d : found) {
      dirs_.push_back(d);
      auto it = indexed.find(d.filename().string());
      infos_.push_back(it != indexed.end() ? it->second : SampleInfo{d.filename().string(), "folder", "train"});
    }
    if (dirs_.empty()) throw std::runtime_error(root.string() + ": no frame here (no calib.json, and no subfolder with one)");
  }
  int64_t size() const override { return int64_t(dirs_.size()); }
  SampleInfo info(int64_t i) const override { return infos_.at(size_t(i)); }
  data::Frame frame(int64_t i) const override {
    return cache_.get(i, [&] { return data::load_frame(dirs_.at(size_t(i))); });
  }

 private:
  std::vector<fs::path> dirs_;
  std::vector<SampleInfo> infos_;
  FrameCache cache_;
};

}  // namespace

SynthSpec parse_synth_spec(const std::string& spec) {
  if (spec.rfind("synth:", 0) != 0) throw std::invalid_argument("--data " + spec + ": not a synth: spec");
  SynthSpec out;
  const std::string rest = spec.substr(6);
  size_t pos = 0;
  while (pos < rest.size()) {
    const size_t comma = rest.find(',', pos);
    const std::string item = rest.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos);
    pos = comma == std::string::npos ? rest.size() : comma + 1;
    const size_t eq = item.find('=');
    if (eq == std::string::npos) throw std::invalid_argument("--data " + spec + ": expected key=value, got '" + item + "'");
    const std::string key = item.substr(0, eq), value = item.substr(eq + 1);
    try {
      if (key == "seed") out.seed = std::stoull(value);
      else if (key == "scenes") out.scenes = std::stoll(value);
      else if (key == "res") out.config.image_short_side = std::stoi(value);
      else if (key == "cache") out.cache_mb = std::stoll(value);
      else if (key == "family") out.family = synth::family_name(synth::family_from_name(value));
      else if (key == "images" && (value == "rgb" || value == "depth"))
        out.config.image_content = value == "depth" ? synth::SynthConfig::ImageContent::depth : synth::SynthConfig::ImageContent::rgb;
      else throw std::invalid_argument("unknown key");
    } catch (const std::exception&) {
      throw std::invalid_argument("--data " + spec + ": bad or unknown setting '" + item + "' (keys: seed, scenes, res, family, images=rgb|depth, cache=MB)");
    }
  }
  if (out.scenes < 1) throw std::invalid_argument("--data " + spec + ": scenes must be >= 1");
  if (out.cache_mb < 0 || out.cache_mb > (int64_t(1) << 30))
    throw std::invalid_argument("--data " + spec + ": cache must be >= 0 and <= 2^30 (MB; 0 = render every visit)");
  out.config.validate();
  return out;
}

std::unique_ptr<FrameSource> open_source(const std::string& spec) {
  if (spec.rfind("synth:", 0) == 0) {
    SynthSpec s = parse_synth_spec(spec);
    return std::make_unique<SynthSource>(s.seed, s.scenes, s.config, s.family, s.cache_mb << 20);
  }
  if (!fs::exists(spec)) throw std::runtime_error("--data " + spec + ": no such folder (use a folder of frames or synth:seed=S,scenes=N)");
  return std::make_unique<FolderSource>(spec);
}

TrainSample make_sample(const data::Frame& frame, const SampleInfo& info, int64_t short_side, const TrainConfig& cfg,
                        uint64_t seed, uint64_t key) {
  TrainSample s;
  s.info = info;
  Generator gen(mix(seed, key));
  data::ImagePreprocessor pre(short_side);
  const std::vector<int64_t> slots = data::rig_slots(frame);
  for (int64_t c = 0; c < int64_t(frame.cameras.size()); ++c) {
    const bool is_front = c == frame.front_camera_idx;
    // Camera dropout keeps the front camera: the model's only camera-identity signal.
    if (!is_front && cfg.camera_dropout > 0 && gen.next_double() < cfg.camera_dropout) continue;
    if (is_front) s.cameras.front_index = int64_t(s.cameras.images.size());
    Tensor image = pre(frame.cameras[c].image);  // [3, H, W] normalised
    if (cfg.zero_images) image = zeros(image.shape());
    s.cameras.images.push_back(image);
    s.cameras.slots.push_back(slots[size_t(c)]);  // a dropped camera leaves its slot empty
  }
  data::QuerySet q = data::sample_queries(frame.points, frame.ray_origins, cfg.queries, seed, key, info.name);
  s.queries = q.points;
  s.labels = q.labels;
  return s;
}

Batch collate(std::vector<TrainSample> samples) {
  Batch b;
  std::vector<Tensor> q, l;
  for (auto& s : samples) {
    b.cameras.push_back(std::move(s.cameras));
    q.push_back(s.queries);
    l.push_back(s.labels);
    b.infos.push_back(s.info);
  }
  b.queries = stack(q, 0);
  b.labels = stack(l, 0);
  return b;
}

Batch to_device(Batch batch, Device device) {
  for (model::CameraSet& set : batch.cameras) set = set.to(device);
  batch.queries = on_device(batch.queries, device);
  batch.labels = on_device(batch.labels, device);
  return batch;
}

BatchLoader::BatchLoader(const FrameSource& source, int64_t short_side, const TrainConfig& cfg, uint64_t seed, int64_t shard,
                         int64_t shards, int64_t workers)
    : source_(source), short_side_(short_side), cfg_(cfg), seed_(seed), shard_(shard), shards_(shards), workers_(workers) {
  if (shards < 1 || shard < 0 || shard >= shards)
    throw std::invalid_argument("BatchLoader: shard " + std::to_string(shard) + " of " + std::to_string(shards));
  if (workers < 0) throw std::invalid_argument("BatchLoader: workers must be >= 0, got " + std::to_string(workers));
  std::map<std::string, std::vector<int64_t>> families;
  for (int64_t i : source.indices("train")) families[source.info(i).family].push_back(i);
  if (families.empty()) throw std::runtime_error("the data has no training samples");
  for (auto& [name, idx] : families) {
    family_names_.push_back(name);
    by_family_.push_back(idx);
  }
}

BatchLoader::~BatchLoader() {
  for (auto& [step, batch] : prefetch_) batch.wait();
}

Batch BatchLoader::make(int64_t step) const {
  std::vector<TrainSample> samples;
  const int64_t local = cfg_.batch_size * cfg_.grad_accum;
  for (int64_t b = 0; b < local; ++b) {
    const uint64_t key = uint64_t(step) * uint64_t(local * shards_) + uint64_t(shard_ * local + b);
    const auto& family = by_family_[size_t(key % by_family_.size())];
    const int64_t index = family[size_t(mix(seed_, key) % family.size())];
    samples.push_back(make_sample(source_.frame(index), source_.info(index), short_side_, cfg_, seed_, key));
  }
  return collate(std::move(samples));
}

Batch BatchLoader::get(int64_t step) {
  if (!prefetch_.empty() && prefetch_.front().first != step) {  // not the next step (a jump): start over
    for (auto& [s, batch] : prefetch_) batch.wait();
    prefetch_.clear();
  }
  Batch batch;
  if (!prefetch_.empty()) {
    batch = prefetch_.front().second.get();
    prefetch_.pop_front();
  } else {
    batch = make(step);
  }
  for (int64_t next = prefetch_.empty() ? step + 1 : prefetch_.back().first + 1; next <= step + workers_; ++next)
    prefetch_.emplace_back(next, std::async(std::launch::async, [this, next] {
                             NoGradGuard no_grad;  // grad mode is per thread; data preparation records nothing anyway
                             // A fresh thread starts with OpenMP's default team size (every core), not
                             // --threads: N workers x all cores of spinning teams starved each other on
                             // the 16-core GPU machine (2 samples/s). The workers are the parallelism.
                             omp_set_num_threads(1);
                             return make(next);
                           }));
  return batch;
}

std::vector<int64_t> validation_indices(const FrameSource& source, int64_t count, const std::string& split) {
  std::vector<int64_t> idx = source.indices(split);
  if (idx.empty()) idx = source.indices("train");
  if (int64_t(idx.size()) > count) idx.resize(size_t(std::max<int64_t>(count, 0)));
  return idx;
}

std::vector<TrainSample> validation_samples(const FrameSource& source, int64_t short_side, const TrainConfig& cfg,
                                            uint64_t seed, int64_t count, const std::string& split) {
  const std::vector<int64_t> idx = validation_indices(source, count, split);
  std::vector<TrainSample> out;
  TrainConfig val_cfg = cfg;
  val_cfg.camera_dropout = 0.0;
  for (int64_t k = 0; k < int64_t(idx.size()); ++k)
    out.push_back(make_sample(source.frame(idx[k]), source.info(idx[k]), short_side, val_cfg, seed ^ 0x5EEDull, uint64_t(1) << 40 | uint64_t(k)));
  return out;
}

}  // namespace vigt::apps
