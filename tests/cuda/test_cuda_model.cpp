// The whole ViGT on the GPU (vigt-train --device cuda, vigt-infer --device cuda): the same model,
// seed and batch give the same loss, the same gradient of every parameter and the same AdamW
// trajectory on Device::cuda as on the CPU. The op harness checks each op alone; this checks that
// the model's own glue (padding masks, ROI constants, position embeddings, camera slots) puts
// everything on the right device and that nothing silently falls back to the host.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <map>
#include <string>

#include "autograd/engine.h"
#include "autograd/ops/ops.h"
#include "kernels/cuda/runtime.h"
#include "nn/optim.h"
#include "cuda/have_gpu.h"
#include "cuda/rel_l2.h"
#include "vigt/apps/dataset.h"
#include "vigt/apps/training.h"

using namespace vigt;

namespace {

std::string configs_dir() {
  const char* env = std::getenv("VIGT_CONFIGS_DIR");  // the device machine runs from another checkout
  return env ? env : VIGT_CONFIGS_DIR;
}

// One synthetic training batch of `samples` scenes, prepared on the host as vigt-train does.
apps::Batch synthetic_batch(const model::ViGTConfig& cfg, int64_t samples) {
  auto source = apps::open_source("synth:seed=3,scenes=8");
  apps::TrainConfig tcfg;
  tcfg.queries.positives = 512;
  tcfg.queries.negatives = 512;
  std::vector<apps::TrainSample> s;
  for (int64_t i = 0; i < samples; ++i) s.push_back(apps::make_sample(source->frame(i), source->info(i), cfg.image_short_side, tcfg, 7, uint64_t(i)));
  return apps::collate(std::move(s));
}

using test::rel_l2;

// Tolerances. Both runs are float32 and differ only in summation order (GEMM k-blocking, the
// fused attention's online softmax, reduction trees), which leaves each op's result within a few
// ulp times sqrt(accumulation length) of the exact one: ~6e-8 * sqrt(1024) = 2e-6 relative for the
// longest sums here (the decoder's weight gradients over 1024 queries, the ViT's K = 4E). The loss
// is a mean of 1024 BCE terms after ~40 such ops: 1e-5 relative is 5x that chain's worst case.
// A gradient goes through the chain twice and through grid_sample's bilinear weights, whose
// derivative jumps at texel boundaries; a parameter whose gradient is a small difference of large
// terms (layer-scale gammas at 0.1 init) loses digits to cancellation, so 2e-3 relative L2 per
// tensor (the official-parity tests' bound for float32 gradients, tests/parity) is the limit.
constexpr double kLossTol = 1e-5, kGradTol = 2e-3;

}  // namespace

TEST_CASE("cuda/model: the loss and every gradient on the GPU match the CPU (micro and tiny, camera slots on)") {
  if (!test::have_gpu()) return;
  for (const std::string name : {"micro", "tiny"}) {
    CAPTURE(name);
    model::ViGTConfig cfg = model::ViGTConfig::from_file(configs_dir() + "/" + name + ".json");
    cfg.camera_slot_embedding = true;  // the slot rows are an index_select with a host-built index
    const apps::Batch batch = synthetic_batch(cfg, 2);  // two samples: the key-padding mask is used when their token counts differ
    model::ViGT cpu(cfg, 11), gpu(cfg, 11);
    gpu.to(Device::cuda);
    REQUIRE(apps::model_device(gpu) == Device::cuda);
    Tensor loss_cpu = apps::forward_loss(cpu, batch);
    Tensor loss_gpu = apps::forward_loss(gpu, batch);
    CHECK(loss_gpu.device() == Device::cuda);
    backward(loss_cpu);
    backward(loss_gpu);
    const double lc = loss_cpu.item(), lg = loss_gpu.item();
    MESSAGE(name << ": loss cpu " << lc << ", gpu " << lg);
    CHECK(std::abs(lg - lc) <= kLossTol * std::abs(lc));
    const auto pc = cpu.named_parameters(true), pg = gpu.named_parameters(true);
    REQUIRE(pc.size() == pg.size());
    double worst = 0;
    std::string worst_name;
    for (size_t i = 0; i < pc.size(); ++i) {
      CAPTURE(pc[i].first);
      REQUIRE(pg[i].second.device() == Device::cuda);
      REQUIRE(pc[i].second.grad().defined() == pg[i].second.grad().defined());
      if (!pc[i].second.grad().defined()) continue;
      CHECK(pg[i].second.grad().device() == Device::cuda);
      const double e = rel_l2(pg[i].second.grad(), pc[i].second.grad());
      CHECK(e <= kGradTol);
      if (e > worst) worst = e, worst_name = pc[i].first;
    }
    MESSAGE(name << ": worst gradient rel. L2 " << worst << " (" << worst_name << ")");
  }
}

TEST_CASE("cuda/model: five AdamW steps on the GPU follow the CPU's loss curve") {
  if (!test::have_gpu()) return;
  const model::ViGTConfig cfg = model::ViGTConfig::from_file(configs_dir() + "/micro.json");
  const apps::Batch batch = synthetic_batch(cfg, 1);
  model::ViGT cpu(cfg, 5), gpu(cfg, 5);
  gpu.to(Device::cuda);
  nn::AdamW opt_cpu(nn::decay_groups(cpu, 0.05), {1e-3, 0.9, 0.999, 1e-8});
  nn::AdamW opt_gpu(nn::decay_groups(gpu, 0.05), {1e-3, 0.9, 0.999, 1e-8});
  const auto params_cpu = cpu.parameters(true), params_gpu = gpu.parameters(true);
  double first = 0, last = 0;
  for (int step = 0; step < 5; ++step) {
    CAPTURE(step);
    opt_cpu.zero_grad();
    opt_gpu.zero_grad();
    Tensor lc = apps::forward_loss(cpu, batch), lg = apps::forward_loss(gpu, batch);
    backward(lc);
    backward(lg);
    const double gc = nn::clip_grad_norm(params_cpu, 1.0), gg = nn::clip_grad_norm(params_gpu, 1.0);
    // Adam normalizes each update to ~lr whatever the gradient's size, so a few steps amplify
    // the gradients' float32 differences only mildly; after 5 steps of lr 1e-3 the losses still
    // agree to well under the 1e-3 relative that one changed label in 1024 would move them.
    CHECK(std::abs(lg.item() - lc.item()) <= 1e-4 * std::abs(lc.item()));
    CHECK(std::abs(gg - gc) <= kGradTol * gc);
    opt_cpu.step(1e-3);
    opt_gpu.step(1e-3);
    if (step == 0) first = lg.item();
    last = lg.item();
  }
  CHECK(last < first);  // the same batch five times: the loss must fall
  const cuda::DeviceAllocatorStats st = cuda::allocator_stats();
  MESSAGE("device memory: current " << st.current_bytes / (1 << 20) << " MiB, peak " << st.peak_bytes / (1 << 20) << " MiB");
}

// BF16 autocast at the model level: the step is exact f32 apart from BF16 operands in the products
// (tests/cuda/test_cuda_autocast.cpp checks each op against that definition). Tolerances: one BF16
// rounding is 2^-9 relative at most, ~1.1e-3 rms (uniform error / sqrt(3)), and a product of two
// rounded operands ~1.6e-3; the tiny model's forward chains ~30 such products, the backward ~60,
// whose errors add like a random walk: ~1.6e-3 * sqrt(30) ~ 9e-3 on the logits and ~1.2e-2 on a
// typical gradient. The loss is a mean of BCE terms near log 2 at init, moved by the logits' error
// times (sigmoid - label) < 1: 1e-2 relative. Per gradient tensor, 0.1 relative L2 covers the
// cancellation that already costs the f32 comparison digits (layer-scale gammas, kGradTol above);
// the median over the tensors must stay near the typical 1.2e-2 (3e-2).
TEST_CASE("cuda/model: a tiny step under BF16 autocast stays within BF16 rounding of exact f32, and repeats bitwise") {
  if (!test::have_gpu()) return;
  const model::ViGTConfig cfg = model::ViGTConfig::from_file(configs_dir() + "/tiny.json");
  const apps::Batch batch = to_device(synthetic_batch(cfg, 2), Device::cuda);
  model::ViGT exact(cfg, 13), mixed(cfg, 13), again(cfg, 13);
  for (model::ViGT* m : {&exact, &mixed, &again}) m->to(Device::cuda);
  Tensor le = apps::forward_loss(exact, batch);
  Tensor lm, la;
  {
    AutocastBf16 autocast;
    lm = apps::forward_loss(mixed, batch);
    la = apps::forward_loss(again, batch);
  }
  backward(le);
  backward(lm);  // outside the guard: the saved BF16 copies decide
  backward(la);
  const double e = le.item(), m = lm.item();
  MESSAGE("tiny: loss exact f32 " << e << ", BF16 autocast " << m);
  CHECK(std::abs(m - e) <= 1e-2 * std::abs(e));
  CHECK(m != e);  // the products did run on rounded operands
  CHECK(la.item() == m);
  const auto pe = exact.named_parameters(true), pm = mixed.named_parameters(true), pa = again.named_parameters(true);
  std::vector<double> errs;
  std::string worst_name;
  double worst = 0;
  for (size_t i = 0; i < pe.size(); ++i) {
    CAPTURE(pe[i].first);
    REQUIRE(pe[i].second.grad().defined() == pm[i].second.grad().defined());
    if (!pe[i].second.grad().defined()) continue;
    REQUIRE(pm[i].second.grad().dtype() == DType::f32);
    const double err = rel_l2(pm[i].second.grad(), pe[i].second.grad());
    CHECK(err <= 0.1);
    CHECK(to_vector(pa[i].second.grad()) == to_vector(pm[i].second.grad()));
    errs.push_back(err);
    if (err > worst) worst = err, worst_name = pe[i].first;
  }
  REQUIRE(!errs.empty());
  std::nth_element(errs.begin(), errs.begin() + errs.size() / 2, errs.end());
  MESSAGE("tiny: gradient rel. L2 BF16 vs f32: median " << errs[errs.size() / 2] << ", worst " << worst << " (" << worst_name << ")");
  CHECK(errs[errs.size() / 2] <= 3e-2);
}

TEST_CASE("cuda/model: a model on the GPU refuses a host query tensor with a clear error") {
  if (!test::have_gpu()) return;
  const model::ViGTConfig cfg = model::ViGTConfig::from_file(configs_dir() + "/micro.json");
  model::ViGT gpu(cfg, 1);
  gpu.to(Device::cuda);
  const apps::Batch batch = to_device(synthetic_batch(cfg, 1), Device::cuda);
  const Tensor bev = gpu.encode(batch.cameras);
  CHECK(bev.device() == Device::cuda);
  const Tensor host_queries = zeros({1, 4, 3});
  CHECK_THROWS_WITH_AS(gpu.decode(bev, host_queries), doctest::Contains("different devices"), std::invalid_argument);
}
