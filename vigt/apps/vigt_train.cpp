// vigt-train: train ViGT from LiDAR rays on this project's engine.
//
//   vigt-train --config configs/tiny.json --data synth:seed=1,scenes=64 --steps 1000 --seed 1 --out runs/tiny
//   vigt-train --resume runs/tiny            (continues exactly where the last checkpoint left off)
//   mpirun -np 4 vigt-train --config ...     (data parallel: docs/distributed.md)
//   vigt-train --device cuda --config ...    (the model, the step and the optimizer on the GPU)
//
// The step reads straight down, as in llm.c: load the batch, forward + loss, zero the gradients,
// backward, optimizer step. Everything a step draws at random is a function of (seed, step), and
// the checkpoint holds the weights, the optimizer state and the step: an interrupted and resumed run
// repeats the uninterrupted one bit for bit on the CPU.
//
// Data parallelism (mpirun / srun, N ranks): rank r draws its own part of every step's global batch
// (batch_size samples per rank, keys s*G + r*batch_size + b), the gradients are summed over the ranks
// in buckets while the backward pass is still running (GradReducer below), divided by N, and every
// rank takes the identical optimizer step from the identical mean gradient. Rank 0 alone writes the
// run folder; the checkpoint holds only global state, so a run resumes at any rank count.
#include <omp.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>
#include <unordered_map>

#include "autograd/engine.h"
#include "autograd/ops/ops.h"
#include "kernels/cuda/runtime.h"
#include "nn/optim.h"
#include "tensor/safetensors.h"
#include "tensor/view.h"
#include "vigt/apps/checkpoint.h"
#include "vigt/apps/dataset.h"
#include "vigt/apps/distributed.h"
#include "vigt/apps/training.h"
#include "vigt/apps/precision.h"

namespace fs = std::filesystem;
using namespace vigt;
using namespace vigt::apps;

namespace {

// LiDAR rays per validation frame scored for depth AbsRel and Chamfer: enough for a stable mean
// (the per-ray error is averaged), few enough that validation stays a small part of a run.
constexpr int64_t kValidationRays = 512;

std::atomic<bool> g_stop{false};
extern "C" void on_signal(int) { g_stop = true; }

std::string read_text(const fs::path& p) {
  std::ifstream in(p);
  if (!in) throw std::runtime_error(p.string() + ": cannot read");
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// Writes `text` to `path` atomically (temp + rename).
void write_text(const fs::path& path, const std::string& text) {
  const fs::path tmp = path.string() + ".tmp";
  {
    std::ofstream out(tmp, std::ios::trunc);
    out << text;
    if (!out) throw std::runtime_error(tmp.string() + ": write failed");
  }
  fs::rename(tmp, path);
}

// Keeps the metrics lines of steps before `step` (a resumed run rewrites what follows).
void truncate_metrics(const fs::path& path, int64_t step) {
  if (!fs::exists(path)) return;
  std::ifstream in(path);
  std::string line, kept;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    try {
      if (nlohmann::json::parse(line).value("step", int64_t(-1)) < step) kept += line + "\n";
    } catch (const std::exception&) {
      break;  // a line cut by a crash: everything after it is rewritten
    }
  }
  write_text(path, kept);
}

std::string format_eta(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0) return "--:--";
  const long s = long(seconds);
  char buf[32];
  if (s >= 3600) std::snprintf(buf, sizeof buf, "%ld:%02ld:%02ld", s / 3600, (s / 60) % 60, s % 60);
  else std::snprintf(buf, sizeof buf, "%02ld:%02ld", s / 60, s % 60);
  return buf;
}

double seconds_since(std::chrono::steady_clock::time_point t) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count();
}

// Sums the gradients of `params` over the ranks and divides by the world size, in buckets of about
// `bucket_bytes`, started during the backward pass. Buckets hold the parameters in reverse order
// (the last layers' gradients are complete first) and are launched strictly in bucket order, so
// every rank issues the same collectives in the same order whatever order its backward completes
// them in. Each bucket also carries one flag per parameter (1 where this rank has a gradient): a
// parameter no rank has a gradient for stays without one, as in a single process, where AdamW then
// skips it; one that some rank has gets the sum (zeros from the others).
//
// A bucket is a flat f32 tensor on the parameters' device, filled and read with the engine's own
// copies, so the same code reduces host gradients over MPI and device gradients over NCCL (which
// all-reduces GPU memory in place, on its own stream, after the copies queued before it).
class GradReducer {
 public:
  GradReducer(Communicator& comm, const std::vector<Tensor>& params, size_t bucket_bytes) : comm_(comm), params_(params) {
    Bucket current;
    for (size_t k = params.size(); k-- > 0;) {
      const Tensor& p = params[k];
      if (p.dtype() != DType::f32) throw std::runtime_error("data parallelism: parameters must be f32, one is " + std::string(dtype_name(p.dtype())));
      if (p.device() != params[0].device()) throw std::runtime_error("data parallelism: the parameters are on more than one device");
      index_[p.impl()] = k;
      if (!current.params.empty() && (current.numel + size_t(p.numel())) * sizeof(float) > bucket_bytes) {
        buckets_.push_back(std::move(current));
        current = Bucket{};
      }
      current.params.push_back(k);
      current.numel += size_t(p.numel());
    }
    if (!current.params.empty()) buckets_.push_back(std::move(current));
    const Device device = params.empty() ? Device::cpu : params[0].device();  // main() checked it suits comm
    slots_.assign(params.size(), {});
    for (size_t b = 0; b < buckets_.size(); ++b) {
      Bucket& bk = buckets_[b];
      bk.flat = empty({int64_t(bk.numel + bk.params.size())}, DType::f32, device);
      size_t off = 0;
      for (size_t i = 0; i < bk.params.size(); ++i) {
        slots_[bk.params[i]] = {b, off, bk.numel + i};
        off += size_t(params[bk.params[i]].numel());
      }
    }
  }
  size_t buckets() const { return buckets_.size(); }
  // Buckets whose all-reduce started during the backward (overlapped), out of all started.
  int64_t launched_early() const { return launched_early_; }
  int64_t launched() const { return launched_; }

  // Starts a round: the next backward's hook reports complete gradients here.
  void begin() {
    for (Bucket& b : buckets_) {
      b.ready = 0;
      b.work.reset();
    }
    reported_.assign(params_.size(), false);
    next_launch_ = 0;
    in_backward_ = true;
  }
  void on_grad_ready(const Tensor& leaf) {
    auto it = index_.find(leaf.impl());
    if (it == index_.end() || reported_[it->second]) return;  // not ours (or already packed)
    pack(it->second);
  }
  // After the backward: packs what the hook did not see (parameters the last backward did not
  // reach), launches the rest, waits, and writes the mean gradients back. Returns the seconds spent
  // waiting (the communication the backward did not hide).
  double finish() {
    in_backward_ = false;
    for (size_t k = 0; k < params_.size(); ++k)
      if (!reported_[k]) pack(k);
    const auto t0 = std::chrono::steady_clock::now();
    const double world = double(comm_.world_size());
    for (Bucket& bk : buckets_) {
      bk.work->wait();
      const std::vector<double> flags = to_vector(view::narrow(bk.flat, 0, int64_t(bk.numel), int64_t(bk.params.size())));
      // A division, not a multiplication by 1/N: exact for N a power of two, one rounding otherwise.
      const Tensor sums = view::narrow(bk.flat, 0, 0, int64_t(bk.numel));
      Tensor mean = sums;
      if (world != 1) {
        NoGradGuard no_grad;
        mean = div(sums, world);
      }
      for (size_t i = 0; i < bk.params.size(); ++i) {
        const Tensor& p = params_[bk.params[i]];
        const Slot& sl = slots_[bk.params[i]];
        if (flags[i] == 0.0) {  // no rank had a gradient
          p.set_grad(Tensor());
          continue;
        }
        Tensor g = p.grad();
        if (!g.defined() || !g.is_contiguous()) {
          g = empty(p.shape(), DType::f32, p.device());
          p.set_grad(g);
        }
        copy_into(g, slice_of(mean, sl.offset, p));
      }
    }
    return seconds_since(t0);
  }

 private:
  struct Bucket {
    std::vector<size_t> params;
    size_t numel = 0;
    Tensor flat;  // the gradients, then one has-gradient flag per parameter
    size_t ready = 0;
    std::unique_ptr<CommWork> work;
  };
  struct Slot {
    size_t bucket = 0, offset = 0, flag = 0;
  };

  // Parameter p's part of a flat bucket tensor, shaped as p.
  static Tensor slice_of(const Tensor& flat, size_t offset, const Tensor& p) {
    return view::reshape_view(view::narrow(flat, 0, int64_t(offset), p.numel()), p.shape());
  }

  void pack(size_t k) {
    reported_[k] = true;
    const Slot& sl = slots_[k];
    Bucket& bk = buckets_[sl.bucket];
    const Tensor& g = params_[k].grad();
    const Tensor dst = slice_of(bk.flat, sl.offset, params_[k]);
    if (g.defined()) copy_into(dst, g);
    else fill(dst, 0.0);
    fill(view::narrow(bk.flat, 0, int64_t(sl.flag), 1), g.defined() ? 1.0 : 0.0);
    if (++bk.ready == bk.params.size())
      while (next_launch_ < buckets_.size() && buckets_[next_launch_].ready == buckets_[next_launch_].params.size()) {
        Bucket& go = buckets_[next_launch_++];
        go.work = comm_.all_reduce_sum_async(go.flat.data<float>(), size_t(go.flat.numel()));
        launched_++;
        if (in_backward_) launched_early_++;
      }
  }

  Communicator& comm_;
  std::vector<Tensor> params_;
  std::vector<Bucket> buckets_;
  std::vector<Slot> slots_;
  std::unordered_map<const TensorImpl*, size_t> index_;
  std::vector<bool> reported_;
  size_t next_launch_ = 0;
  bool in_backward_ = false;
  int64_t launched_ = 0, launched_early_ = 0;
};

// Installs the engine's grad-ready hook for one backward.
struct GradHookScope {
  explicit GradHookScope(GradReducer* r) {
    if (r) autograd::set_grad_ready_hook([r](const Tensor& leaf) { r->on_grad_ready(leaf); });
  }
  ~GradHookScope() { autograd::set_grad_ready_hook({}); }
};

// Every parameter's bytes (and the optimizer's moments), for the checks that ranks agree.
std::string weights_fingerprint(const model::ViGT& model) {
  std::string all;
  for (const auto& [name, t] : model.state_dict()) {
    const Tensor c = contiguous_copy(on_device(t, Device::cpu));
    all += name + ":" + fingerprint(c.raw_data(), size_t(c.numel()) * c.element_size()) + ";";
  }
  return fingerprint(all);
}
std::string optimizer_fingerprint(const nn::AdamW& optimizer) {
  std::string all = std::to_string(optimizer.steps_taken()) + ";";
  for (const auto& [name, t] : optimizer.state()) {
    const Tensor c = contiguous_copy(on_device(t, Device::cpu));
    all += name + ":" + fingerprint(c.raw_data(), size_t(c.numel()) * c.element_size()) + ";";
  }
  return fingerprint(all);
}

// Per-rank time, summed over the steps this process ran.
struct RankTiming {
  double data = 0, compute = 0, comm_wait = 0, optimizer = 0, validation = 0, checkpoint = 0, total = 0;
};

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"vigt-train: train ViGT from LiDAR rays"};
  std::string config_path, data_spec, out_dir, resume_dir, init_weights;
  int64_t steps = -1, threads = 0, stop_after = -1;
  uint64_t seed = 0;
  bool quiet = false;
  int64_t batch_size = -1, loader_workers = -1;
  CommOptions comm_options;
  double bucket_mb = 16;
  std::string fault, device_arg = "cpu";
  app.add_option("--config", config_path, "model + training config (configs/tiny.json)");
  app.add_option("--data", data_spec, "synth:seed=S,scenes=N[,res=R][,family=F][,images=rgb|depth] or a folder of nuScenes-style frames");
  app.add_option("--steps", steps, "optimizer steps (default: the config's train.steps)");
  app.add_option("--seed", seed, "seed of the initialisation and of every random draw");
  app.add_option("--out", out_dir, "run folder (config, metrics.jsonl, checkpoints, summary)");
  app.add_option("--resume", resume_dir, "continue the run in this folder from its last checkpoint");
  app.add_option("--init-weights", init_weights, "start from these weights (safetensors, official key names)");
  app.add_option("--threads", threads, "OpenMP threads (default: all cores)");
  app.add_option("--device", device_arg, "where the model trains: cpu or cuda (the data pipeline and validation rendering stay on the CPU)")
      ->check(CLI::IsMember({"cpu", "cuda"}));
  apps::PrecisionFlags precision;
  apps::add_precision_flags(app, precision);
  app.add_flag("--quiet", quiet, "no progress bar");
  app.add_option("--stop-after", stop_after, "stop as if interrupted once this step is reached (checkpoint, exit 130)");
  app.add_option("--loader-workers", loader_workers,
                 "batches prepared on their own threads ahead of the step (default: 0 on the CPU - each batch is prepared "
                 "at the start of its step on all --threads -, 4 with --device cuda)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--batch-size", batch_size, "samples per rank and step (default: the config's train.batch_size)");
  app.add_option("--dist", comm_options.backend, "data parallelism: auto (mpi when launched by mpirun/srun), single, mpi, nccl");
  app.add_option("--comm-timeout", comm_options.timeout_s, "seconds a collective may wait for the other ranks before the job is ended");
  app.add_option("--bucket-mb", bucket_mb, "gradient all-reduce bucket size (MiB)");
  app.add_option("--inject-fault", fault, "for the tests: RANK:STEP:hang|exit makes that rank hang or die before that step")->group("");
  CLI11_PARSE(app, argc, argv);

  std::unique_ptr<Communicator> comm;
  try {
    comm = make_communicator(comm_options);
    const Device device = device_arg == "cuda" ? Device::cuda : Device::cpu;
    const int rank = comm->rank(), world = comm->world_size();
    // The gradient reducer and the ranks' agreement checks run whenever a communicator other than the
    // single process is in use, also for one rank (mpirun -np 1, or --dist nccl on one GPU): the path
    // of G ranks, with the all-reduce the identity.
    const bool distributed = comm->backend() != "single";
    // Every rank reduces its gradients where they live: host memory over MPI, device memory over NCCL.
    if (distributed && (device == Device::cuda) != comm->device_buffers())
      throw CollectiveError("--dist " + comm->backend() + " all-reduces " + (comm->device_buffers() ? "GPU" : "host") +
                            " memory, but this run trains on the " + (device == Device::cuda ? "GPU" : "CPU") +
                            ": use --dist nccl with --device cuda, --dist mpi (or auto) with --device cpu");
    if (device == Device::cuda) cuda::init();  // throws, saying why, where there is no GPU or no CUDA in this build
    apps::apply_precision_flags(precision, device);
    const bool lead = rank == 0;  // the rank that writes the run folder and prints
    if (threads > 0) omp_set_num_threads(int(threads));
    std::string model_json, train_json;
    int64_t start_step = 0;
    CheckpointMeta resumed;
    fs::path resume_from;
    if (!resume_dir.empty()) {
      if (out_dir.empty()) out_dir = resume_dir;
      auto ckpts = list_checkpoints(resume_dir);
      if (ckpts.empty()) throw std::runtime_error(resume_dir + ": no complete checkpoint to resume from");
      resume_from = ckpts.back();
      resumed = read_checkpoint_meta(resume_from);
      model_json = resumed.model_config_json;
      train_json = resumed.train_config_json;
      if (data_spec.empty()) data_spec = resumed.data_spec;
      seed = resumed.seed;
      start_step = resumed.step;
    } else {
      if (config_path.empty() || data_spec.empty() || out_dir.empty())
        throw std::runtime_error("need --config, --data and --out (or --resume DIR)");
      model_json = read_text(config_path);
      train_json = model_json;
    }
    const model::ViGTConfig mcfg = model::ViGTConfig::from_json_text(model_json, config_path.empty() ? resume_from.string() : config_path);
    TrainConfig tcfg = TrainConfig::from_json_text(train_json, config_path.empty() ? resume_from.string() : config_path);
    if (steps >= 0) tcfg.steps = steps;
    if (batch_size > 0) tcfg.batch_size = batch_size;
    if (bucket_mb <= 0) throw std::invalid_argument("--bucket-mb must be > 0");
    // The run's own record of its settings (steps included), reused verbatim on resume.
    nlohmann::json run_config = nlohmann::json::parse(model_json);
    run_config["train"] = nlohmann::json::parse(tcfg.to_json());
    const std::string run_config_text = run_config.dump(2);

    const fs::path metrics_path = fs::path(out_dir) / "metrics.jsonl";
    if (lead) {
      fs::create_directories(out_dir);
      write_text(fs::path(out_dir) / "config.json", run_config_text + "\n");
    }

    // --- model, optimizer, schedule, data ---------------------------------------------------------
    model::ViGT model(mcfg, seed);
    model.freeze("model.encoder.cam_encoder.backbone.cls_token");   // unused by ViGT (official: frozen)
    model.freeze("model.encoder.cam_encoder.backbone.mask_token");
    if (!init_weights.empty() && resume_from.empty()) {
      std::map<std::string, Tensor> w;
      SafetensorsFile f = SafetensorsFile::open(init_weights);
      for (const auto& n : f.names()) w[n] = f.get(n);
      model.load_state_dict(w, init_weights);
    }
    model.to(device);  // before the optimizer, whose moments live next to the parameters
    nn::AdamW optimizer(nn::decay_groups(model, tcfg.weight_decay), {tcfg.lr, tcfg.beta1, tcfg.beta2, tcfg.eps});
    const int64_t warmup = int64_t(std::llround(tcfg.warmup_fraction * double(tcfg.steps)));
    const nn::WarmupCosine schedule{tcfg.lr, tcfg.min_lr, warmup, tcfg.steps};
    CheckpointMeta meta;
    meta.seed = seed;
    meta.data_spec = data_spec;
    meta.model_config_json = run_config_text;
    meta.train_config_json = run_config_text;
    if (!resume_from.empty()) {
      meta = load_checkpoint(resume_from, model, &optimizer);
      meta.model_config_json = meta.train_config_json = run_config_text;  // --steps may have grown
      if (lead) std::fprintf(stderr, "resuming %s at step %lld\n", resume_from.string().c_str(), (long long)meta.step);
    }
    if (lead) truncate_metrics(metrics_path, start_step);

    // Every rank must run the same job from the same state: a rank given other arguments, another
    // config or another checkpoint would silently train something else (or deadlock later).
    if (distributed)
      check_same_on_all_ranks(*comm, {{"config", fingerprint(run_config_text)},
                                      {"data", fingerprint(data_spec)},
                                      {"seed/steps", fingerprint(std::to_string(seed) + "/" + std::to_string(start_step) + "/" +
                                                                 std::to_string(tcfg.steps) + "/" + std::to_string(stop_after) + "/" +
                                                                 std::to_string(bucket_mb))},
                                      {"resume checkpoint", fingerprint(resume_from.filename().string())},
                                      {"weights", weights_fingerprint(model)},
                                      {"optimizer state", optimizer_fingerprint(optimizer)}},
                              "the ranks were not started alike (every rank needs the same config, data, seed, arguments, "
                              "weights and resume checkpoint)");

    auto source = open_source(data_spec);
    const int64_t short_side = mcfg.image_short_side;
    // On the CPU a prefetch thread would compete with the OpenMP team for the same cores (dataset.h).
    if (loader_workers < 0) loader_workers = device == Device::cuda ? 4 : 0;
    BatchLoader loader(*source, short_side, tcfg, seed, rank, world, loader_workers);
    const auto val = tcfg.val_every > 0 ? validation_samples(*source, short_side, tcfg, seed, tcfg.val_samples) : std::vector<TrainSample>{};
    std::vector<data::Frame> val_frames;  // the same scenes, for depth along their LiDAR rays
    if (tcfg.val_every > 0)
      for (int64_t i : validation_indices(*source, tcfg.val_samples)) val_frames.push_back(source->frame(i));
    const std::vector<Tensor> params = model.parameters(/*trainable_only=*/true);
    std::unique_ptr<GradReducer> reducer;
    if (distributed) reducer = std::make_unique<GradReducer>(*comm, params, size_t(bucket_mb * 1024 * 1024));
    const int64_t global_batch = tcfg.batch_size * tcfg.grad_accum * world;
    if (lead) {
      std::fprintf(stderr, "vigt-train: %s, %lld parameters, data %s (%lld scenes, families:", mcfg.name.c_str(),
                   (long long)model.num_parameters(true), data_spec.c_str(), (long long)source->size());
      for (const auto& f : loader.families()) std::fprintf(stderr, " %s", f.c_str());
      std::fprintf(stderr, "), %d threads, %s, steps %lld..%lld\n", omp_get_max_threads(),
                   device == Device::cuda ? ("cuda: " + cuda::device_name()).c_str() : "cpu", (long long)start_step, (long long)tcfg.steps);
      if (distributed)
        std::fprintf(stderr, "data parallel: %s, %d rank%s, global batch %lld (%lld per rank), %zu gradient buckets of <= %.1f MiB\n",
                     comm->backend().c_str(), world, world == 1 ? "" : "s", (long long)global_batch, (long long)(global_batch / world), reducer->buckets(), bucket_mb);
    }
    // --inject-fault RANK:STEP:hang|exit (the tests' dead or stuck rank).
    int fault_rank = -1;
    int64_t fault_step = -1;
    std::string fault_kind;
    if (!fault.empty()) {
      const size_t a = fault.find(':'), b = fault.find(':', a == std::string::npos ? a : a + 1);
      if (a == std::string::npos || b == std::string::npos) throw std::invalid_argument("--inject-fault " + fault + ": expected RANK:STEP:hang|exit");
      fault_rank = std::stoi(fault.substr(0, a));
      fault_step = std::stoll(fault.substr(a + 1, b - a - 1));
      fault_kind = fault.substr(b + 1);
      if (fault_kind != "hang" && fault_kind != "exit") throw std::invalid_argument("--inject-fault " + fault + ": expected hang or exit");
    }

    std::signal(SIGINT, on_signal);
    std::signal(SIGTERM, on_signal);
    std::ofstream metrics;
    if (lead) metrics.open(metrics_path, std::ios::app);
    const bool tty = isatty(2) && !quiet && lead;
    const auto t_start = std::chrono::steady_clock::now();
    double last_loss = NAN;
    int64_t step = start_step;
    RankTiming timing;
    bool interrupted = false;  // with several ranks: agreed by all of them (see the control all-reduce)

    auto save = [&](int64_t next_step) {
      const auto t0 = std::chrono::steady_clock::now();
      // Every rank must hold the same weights, or the checkpoint is one rank's story: verified
      // here (cheap next to writing the file), so a divergence is caught at the latest save.
      if (distributed)
        check_same_on_all_ranks(*comm, {{"weights", weights_fingerprint(model)}, {"optimizer state", optimizer_fingerprint(optimizer)}},
                                "the ranks' models diverged by step " + std::to_string(next_step) + " (a bug: please report it)");
      if (lead) {
        meta.step = next_step;
        meta.optimizer_steps = optimizer.steps_taken();
        save_checkpoint(checkpoint_path(out_dir, next_step), model, optimizer, meta);
        prune_checkpoints(out_dir, tcfg.keep_last);
      }
      timing.checkpoint += seconds_since(t0);
    };

    // --- the loop ------------------------------------------------------------------------------------
    for (; step < tcfg.steps && !(distributed ? interrupted : g_stop.load()); ++step) {
      if (step == stop_after) {
        interrupted = true;
        break;
      }
      if (rank == fault_rank && step == fault_step) {
        std::fprintf(stderr, "vigt-train: rank %d: --inject-fault: %s before step %lld\n", rank, fault_kind == "hang" ? "hanging" : "dying", (long long)step);
        if (fault_kind == "exit") std::_Exit(9);
        for (;;) std::this_thread::sleep_for(std::chrono::seconds(1));
      }
      const auto t0 = std::chrono::steady_clock::now();
      Batch batch = loader.get(step);                                          // 1. load the batch
      const auto t_loaded = std::chrono::steady_clock::now();
      const double lr = schedule.lr(step);
      optimizer.zero_grad();                                                   // 2. zero the gradients
      double loss_sum = 0;
      const int64_t micro = tcfg.batch_size;
      for (int64_t a = 0; a < tcfg.grad_accum; ++a) {
        Batch part;
        for (int64_t b = a * micro; b < (a + 1) * micro; ++b) part.cameras.push_back(batch.cameras[size_t(b)]);
        part.queries = narrow(batch.queries, 0, a * micro, micro);
        part.labels = narrow(batch.labels, 0, a * micro, micro);
        Tensor loss = forward_loss(model, part);                               // 3. forward + loss
        // With several ranks, the last micro-batch's backward hands each finished gradient to the
        // reducer, which all-reduces it while the backward goes on.
        const bool last = a + 1 == tcfg.grad_accum;
        if (reducer && last) reducer->begin();
        GradHookScope hook(reducer && last ? reducer.get() : nullptr);
        backward(tcfg.grad_accum > 1 ? loss / double(tcfg.grad_accum) : loss); // 4. backward
        loss_sum += loss.item();
      }
      const auto t_computed = std::chrono::steady_clock::now();
      double loss_value = loss_sum / double(tcfg.grad_accum);
      double comm_wait = 0;
      if (reducer) {
        comm_wait = reducer->finish();                                         // 4b. mean gradient over the ranks
        // The global loss, and one stop decision for all: a signal reaches the ranks at different
        // moments, and a rank that stopped alone would leave the others waiting.
        const auto tc = std::chrono::steady_clock::now();
        double control[2] = {loss_value, g_stop ? 1.0 : 0.0};
        comm->all_reduce_sum(control, 2);
        loss_value = control[0] / double(world);
        interrupted = interrupted || control[1] > 0;
        comm_wait += seconds_since(tc);
      }
      const auto t_reduced = std::chrono::steady_clock::now();
      const double grad_norm = tcfg.clip_grad_norm > 0 ? nn::clip_grad_norm(params, tcfg.clip_grad_norm) : nn::grad_norm(params);
      bool skipped = false;
      if (std::isfinite(loss_value) && std::isfinite(grad_norm)) {
        optimizer.step(lr);                                                    // 5. optimizer step
      } else {
        skipped = true;
        meta.bad_steps++;
        if (lead)
          std::fprintf(stderr, "\nwarning: step %lld: non-finite %s (loss %g, grad norm %g): step skipped (%lld of %lld allowed)\n",
                       (long long)step, std::isfinite(loss_value) ? "gradient" : "loss", loss_value, grad_norm,
                       (long long)meta.bad_steps, (long long)tcfg.max_bad_steps);
        if (meta.bad_steps > tcfg.max_bad_steps)  // every rank counts the same steps: all stop here together
          throw CollectiveError("stopping: " + std::to_string(meta.bad_steps) + " non-finite steps (train.max_bad_steps = " +
                                   std::to_string(tcfg.max_bad_steps) + "); lower the learning rate or check the data");
      }
      const double dt = seconds_since(t0), data_wait = std::chrono::duration<double>(t_loaded - t0).count();
      timing.data += data_wait;
      timing.compute += std::chrono::duration<double>(t_computed - t_loaded).count();
      timing.comm_wait += comm_wait;
      timing.optimizer += seconds_since(t_reduced);
      const double samples_per_s = double(global_batch) / dt;
      const double gflops = step_flops(mcfg, batch) * double(world) / dt / 1e9;
      const double mfu = gflops / (tcfg.peak_gflops * double(world));
      last_loss = loss_value;

      // data_s: how long the step waited for its batch (with loader workers the batches are prepared
      // ahead and a data_s near time_s means the input pipeline, not the model, sets the pace; with
      // --loader-workers 0, the CPU default, it is the batch's preparation on the step's threads).
      nlohmann::json m = {{"step", step}, {"loss", loss_value}, {"lr", lr}, {"grad_norm", grad_norm}, {"time_s", dt},
                          {"data_s", data_wait},
                          {"samples_per_s", samples_per_s}, {"gflops", gflops}, {"mfu", mfu}, {"skipped", skipped}};
      if (distributed) {
        m["ranks"] = world;
        m["comm_wait_s"] = comm_wait;  // rank 0's; the per-rank totals are printed at the end
      }
      const bool validate = tcfg.val_every > 0 && !val.empty() && ((step + 1) % tcfg.val_every == 0 || step + 1 == tcfg.steps);
      if (validate) {
        const auto tv = std::chrono::steady_clock::now();
        double v;
        if (world == 1) {
          v = validation_loss(model, val);
        } else {
          // Each rank evaluates every world-th sample; the sum is exchanged.
          NoGradGuard no_grad;
          double total = 0;
          for (size_t k = size_t(rank); k < val.size(); k += size_t(world)) total += forward_loss(model, collate({val[k]})).item();
          comm->all_reduce_sum(&total, 1);
          v = total / double(val.size());
        }
        m["val_loss"] = v;
        if (lead) {  // depth metrics on rank 0 alone: every rank holds the same weights
          const DepthValidation d = validation_depth(model, val, val_frames, kValidationRays);
          m["val_absrel"] = d.absrel;
          m["val_chamfer"] = d.chamfer;
        }
        if (v < meta.best_val_loss) {
          meta.best_val_loss = v;
          meta.step = step + 1;
          meta.optimizer_steps = optimizer.steps_taken();
          if (lead) save_checkpoint(fs::path(out_dir) / "best.safetensors", model, optimizer, meta);
        }
        timing.validation += seconds_since(tv);
      }
      if (lead) {
        metrics << m.dump() << "\n";
        metrics.flush();
      }

      const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
      const double eta = elapsed / double(step + 1 - start_step) * double(tcfg.steps - step - 1);
      if (lead && (tty || !quiet)) {
        const int width = 24, filled = int(double(width) * double(step + 1) / double(std::max<int64_t>(1, tcfg.steps)));
        std::string bar(size_t(filled), '#');
        bar.resize(size_t(width), '.');
        char line[256];
        std::snprintf(line, sizeof line, "[%s] step %lld/%lld  loss %.4f  |g| %.3f  lr %.2e  %.2f samples/s  %.1f GFLOP/s (MFU %.1f%%)  ETA %s",
                      bar.c_str(), (long long)step + 1, (long long)tcfg.steps, loss_value, grad_norm, lr, samples_per_s, gflops,
                      100 * gflops / tcfg.peak_gflops, format_eta(eta).c_str());
        if (distributed) {
          const size_t used = std::strlen(line);
          std::snprintf(line + used, sizeof line - used, "  comm wait %.0f%%", 100 * comm_wait / dt);
        }
        if (tty) std::fprintf(stderr, "\r%s", line);
        else if ((step + 1) % 10 == 0 || step + 1 == tcfg.steps || step == start_step) std::fprintf(stderr, "%s\n", line);
        if (validate)
          std::fprintf(stderr, "%sval loss %.4f (best %.4f)  depth AbsRel %.4f  Chamfer %.3f m\n", tty ? "\n" : "", m["val_loss"].get<double>(),
                       meta.best_val_loss, m["val_absrel"].get<double>(), m["val_chamfer"].get<double>());
      }
      if (tcfg.checkpoint_every > 0 && (step + 1) % tcfg.checkpoint_every == 0) save(step + 1);
    }
    if (tty) std::fprintf(stderr, "\n");
    if (!distributed) interrupted = interrupted || g_stop;
    save(step);
    const double total = seconds_since(t_start);
    timing.total = total;
    nlohmann::json summary = {{"steps", step}, {"final_loss", last_loss}, {"best_val_loss", meta.best_val_loss < 1e299 ? nlohmann::json(meta.best_val_loss) : nlohmann::json(nullptr)},
                              {"seconds", total}, {"bad_steps", meta.bad_steps}, {"interrupted", interrupted},
                              {"parameters", model.num_parameters(true)}, {"data", data_spec}, {"seed", seed},
                              // This rank's wall time by phase, over the steps this process ran.
                              {"time_split_s", {{"data", timing.data}, {"compute", timing.compute}, {"comm_wait", timing.comm_wait},
                                                {"optimizer", timing.optimizer}, {"validation", timing.validation},
                                                {"checkpoint", timing.checkpoint}}}};
    if (distributed) {
      // Per-rank timing (docs/distributed.md reads it): every rank's totals, printed by rank 0.
      const CommStats cs = comm->stats();
      nlohmann::json mine = {{"rank", rank},           {"data_s", timing.data},         {"compute_s", timing.compute},
                             {"comm_wait_s", timing.comm_wait}, {"comm_busy_s", cs.busy_s}, {"optimizer_s", timing.optimizer},
                             {"validation_s", timing.validation}, {"checkpoint_s", timing.checkpoint}, {"total_s", timing.total},
                             {"allreduce_mib", double(cs.bytes) / (1024.0 * 1024.0)}, {"collectives", cs.collectives},
                             {"buckets_overlapped", reducer->launched_early()}, {"buckets", reducer->launched()}};
      const std::vector<std::string> all = comm->all_gather(mine.dump());
      if (lead) {
        const int64_t ran = step - start_step;
        std::fprintf(stderr, "per-rank time over %lld steps (s): compute = forward+backward, comm wait = all-reduce time not hidden by the backward,\n"
                             "comm busy = time any all-reduce was in flight (hidden or not), overlapped = gradient buckets started during the backward\n",
                     (long long)ran);
        std::fprintf(stderr, "  rank     data  compute  comm-wait  optimizer  validation  checkpoint    total | comm-busy  MiB-reduced  overlapped\n");
        nlohmann::json ranks = nlohmann::json::array();
        for (const std::string& s : all) {
          const auto j = nlohmann::json::parse(s);
          ranks.push_back(j);
          const std::string overlapped = std::to_string(j["buckets_overlapped"].get<int64_t>()) + "/" + std::to_string(j["buckets"].get<int64_t>());
          std::fprintf(stderr, "  %4d %8.2f %8.2f %10.2f %10.2f %11.2f %11.2f %8.2f | %9.2f %12.1f %11s\n", j["rank"].get<int>(), j["data_s"].get<double>(),
                       j["compute_s"].get<double>(), j["comm_wait_s"].get<double>(), j["optimizer_s"].get<double>(), j["validation_s"].get<double>(),
                       j["checkpoint_s"].get<double>(), j["total_s"].get<double>(), j["comm_busy_s"].get<double>(), j["allreduce_mib"].get<double>(),
                       overlapped.c_str());
        }
        summary["ranks"] = ranks;
        summary["global_batch"] = global_batch;
      }
    }
    if (lead) write_text(fs::path(out_dir) / "summary.json", summary.dump(2) + "\n");
    comm->finalize();
    if (interrupted) {
      if (lead) std::fprintf(stderr, "interrupted: saved %s; continue with --resume %s\n", checkpoint_path(out_dir, step).string().c_str(), out_dir.c_str());
      return 130;
    }
    if (lead && !distributed)
      std::fprintf(stderr, "time (s): data wait %.1f, forward+backward %.1f, optimizer %.1f, validation %.1f, checkpoints %.1f\n", timing.data,
                   timing.compute, timing.optimizer, timing.validation, timing.checkpoint);
    if (lead) std::fprintf(stderr, "done: %lld steps in %.1f s; results in %s (metrics.jsonl, summary.json, checkpoints)\n", (long long)step, total, out_dir.c_str());
    return 0;
  } catch (const CollectiveError& e) {
    // Raised on every rank at once: each reports it and the job ends cleanly.
    if (comm && comm->world_size() > 1) {
      std::fprintf(stderr, "\nvigt-train: rank %d of %d: error: %s\n", comm->rank(), comm->world_size(), e.what());
      comm->finalize();
    } else {
      std::fprintf(stderr, "\nvigt-train: error: %s\n", e.what());
    }
    return 1;
  } catch (const std::exception& e) {
    // Only this rank knows: end every rank now rather than leave them waiting in a collective.
    if (comm && comm->world_size() > 1) comm->abort(std::string("error: ") + e.what(), 1);
    std::fprintf(stderr, "\nvigt-train: error: %s\n", e.what());
    return 1;
  }
}
