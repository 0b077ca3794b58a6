// AdamW against the official fixture's two steps, the schedule's closed form, gradient clipping.
#include <doctest/doctest.h>

#include <cmath>
#include <set>

#include "autograd/ops/ops.h"
#include "kernels/cpu/adamw.h"
#include "kernels/cpu/cpu_features.h"
#include "nn/optim.h"
#include "tests/shared_path.h"
#include "tensor/random.h"
#include "tensor/safetensors.h"

using namespace vigt;

namespace {

// A module whose parameters are the fixture's tensors, under their official names.
struct FixtureParams : nn::Module {
  explicit FixtureParams(const SafetensorsFile& weights, const std::vector<std::string>& frozen) {
    for (const std::string& name : weights.names()) {
      bool is_frozen = false;
      for (const auto& f : frozen) is_frozen = is_frozen || f == name;
      register_parameter(name, contiguous_copy(clone_of(weights.get(name))), !is_frozen);
    }
  }
  static Tensor clone_of(const Tensor& t) { Tensor c = empty(t.shape(), t.dtype()); copy_into(c, t); return c; }
};

// Tolerance (fixture README, "AdamW split by gradient size"): the optimizer alone reproduces torch
// to float32 rounding - a float32 re-implementation matched within 4 units of the float32 spacing of
// max(|p0|, lr). We allow 8 such units for the step's few roundings; where |grad| < 1e-6 the update
// is ill-conditioned (|grad| ~ eps) and may flip by up to 2 lr.
void check_step(const Tensor& p, const Tensor& expected, const Tensor& p0, const Tensor& grad, double lr, const std::string& name) {
  const auto got = to_vector(p), want = to_vector(expected), start = to_vector(p0), g = to_vector(grad);
  size_t bad = 0;
  double worst = 0;
  for (size_t i = 0; i < got.size(); ++i) {
    const double scale = std::max(std::abs(start[i]), lr);
    const double ulp = std::nextafter(float(scale), INFINITY) - float(scale);
    const double tol = std::abs(g[i]) < 1e-6 ? 2 * lr : 8 * ulp;
    const double err = std::abs(got[i] - want[i]);
    if (err > tol) { ++bad; worst = std::max(worst, err); }
  }
  CHECK_MESSAGE(bad == 0, name << ": " << bad << " elements off, worst " << worst);
}

}  // namespace

TEST_CASE("optim/AdamW matches torch.optim.AdamW on the official fixture, two steps") {
  const auto dir = test::shared_path("fixtures/official-micro");
  SafetensorsFile weights = SafetensorsFile::open((dir / "weights.safetensors").string());
  SafetensorsFile io = SafetensorsFile::open((dir / "io.safetensors").string());
  SafetensorsFile adamw = SafetensorsFile::open((dir / "adamw.safetensors").string());
  const std::vector<std::string> frozen = {"model.encoder.cam_encoder.backbone.cls_token", "model.encoder.cam_encoder.backbone.mask_token"};
  FixtureParams model(weights, frozen);
  // torch.optim.AdamW(lr=1e-3, betas=(0.9,0.999), eps=1e-8, weight_decay=0.05), one group.
  const double lr = 1e-3;
  nn::AdamW opt(nn::single_group(model, 0.05), {lr, 0.9, 0.999, 1e-8});
  std::map<std::string, Tensor> p0;
  for (auto& [name, p] : model.named_parameters()) p0[name] = FixtureParams::clone_of(p);

  for (auto& [name, p] : model.named_parameters(true)) p.set_grad(FixtureParams::clone_of(io.get("grad/" + name)));
  opt.step();
  int compared = 0;
  for (auto& [name, p] : model.named_parameters()) {
    if (!adamw.contains("adamw1/" + name)) continue;
    const bool is_frozen = !p.requires_grad();
    if (is_frozen) CHECK(to_vector(p) == to_vector(p0[name]));  // frozen: never changed
    else check_step(p, adamw.get("adamw1/" + name), p0[name], io.get("grad/" + name), lr, "adamw1/" + name);
    ++compared;
  }
  CHECK(compared == 222);  // the README: adamw.safetensors holds 222 of the 279 tensors

  // Step 2: the stored second gradients (at the adamw1 parameters), same optimizer state. Only the
  // parameters whose step-1 result is stored can be continued exactly; the rest keep their own.
  std::map<std::string, Tensor> p1;
  for (auto& [name, p] : model.named_parameters()) p1[name] = FixtureParams::clone_of(p);
  for (auto& [name, p] : model.named_parameters(true)) {
    if (adamw.contains("grad2/" + name)) p.set_grad(FixtureParams::clone_of(adamw.get("grad2/" + name)));
    else p.set_grad(Tensor());
  }
  opt.step();
  for (auto& [name, p] : model.named_parameters(true)) {
    if (!adamw.contains("adamw2/" + name) || !adamw.contains("grad2/" + name)) continue;
    // The tolerance for step 2 uses the smaller of the two gradients (README).
    Tensor g1 = io.get("grad/" + name), g2 = adamw.get("grad2/" + name);
    Tensor gmin = minimum(abs(cast(g1, DType::f64)), abs(cast(g2, DType::f64)));
    check_step(p, adamw.get("adamw2/" + name), p1[name], gmin, lr, "adamw2/" + name);
  }
  CHECK(opt.steps_taken() == 2);
}

TEST_CASE("optim/decay groups leave norms, biases, tokens and embeddings undecayed") {
  SafetensorsFile weights = SafetensorsFile::open(test::shared_path("fixtures/official-micro/weights.safetensors").string());
  FixtureParams model(weights, {"model.encoder.cam_encoder.backbone.mask_token"});
  auto groups = nn::decay_groups(model, 0.05);
  REQUIRE(groups.size() == 2);
  std::set<std::string> no_decay;
  for (auto& [n, t] : groups[1].params) no_decay.insert(n);
  CHECK(no_decay.count("model.encoder.cam_encoder.backbone.pos_embed"));
  CHECK(no_decay.count("model.encoder.cam_encoder.cls_token"));
  CHECK(no_decay.count("model.encoder.latent_encoder.projectors.0.bev_queries"));
  CHECK(no_decay.count("model.encoder.latent_decoder.dpt.norm.weight"));
  CHECK_FALSE(no_decay.count("model.encoder.cam_encoder.backbone.mask_token"));  // frozen: in neither
  for (auto& [n, t] : groups[0].params) {
    CHECK(t.dim() >= 2);
    CHECK(n.find("pos_embed") == std::string::npos);
  }
  CHECK(groups[0].params.size() + groups[1].params.size() == model.named_parameters(true).size());
}

TEST_CASE("optim/warmup + cosine schedule equals its closed form") {
  nn::WarmupCosine s{1e-3, 1e-5, 10, 110};
  CHECK(s.lr(0) == doctest::Approx(1e-4));
  CHECK(s.lr(9) == doctest::Approx(1e-3));
  for (int64_t t = 10; t <= 110; t += 7) {
    const double closed = 1e-5 + 0.5 * (1e-3 - 1e-5) * (1 + std::cos(M_PI * double(t - 10) / 100.0));
    CHECK(s.lr(t) == doctest::Approx(closed).epsilon(1e-12));
  }
  CHECK(s.lr(60) == doctest::Approx((1e-3 + 1e-5) / 2));
  CHECK(s.lr(500) == 1e-5);
}

TEST_CASE("optim/clip_grad_norm scales to the max norm and reports the norm before") {
  Tensor a = zeros({2}), b = zeros({1});
  a.set_grad(from_vector({3, 0}, {2}));
  b.set_grad(from_vector({4}, {1}));
  const double n = nn::clip_grad_norm({a, b}, 1.0);
  CHECK(n == doctest::Approx(5.0));
  CHECK(nn::grad_norm({a, b}) == doctest::Approx(1.0).epsilon(1e-5));  // 1 / (1 + 2e-7): the 1e-6 guard
  CHECK(to_vector(a.grad())[0] == doctest::Approx(0.6).epsilon(1e-5));
  const double again = nn::clip_grad_norm({a, b}, 10.0);  // below the max: untouched
  CHECK(again == doctest::Approx(1.0).epsilon(1e-5));
  CHECK(to_vector(b.grad())[0] == doctest::Approx(0.8).epsilon(1e-5));
  b.set_grad(from_vector({NAN}, {1}));
  CHECK(std::isnan(nn::clip_grad_norm({a, b}, 1.0)));
}

TEST_CASE("optim/the AVX-512 AdamW update gives the portable loop's bits") {
  if (cpu::detected_isa() < cpu::Isa::avx512) {
    MESSAGE("skipped: this CPU has no AVX-512");
    return;
  }
  // Sizes around the 16-lane tail and the 16384-element thread chunks; gradients spanning 1e-12..1e2 and
  // second moments down to zero (sqrt(0), eps-dominated denominators) and up to 1e4.
  for (const int64_t n : {int64_t(1), int64_t(15), int64_t(17), int64_t(16384), int64_t(70001), int64_t(200003)}) {
    std::vector<Tensor> runs[2];
    for (int isa = 0; isa < 2; ++isa) {
      Generator g2{uint64_t(n)};
      Tensor p = empty({n}), g = empty({n}), m = empty({n}), v = empty({n});
      float *pp = p.data<float>(), *gp = g.data<float>(), *mp = m.data<float>(), *vp = v.data<float>();
      for (int64_t i = 0; i < n; ++i) {
        pp[i] = float(g2.next_double() * 2 - 1);
        gp[i] = float((g2.next_double() * 2 - 1) * std::pow(10.0, g2.next_double() * 14 - 12));
        mp[i] = float((g2.next_double() * 2 - 1) * 0.1);
        vp[i] = i % 7 == 0 ? 0.0f : float(std::pow(10.0, g2.next_double() * 20 - 16));
      }
      cpu::IsaGuard guard(isa == 0 ? cpu::Isa::scalar : cpu::Isa::avx512);
      for (int64_t t = 1; t <= 3; ++t) cpu::adamw_update({1e-3, 0.9, 0.999, 1e-8, t == 2 ? 0.0 : 0.05, t}, p, g, m, v);
      runs[isa] = {p, m, v};
    }
    for (int k = 0; k < 3; ++k) CHECK_MESSAGE(to_vector(runs[0][k]) == to_vector(runs[1][k]), "n " << n << ", tensor " << k);
  }
}
