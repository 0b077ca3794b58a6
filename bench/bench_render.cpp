// Rendering and evaluation speed (issue 6): one frame of the tiny model, 2048 LiDAR rays plus the
// camera-visible voxels (mask_camera), on the folded fast path and on the plain ViGT::decode path.
// Target: <= 2 s on 2 cores for rays + voxels (encode reported separately).
//
//   bench_render --benchmark_min_time=1 ; OMP_NUM_THREADS=2
#include <benchmark/benchmark.h>
#include <omp.h>

#include <memory>

#include "autograd/grad_mode.h"
#include "nn/init.h"
#include "vigt/apps/evaluation.h"
#include "vigt/eval/model_field.h"

using namespace vigt;

namespace {

struct Setup {
  std::unique_ptr<model::ViGT> model;
  data::Frame frame;
  data::Occ3DLabels gt;
  apps::SampleInfo info;
  Tensor bev;
};

Setup& setup() {
  static Setup s = [] {
    Setup s;
    s.model = std::make_unique<model::ViGT>(model::ViGTConfig::from_file(VIGT_CONFIGS_DIR "/tiny.json"), 1);
    // Trained-scale decoder weights (the init's zero fc2 makes every logit nearly equal).
    Generator gen(99);
    for (auto& [name, p] : s.model->decoder->named_parameters())
      nn::init::normal_(p, 0.0, name.find("dq_predictor.1") != std::string::npos ? 0.05 : 0.3, gen);
    s.model->eval();
    apps::EvalSource src("synth:seed=3,scenes=8");
    std::optional<data::Occ3DLabels> gt;
    s.frame = src.frame(4, &gt);
    s.gt = *gt;
    s.info = src.info(4);
    NoGradGuard ng;
    s.bev = s.model->encode({apps::frame_cameras(s.frame, s.model->config.image_short_side)});
    return s;
  }();
  return s;
}

// worst: the occupancy bias pushed to -1e4, so every sample is free: every ray marches to the ROI
// exit (no early stop, ~1000 samples) and every visible voxel takes all 8 points (no early exit).
void run_eval(benchmark::State& state, bool folded, bool voxels, bool worst = false) {
  omp_set_num_threads(int(state.range(0)));
  Setup& s = setup();
  Tensor bias = s.model->decoder->occupancy->bias;
  const float saved = bias.data<float>()[0];
  if (worst) bias.data<float>()[0] = -1e4f;
  NoGradGuard ng;
  apps::EvalOptions opt;
  opt.voxels_enabled = voxels;
  int64_t queries = 0;
  for (auto _ : state) {
    eval::LogitField field = folded ? eval::folded_field(std::make_shared<eval::FoldedDecoder>(*s.model->decoder, s.bev))
                                    : eval::model_field(*s.model, s.bev);
    const apps::FrameMetrics m = apps::evaluate_frame(field, s.frame, s.info, &s.gt, opt);
    queries = m.queries;
    benchmark::DoNotOptimize(m.absrel);
  }
  int64_t visible = 0;
  for (uint8_t v : s.gt.mask_camera) visible += v;
  bias.data<float>()[0] = saved;
  state.counters["queries"] = double(queries);
  state.counters["visible_voxels"] = double(visible);
  state.counters["queries_per_s"] = benchmark::Counter(double(queries), benchmark::Counter::kIsIterationInvariantRate);
}

void BM_encode(benchmark::State& state) {
  omp_set_num_threads(int(state.range(0)));
  Setup& s = setup();
  NoGradGuard ng;
  const auto cams = apps::frame_cameras(s.frame, s.model->config.image_short_side);
  for (auto _ : state) benchmark::DoNotOptimize(s.model->encode({cams}));
}

}  // namespace

BENCHMARK_CAPTURE(run_eval, folded_rays_and_voxels, true, true)->Name("render/folded/rays2048+visible_voxels/tiny/threads")->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(run_eval, plain_rays_and_voxels, false, true)->Name("render/plain/rays2048+visible_voxels/tiny/threads")->Arg(2)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(run_eval, folded_rays, true, false)->Name("render/folded/rays2048/tiny/threads")->Arg(2)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(run_eval, folded_worst, true, true, true)->Name("render/folded/rays2048+visible_voxels/tiny/no_early_stop/threads")->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_encode)->Name("render/encode/tiny/threads")->Arg(2)->Unit(benchmark::kMillisecond);
BENCHMARK_MAIN();
