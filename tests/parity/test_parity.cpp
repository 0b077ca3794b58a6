// Parity with the official PyTorch implementation: the model is built from the fixture's own
// config.json, loaded with the official weights by their official names, run on the fixture's
// inputs, and every stored tensor is compared - forward activations, logits, loss, and the
// gradient of the loss w.r.t. every parameter and the input images.
//
// Tolerances come from the fixture's noise floor (noise_floor.json: how far the official float32
// run is from its own float64 run). Our float32 run differs from theirs by rounding order alone,
// so each tensor must be within kNoiseMultiple times that floor, measured the same way (error over
// the largest reference magnitude), with an absolute floor of a few float32 epsilons for tensors
// whose floor is 0 (the float32 islands). The README suggests 4-10x; we take 10.
#include <doctest/doctest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "autograd/ops/ops.h"
#include "tensor/safetensors.h"
#include "tests/shared_path.h"
#include "vigt/vigt_model.h"

using namespace vigt;
using namespace vigt::model;

namespace {

constexpr double kNoiseMultiple = 10.0;
constexpr double kFloorEps = 4 * 1.1920929e-07;

struct Fixture {
  std::filesystem::path dir = test::shared_path("fixtures/official-micro");
  nlohmann::json config_json, noise;
  ViGTConfig config;
  SafetensorsFile weights = SafetensorsFile::open((dir / "weights.safetensors").string());
  SafetensorsFile io = SafetensorsFile::open((dir / "io.safetensors").string());

  Fixture() {
    std::ifstream(dir / "config.json") >> config_json;
    std::ifstream(dir / "noise_floor.json") >> noise;
    config = ViGTConfig::from_file((dir / "config.json").string());
  }

  // The noise floor's "max err / max abs ref" for a tensor (or its group).
  double floor_of(const std::string& name) const {
    const auto& pt = noise["per_tensor"];
    if (pt.contains(name)) return pt[name][0].get<double>();
    throw std::runtime_error("noise_floor.json has no entry for " + name);
  }
  double rel_l2_floor_of(const std::string& name) const { return noise["per_tensor"][name][1].get<double>(); }

  std::unique_ptr<ViGT> model() const {
    auto m = std::make_unique<ViGT>(config, 0);
    std::map<std::string, Tensor> state;
    for (const std::string& n : weights.names()) state[n] = weights.get(n);
    m->load_state_dict(state, weights.path());
    for (const auto& f : config_json["frozen_parameters"]) m->freeze(f.get<std::string>());
    return m;
  }
};

// max |a - b| / max |b|, the noise floor's own measure.
double err_over_max(const Tensor& a, const Tensor& b) {
  const auto x = to_vector(a), y = to_vector(b);
  double err = 0, mx = 0;
  for (size_t i = 0; i < x.size(); ++i) {
    err = std::max(err, std::abs(x[i] - y[i]));
    mx = std::max(mx, std::abs(y[i]));
  }
  return mx > 0 ? err / mx : err;
}

double rel_l2(const Tensor& a, const Tensor& b) {
  const auto x = to_vector(a), y = to_vector(b);
  double num = 0, den = 0;
  for (size_t i = 0; i < x.size(); ++i) { num += (x[i] - y[i]) * (x[i] - y[i]); den += y[i] * y[i]; }
  return den > 0 ? std::sqrt(num / den) : std::sqrt(num);
}

void check_against(const Fixture& f, const Tensor& ours, const std::string& name, const Shape& expect_shape = {}) {
  Tensor ref = f.io.get(name);
  Tensor mine = ours;
  if (!expect_shape.empty()) mine = reshape(contiguous(ours), expect_shape);
  REQUIRE_MESSAGE(mine.shape() == ref.shape(), name << ": shape " << shape_str(mine.shape()) << " vs " << shape_str(ref.shape()));
  const double e = err_over_max(mine, ref);
  const double tol = std::max(kNoiseMultiple * f.floor_of(name), kFloorEps);
  MESSAGE(name << ": error/max " << e << " (noise floor " << f.floor_of(name) << ", tolerance " << tol << ")");
  CHECK_MESSAGE(e <= tol, name << ": error/max " << e << " > " << tol << " (noise floor " << f.floor_of(name) << ")");
}

struct Run {
  std::unique_ptr<ViGT> model;
  Tensor images, queries, labels, bev, logits, loss;
  EncodeTrace trace;
  DecoderTrace dtrace;
};

Run run_forward(const Fixture& f, bool with_image_grad) {
  Run r;
  r.model = f.model();
  r.images = contiguous_copy(f.io.get("images_norm"));                      // [6, 3, 56, 99]
  r.images = clone(r.images);
  if (with_image_grad) r.images.set_requires_grad();
  r.queries = unsqueeze(clone(f.io.get("queries")), 0);                       // [1, 4096, 3]
  r.labels = cast(f.io.get("labels"), DType::f32);                            // [4096]
  const int64_t front = f.config_json["front_camera_idx"].get<int64_t>();
  r.bev = r.model->encode({CameraSet::from_stacked(r.images, front)}, &r.trace);            // [1, 16, 32, 32]
  r.logits = r.model->decode(r.bev, r.queries, &r.dtrace);                    // [1, 4096]
  r.loss = binary_cross_entropy_with_logits(select(r.logits, 0, 0), r.labels);
  return r;
}

}  // namespace

TEST_CASE("parity/forward: every activation within the noise floor") {
  Fixture f;
  Run r = run_forward(f, false);
  const ViGT& m = *r.model;
  check_against(f, interpolate_bilinear_antialias(narrow(r.images, 0, 0, 1), {56, 98}), "vit/input_resized_cam0", {3, 56, 98});
  check_against(f, m.cam_encoder->backbone->interpolate_pos_encoding(4, 7), "vit/pos_embed_interp");
  check_against(f, r.trace.tokens_in[0], "vit/tokens_in");
  for (int l = 0; l < 4; ++l) check_against(f, r.trace.kv[l], "vit/layer" + std::to_string(l), {6, 29, 64});
  for (int p = 0; p < 4; ++p) check_against(f, r.trace.bev_tokens[p], "proj/bev" + std::to_string(p), {16, 64});
  check_against(f, m.dpt->resize_level_tokens(r.trace.bev_tokens[0]), "dpt/in0", {64, 64});
  check_against(f, r.bev, "dpt/out", {16, 32, 32});
  check_against(f, r.dtrace.dq, "decoder/dq", {4096, 2});
  check_against(f, r.logits, "decoder/logits", {4096});
  check_against(f, m.occupancy(r.bev, r.queries), "occupancy/probs", {4096});
  check_against(f, r.loss, "loss");
  CHECK_FALSE(r.trace.key_padding_mask.defined());  // one sample: nothing padded
}

TEST_CASE("parity/backward: the gradient of every parameter and of the images") {
  Fixture f;
  Run r = run_forward(f, true);
  backward(r.loss);
  // Gradients are compared by relative L2 against 10x their noise floor (README: elementwise
  // error is meaningless near the many near-zero entries). The key-bias thirds of every
  // attention have a mathematically zero gradient (softmax is shift invariant per query): the
  // stored ~1e-10 values are noise, so those slices are checked against an absolute bound.
  int compared = 0;
  double worst_ratio = 0;  // the largest gradient error in units of its noise floor
  for (auto& [name, p] : r.model->named_parameters()) {
    const std::string key = "grad/" + name;
    if (!p.requires_grad()) {
      CHECK_MESSAGE(!f.io.contains(key), name << " is frozen here but has an official gradient");
      continue;
    }
    REQUIRE_MESSAGE(f.io.contains(key), "no official gradient for " << name);
    REQUIRE_MESSAGE(p.grad().defined(), name << " got no gradient");
    Tensor ref = f.io.get(key), mine = p.grad();
    const bool key_bias = name.find("in_proj_bias") != std::string::npos || name.find("attn.qkv.bias") != std::string::npos;
    if (key_bias) {
      const int64_t E = ref.size(0) / 3;
      Tensor ref_k = narrow(ref, 0, E, E), mine_k = narrow(mine, 0, E, E);
      const double scale = std::max(1e-12, to_vector(max(abs(ref))).at(0));
      CHECK_MESSAGE(to_vector(max(abs(mine_k))).at(0) <= 1e-5 * scale + 1e-9, name << ": key-bias gradient is not ~0");
      (void)ref_k;
      ref = concat({narrow(ref, 0, 0, E), narrow(ref, 0, 2 * E, E)}, 0);
      mine = concat({narrow(mine, 0, 0, E), narrow(mine, 0, 2 * E, E)}, 0);
    }
    const double e = rel_l2(mine, ref);
    const double tol = std::max(kNoiseMultiple * f.rel_l2_floor_of(key), kFloorEps);
    CHECK_MESSAGE(e <= tol, key << ": rel. L2 " << e << " > " << tol);
    worst_ratio = std::max(worst_ratio, e / std::max(f.rel_l2_floor_of(key), 1e-30));
    ++compared;
  }
  CHECK(compared == 277);  // 279 tensors, 2 frozen
  MESSAGE("worst parameter gradient: " << worst_ratio << " x its noise floor (rel. L2)");
  REQUIRE(r.images.grad().defined());
  const double e = rel_l2(r.images.grad(), f.io.get("grad/images_norm"));
  MESSAGE("grad/images_norm: rel. L2 " << e << " (noise floor " << f.rel_l2_floor_of("grad/images_norm") << ")");
  CHECK_MESSAGE(e <= kNoiseMultiple * f.rel_l2_floor_of("grad/images_norm"), "grad/images_norm: rel. L2 " << e);
}

TEST_CASE("parity/camera-token queries (the release's, behind a flag) cannot change the BEV output") {
  // The release appends the cameras' CLS tokens as extra queries and chains them through the
  // projectors (the fixture was made that way). With use_sa off each query is processed alone, so
  // with or without them the BEV tokens must agree - and with them still match the fixture.
  Fixture f;
  Run plain = run_forward(f, false);
  Fixture g;
  g.config.camera_token_queries = true;
  Run with = run_forward(g, false);
  for (int p = 0; p < 4; ++p) {
    CHECK(err_over_max(with.trace.bev_tokens[p], plain.trace.bev_tokens[p]) <= kFloorEps);
    check_against(g, with.trace.bev_tokens[p], "proj/bev" + std::to_string(p), {16, 64});
  }
  check_against(g, with.bev, "dpt/out", {16, 32, 32});
}
