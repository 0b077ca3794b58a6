// One training step of a pre-LN ViT block, as the image encoder runs it (vigt/image_encoder.cpp):
//   h = x + ls1 * proj(attention_qkv(qkv(norm1(x))))   (packed q/k/v read in place, heads written side by side)
//   y = h + ls2 * fc2(gelu(fc1(norm2(h))))            (exact GELU, LayerScale, MLP 4x)
// at 6 sequences x 216 tokens, dim 384, 6 heads (d 64), forward + backward (x requires grad, as inside
// a stack of blocks) + an AdamW step over the block's parameters.
//
// Name: vigt/vit_block/train_step/threads:<t>. Counters: GFLOPS (the matmul and attention FLOPs of the
// step: 3x the linears' forward 2 N E (3E + E + 4E + 4E), 3.5x attention's 4 B H L^2 D as FlashAttention
// counts), wall_ms from the wall time of the timed loop. VIGT_PROFILE=1 prints the per-op split at exit.
// See bench/NOTES.md for the command and the figures.
#include <benchmark/benchmark.h>
#include <omp.h>

#include <cmath>
#include <string>

#include "autograd/ops/ops.h"
#include "nn/layers.h"
#include "nn/optim.h"
#include "tensor/random.h"

namespace {

using namespace vigt;

constexpr int64_t kBatch = 6, kTokens = 216, kDim = 384, kHeads = 6, kHidden = 4 * kDim;

class VitBlock : public nn::Module {
 public:
  explicit VitBlock(Generator& gen) {
    norm1 = register_module("norm1", std::make_shared<nn::LayerNorm>(kDim, 1e-6));
    qkv = register_module("qkv", std::make_shared<nn::Linear>(kDim, 3 * kDim, true, gen));
    proj = register_module("proj", std::make_shared<nn::Linear>(kDim, kDim, true, gen));
    ls1 = register_module("ls1", std::make_shared<nn::LayerScale>(kDim, 1e-5));
    norm2 = register_module("norm2", std::make_shared<nn::LayerNorm>(kDim, 1e-6));
    mlp = register_module("mlp", std::make_shared<nn::Mlp>(kDim, kHidden, gen));
    ls2 = register_module("ls2", std::make_shared<nn::LayerScale>(kDim, 1e-5));
  }
  Tensor forward(const Tensor& x) const {  // x [B, N, E]
    const int64_t D = kDim / kHeads;
    // [B, N, 3E] -> [B, N, E] without the [3, B, H, N, D] select/permute copies (bitwise the same values).
    Tensor o = attention_qkv(qkv->forward(norm1->forward(x)), kHeads, Tensor(), 1.0 / std::sqrt(double(D)));
    Tensor h = x + ls1->forward(proj->forward(o));
    return h + ls2->forward(mlp->forward(norm2->forward(h)));
  }
  std::shared_ptr<nn::LayerNorm> norm1, norm2;
  std::shared_ptr<nn::Linear> qkv, proj;
  std::shared_ptr<nn::LayerScale> ls1, ls2;
  std::shared_ptr<nn::Mlp> mlp;
};

void bench_train_step(benchmark::State& state, int threads) {
  omp_set_num_threads(threads);
  Generator gen(3);
  VitBlock block(gen);
  nn::AdamW opt(nn::decay_groups(block, 0.05), nn::AdamWConfig{});
  Tensor x = uniform({kBatch, kTokens, kDim}, -1, 1).set_requires_grad();
  Tensor gy = uniform({kBatch, kTokens, kDim}, -1, 1);  // a fixed upstream gradient
  auto step = [&] {
    opt.zero_grad();
    x.set_grad(Tensor());
    Tensor y = block.forward(x);
    backward(y, gy);
    opt.step(1e-4);
  };
  step();  // warm-up: the caching pool and kernel scratch reach their size
  const double t0 = omp_get_wtime();
  for (auto _ : state) step();
  const double wall = omp_get_wtime() - t0;
  const double n = double(kBatch * kTokens);
  const double linear_fwd = 2.0 * n * kDim * (3 * kDim + kDim + kHidden + kHidden);
  const double attn_fwd = 4.0 * double(kBatch * kHeads) * double(kTokens) * double(kTokens) * double(kDim / kHeads);
  const double flops = 3.0 * linear_fwd + 3.5 * attn_fwd;
  if (state.iterations() > 0 && wall > 0) {
    state.counters["GFLOPS"] = double(state.iterations()) * flops * 1e-9 / wall;
    state.counters["wall_ms"] = wall * 1e3 / double(state.iterations());
  }
}

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  for (int t : {1, 2})
    benchmark::RegisterBenchmark(("vigt/vit_block/train_step/threads:" + std::to_string(t)).c_str(),
                                 [t](benchmark::State& s) { bench_train_step(s, t); })
        ->Unit(benchmark::kMillisecond);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
