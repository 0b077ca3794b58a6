// The whole ViGT on the GPU (vigt-train / vigt-infer --device cuda): the forward of the paper
// configuration (6 cameras of 192 x 341, 300K query points) and training steps, in exact f32, in the
// TF32 mode (cuda::set_allow_tf32) and with BF16 autocast (autograd/autocast.h, with TF32 for the f32
// ops it leaves, as vigt-train --bf16 --tf32), against the same model on the CPU where affordable.
//
// Names: <config>/<f32|tf32|bf16>/forward/<cams>x<H>x<W>/<points>   encode + decode, no autograd graph;
//        <config>/<f32|tf32|bf16>/train_step/b<B>/<points>           forward + BCE + backward + clip + AdamW;
//        cpu/tiny/train_step/b1/4096                             the same tiny step on the CPU (baseline).
// Timing: CUDA events around one call per iteration (the host work of each op - autograd bookkeeping,
// launches - is inside, as a user sees it), warm-up excluded; run with --benchmark_repetitions=N
// --benchmark_report_aggregates_only=true and read the medians. Inputs: uniform random images in [-1, 1]
// and queries uniform in the ROI, labels 0/1 alternating (the time does not depend on the values).
// Counter peak_mib is the caching allocator's peak device memory of the process so far: run one case
// alone (--benchmark_filter) for that case's own peak.
#include <benchmark/benchmark.h>

#include <chrono>
#include <optional>
#include <string>

#include "autograd/autocast.h"
#include "autograd/engine.h"
#include "autograd/ops/ops.h"
#include "cuda_timing.h"
#include "kernels/cuda/runtime.h"
#include "nn/optim.h"
#include "tensor/random.h"
#include "vigt/vigt_model.h"

namespace {

using namespace vigt;

std::string configs_dir() {
  const char* env = std::getenv("VIGT_CONFIGS_DIR");  // the device machine runs from another checkout
  return env ? env : VIGT_CONFIGS_DIR;
}

using bench::gpu_ready;

enum class Precision { f32, tf32, bf16 };
const char* precision_name(Precision p) { return p == Precision::f32 ? "f32" : p == Precision::tf32 ? "tf32" : "bf16"; }

// The device's math modes for one benchmark, restored to exact f32 when it ends.
struct PrecisionScope {
  AutocastBf16 autocast;
  explicit PrecisionScope(Precision p) : autocast(p == Precision::bf16) { cuda::set_allow_tf32(p != Precision::f32); }
  ~PrecisionScope() { cuda::set_allow_tf32(false); }
};

struct Inputs {
  std::vector<model::CameraSet> cameras;  // per sample
  Tensor queries, labels;                 // [B, N, 3], [B, N]
};

Inputs random_inputs(const model::ViGTConfig& cfg, int64_t batch, int64_t cams, int64_t points, Device device) {
  Generator gen(3);
  const int64_t h = cfg.image_short_side, w = cfg.image_short_side * 16 / 9;  // nuScenes' 1600 x 900
  Inputs in;
  for (int64_t b = 0; b < batch; ++b) {
    model::CameraSet s;
    for (int64_t c = 0; c < cams; ++c) s.images.push_back(to_device(uniform({3, h, w}, -1, 1, DType::f32, gen), device));
    s.front_index = 0;
    for (int64_t c = 0; c < cams; ++c) s.slots.push_back(c);
    in.cameras.push_back(s);
  }
  Tensor u = uniform({batch, points, 3}, 0, 1, DType::f32, gen);
  const Tensor lo = from_vector({cfg.roi_min[0], cfg.roi_min[1], cfg.roi_min[2]}, {3});
  const Tensor span = from_vector({cfg.roi_max[0] - cfg.roi_min[0], cfg.roi_max[1] - cfg.roi_min[1], cfg.roi_max[2] - cfg.roi_min[2]}, {3});
  in.queries = to_device(u * span + lo, device);
  std::vector<double> l(size_t(batch * points));
  for (size_t i = 0; i < l.size(); ++i) l[i] = double(i % 2);
  in.labels = to_device(from_vector(l, {batch, points}), device);
  return in;
}

// Times `body` with events (GPU) or the wall clock (CPU), one call per iteration, after `warmup` calls.
template <typename F>
void time_loop(benchmark::State& state, Device device, int warmup, F body) {
  if (device == Device::cuda) {
    bench::time_cuda(state, warmup, body);
    state.counters["peak_mib"] = double(cuda::allocator_stats().peak_bytes) / double(1 << 20);
    return;
  }
  for (int w = 0; w < warmup; ++w) body();
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    body();
    state.SetIterationTime(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
}

void forward(benchmark::State& state, const std::string& config, Precision precision, int64_t cams, int64_t points) {
  if (!gpu_ready(state)) return;
  const PrecisionScope mode(precision);
  const model::ViGTConfig cfg = model::ViGTConfig::from_file(configs_dir() + "/" + config + ".json");
  model::ViGT m(cfg, 1);
  m.eval();
  m.to(Device::cuda);
  const Inputs in = random_inputs(cfg, 1, cams, points, Device::cuda);
  NoGradGuard no_grad;
  time_loop(state, Device::cuda, 2, [&] {
    Tensor bev = m.encode(in.cameras);                                        // [1, F, H, W]
    Tensor logits = m.decode(bev, in.queries);                                // [1, N]
    benchmark::DoNotOptimize(logits.raw_data());
  });
}

void train_step(benchmark::State& state, const std::string& config, Precision precision, Device device, int64_t batch, int64_t cams,
                int64_t points) {
  if (device == Device::cuda && !gpu_ready(state)) return;
  std::optional<PrecisionScope> mode;
  if (device == Device::cuda) mode.emplace(precision);
  try {  // e.g. out of device memory at a large batch: the case says so, the others still run
    const model::ViGTConfig cfg = model::ViGTConfig::from_file(configs_dir() + "/" + config + ".json");
    model::ViGT m(cfg, 1);
    m.to(device);
    nn::AdamW opt(nn::decay_groups(m, 0.05), {1e-4, 0.9, 0.999, 1e-8});
    const auto params = m.parameters(true);
    const Inputs in = random_inputs(cfg, batch, cams, points, device);
    time_loop(state, device, 2, [&] {
      opt.zero_grad();
      Tensor loss = binary_cross_entropy_with_logits(m.decode(m.encode(in.cameras), in.queries), in.labels);
      backward(loss);
      nn::clip_grad_norm(params, 1.0);  // reads the norm back: one host sync, as vigt-train's step
      opt.step(1e-4);
    });
  } catch (const std::exception& e) {
    state.SkipWithError(e.what());
  }
}

void register_all() {
  for (const Precision precision : {Precision::f32, Precision::tf32, Precision::bf16}) {
    const std::string mode = precision_name(precision);
    benchmark::RegisterBenchmark(("paper/" + mode + "/forward/6x192x341/300000").c_str(),
                                 [=](benchmark::State& s) { forward(s, "paper", precision, 6, 300000); })
        ->UseManualTime()->Unit(benchmark::kMillisecond)->Iterations(5);
    benchmark::RegisterBenchmark(("paper/" + mode + "/train_step/b1/6x192x341/150000").c_str(),
                                 [=](benchmark::State& s) { train_step(s, "paper", precision, Device::cuda, 1, 6, 150000); })
        ->UseManualTime()->Unit(benchmark::kMillisecond)->Iterations(3);
    benchmark::RegisterBenchmark(("tiny/" + mode + "/train_step/b1/6x56x99/8192").c_str(),
                                 [=](benchmark::State& s) { train_step(s, "tiny", precision, Device::cuda, 1, 6, 8192); })
        ->UseManualTime()->Unit(benchmark::kMillisecond)->Iterations(20);
  }
  // Issue 7's step target: batch 6 of the paper's 300K queries (150K + 150K) per sample, BF16.
  benchmark::RegisterBenchmark("paper/bf16/train_step/b6/6x192x341/300000",
                               [=](benchmark::State& s) { train_step(s, "paper", Precision::bf16, Device::cuda, 6, 6, 300000); })
      ->UseManualTime()->Unit(benchmark::kMillisecond)->Iterations(3);
  benchmark::RegisterBenchmark("cpu/tiny/f32/train_step/b1/6x56x99/8192",
                               [](benchmark::State& s) { train_step(s, "tiny", Precision::f32, Device::cpu, 1, 6, 8192); })
      ->UseManualTime()->Unit(benchmark::kMillisecond)->Iterations(5);
}

}  // namespace

int main(int argc, char** argv) {
  register_all();
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
