// What a resumed run must reproduce: the batch of a step is the same whether the loader prefetched
// it on its background thread (an uninterrupted run) or made it on the caller's thread (the first
// step after --resume).
#include <doctest/doctest.h>

#include <cstring>

#include "vigt/apps/dataset.h"

using namespace vigt;

namespace {
bool same_bytes(const Tensor& a, const Tensor& b) {
  if (a.shape() != b.shape() || a.dtype() != b.dtype()) return false;
  const Tensor ca = contiguous_copy(a), cb = contiguous_copy(b);
  return std::memcmp(ca.raw_data(), cb.raw_data(), size_t(ca.numel()) * ca.element_size()) == 0;
}
}  // namespace

TEST_CASE("resume/a step's batch is the same prefetched or made directly") {
  const std::string config = std::string(VIGT_CONFIGS_DIR) + "/micro.json";
  const apps::TrainConfig cfg = apps::TrainConfig::from_file(config);
  auto source = apps::open_source("synth:seed=1,scenes=8");
  for (int64_t step = 1; step < 7; ++step) {
    INFO("step " << step);
    apps::BatchLoader continuing(*source, 56, cfg, 7), resumed(*source, 56, cfg, 7);
    continuing.get(step - 1);
    const apps::Batch a = continuing.get(step);  // prefetched while step - 1 was handed out
    const apps::Batch b = resumed.get(step);     // made on this thread
    CHECK(same_bytes(a.queries, b.queries));
    CHECK(same_bytes(a.labels, b.labels));
    REQUIRE(a.cameras.size() == b.cameras.size());
    for (size_t s = 0; s < a.cameras.size(); ++s) {
      REQUIRE(a.cameras[s].images.size() == b.cameras[s].images.size());
      CHECK(a.cameras[s].front_index == b.cameras[s].front_index);
      for (size_t c = 0; c < a.cameras[s].images.size(); ++c) {
        INFO("sample " << s << " camera " << c);
        CHECK(same_bytes(a.cameras[s].images[c], b.cameras[s].images[c]));
      }
    }
  }
}

#include "autograd/ops/ops.h"
#include "vigt/apps/training.h"

// Found by the crash test (issue 10) on ab54ec5: two backward passes of the same batch with the
// same weights gave backbone.norm.bias gradients that differed in the last bits (only for rigs with
// cameras of two sizes, av2_7 here: the final norm runs once per size group and tap), so a run
// resumed at such a step drifted from the uninterrupted one. It no longer reproduces since the bias
// and LayerScale gradients are summed by cpu::column_sums in a fixed row order (de65d1e); the
// cause on the old path was not pinned down, so this guards it, at 1 and 2 threads alike.
TEST_CASE("resume/a second backward of the same batch gives the same gradients") {
  const std::string config = std::string(VIGT_CONFIGS_DIR) + "/micro.json";
  const apps::TrainConfig cfg = apps::TrainConfig::from_file(config);
  auto source = apps::open_source("synth:seed=1,scenes=8");
  model::ViGT m(model::ViGTConfig::from_file(config), 7);
  const apps::Batch batch = apps::BatchLoader(*source, 56, cfg, 7).make(3);  // an av2_7 step
  auto grads = [&] {
    for (const Tensor& p : m.parameters(true)) p.set_grad(Tensor());
    backward(apps::forward_loss(m, batch));
    std::map<std::string, Tensor> g;
    for (const auto& [n, p] : m.named_parameters(true))
      if (p.grad().defined()) g[n] = contiguous_copy(p.grad());
    return g;
  };
  const auto first = grads(), second = grads();
  REQUIRE(first.size() == second.size());
  for (const auto& [name, g] : first) {
    INFO("parameter " << name);
    CHECK(same_bytes(g, second.at(name)));
  }
}
