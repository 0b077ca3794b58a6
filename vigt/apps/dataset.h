#pragma once
// Where training and evaluation get their samples: a synthetic stream ("synth:seed=S,scenes=N")
// or a folder of frames in the nuScenes-style layout (one frame, or subfolders of frames, such as
// what vigt-synth writes). Every sample is a pure function of (data spec, index), and every
// training batch a pure function of (seed, step): that is what makes resume and determinism exact.
#include <cstdint>
#include <deque>
#include <future>
#include <memory>
#include <string>
#include <vector>

#include "data/frame.h"
#include "data/query_sampler.h"
#include "data/synth/sample.h"
#include "vigt/apps/train_config.h"
#include "vigt/vigt_model.h"

namespace vigt::apps {

struct SampleInfo {
  std::string name;    // scene folder or synthetic scene name
  std::string family;  // rig family ("nuscenes6", ..., or the folder's dataset name)
  std::string split;   // "train", "val" or "heldout"
};

class FrameSource {
 public:
  virtual ~FrameSource() = default;
  virtual int64_t size() const = 0;
  virtual SampleInfo info(int64_t index) const = 0;
  virtual data::Frame frame(int64_t index) const = 0;
  // Indices of a split ("train" also lists frames of a single-frame folder, so it can be overfit).
  std::vector<int64_t> indices(const std::string& split) const;
};

// "synth:seed=S,scenes=N[,res=R][,family=F][,cache=MB]" (family: only that rig family's scenes are in a split) or
// a folder; throws naming the spec when it is neither.
std::unique_ptr<FrameSource> open_source(const std::string& spec);

// "synth:seed=S,scenes=N[,res=R][,family=F][,images=rgb|depth][,cache=MB]" parsed (training and
// evaluation read the same spec). Throws std::invalid_argument naming the bad setting and the keys.
// Frames a source keeps in memory by default (synth: `cache=MB` sets it; about 0.6 MB a synthetic frame
// at the default resolution, 26 MB a nuScenes frame's six 1600 x 900 images).
inline constexpr int64_t kFrameCacheMb = 1024;

struct SynthSpec {
  uint64_t seed = 0;
  int64_t scenes = 64;
  synth::SynthConfig config;
  std::string family;     // empty: every family; else only its scenes are in a split
  int64_t cache_mb = kFrameCacheMb;  // frames kept in memory up to this size (0: render every visit)
};
SynthSpec parse_synth_spec(const std::string& spec);

// One training example: the cameras preprocessed for the network and the queries with labels.
struct TrainSample {
  model::CameraSet cameras;
  Tensor queries;  // f32 [N, 3]
  Tensor labels;   // f32 [N]
  SampleInfo info;
};

struct Batch {
  std::vector<model::CameraSet> cameras;
  Tensor queries;  // [B, N, 3]
  Tensor labels;   // [B, N]
  std::vector<SampleInfo> infos;
};

// Preprocesses a frame (shortest side -> short_side, ImageNet normalisation), samples its queries
// with (seed, key), optionally drops non-front cameras with probability `camera_dropout`, or zeroes
// every image (the image-blind control).
TrainSample make_sample(const data::Frame& frame, const SampleInfo& info, int64_t short_side, const TrainConfig& cfg,
                        uint64_t seed, uint64_t key);
Batch collate(std::vector<TrainSample> samples);
// The batch's tensors (images, queries, labels) on `device`; the data pipeline itself stays on the host.
Batch to_device(Batch batch, Device device);

// The training batches, balanced over rig families (step s, slot b draws family (s*B + b) mod F, then
// a scene of that family), prepared one step ahead on a background thread. With `shards` > 1 (data
// parallelism) the global batch is shards * B and shard r draws its part of it, keys
// s*(shards*B) + r*B + b: 2 shards of B see exactly the samples 1 shard of 2B sees.
//
// `workers` batches are prepared at once, each on its own thread with one OpenMP thread (steps
// s+1 .. s+workers while step s trains): a GPU step is shorter than one synthetic sample takes to
// render. workers = 0 prepares each batch in get(), on the calling thread and its whole OpenMP team
// (the renderer and the LiDAR simulator run their rows and rings in parallel): the CPU trainer's
// way, since a worker thread there competes with the team for the same cores and every parallel
// region it preempts waits for it (bench/NOTES.md, "Data preparation"). Each batch is a pure function
// of its step, so the worker count changes no result.
class BatchLoader {
 public:
  BatchLoader(const FrameSource& source, int64_t short_side, const TrainConfig& cfg, uint64_t seed, int64_t shard = 0,
              int64_t shards = 1, int64_t workers = 1);
  ~BatchLoader();
  Batch get(int64_t step);  // blocks until step's batch is ready; prefetches the next `workers` steps (0: none)
  Batch make(int64_t step) const;
  const std::vector<std::string>& families() const { return family_names_; }

 private:
  const FrameSource& source_;
  int64_t short_side_;
  TrainConfig cfg_;
  uint64_t seed_;
  int64_t shard_, shards_;
  std::vector<std::string> family_names_;
  std::vector<std::vector<int64_t>> by_family_;
  int64_t workers_;
  std::deque<std::pair<int64_t, std::future<Batch>>> prefetch_;  // (step, its batch), in step order
};

// The frames validation uses: the first `count` of `split`, or of train when there is none.
std::vector<int64_t> validation_indices(const FrameSource& source, int64_t count, const std::string& split = "val");

// Fixed validation samples (the first `count` of the val split, or of train when there is no
// val split), with queries keyed apart from training's.
std::vector<TrainSample> validation_samples(const FrameSource& source, int64_t short_side, const TrainConfig& cfg,
                                            uint64_t seed, int64_t count, const std::string& split = "val");

}  // namespace vigt::apps
