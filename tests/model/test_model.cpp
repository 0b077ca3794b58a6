// The model's structure: the paper config reproduces the official state dict key for key, the
// summary counts what it should, and batching with padding masks exactly the padded keys.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>

#include "autograd/engine.h"
#include "autograd/ops/ops.h"
#include "tests/shared_path.h"
#include "vigt/summary.h"
#include "vigt/vigt_model.h"

using namespace vigt;
using namespace vigt::model;

namespace {
std::string config_path(const std::string& name) { return std::string(VIGT_CONFIGS_DIR) + "/" + name + ".json"; }
}  // namespace

TEST_CASE("model/paper config has exactly the official keys and shapes") {
  nlohmann::json official;
  std::ifstream(test::shared_path("fixtures/official-paper-keys.json")) >> official;
  ViGT m(ViGTConfig::from_file(config_path("paper")), 0);
  auto sd = m.state_dict();
  std::map<std::string, Shape> expected;
  for (const auto& row : official["keys"]) expected[row[0].get<std::string>()] = row[1].get<Shape>();
  std::vector<std::string> missing, extra, wrong;
  for (const auto& [k, s] : expected) {
    auto it = sd.find(k);
    if (it == sd.end()) missing.push_back(k);
    else if (it->second.shape() != s) wrong.push_back(k + " " + shape_str(it->second.shape()) + " vs " + shape_str(s));
  }
  for (const auto& [k, t] : sd)
    if (!expected.count(k)) extra.push_back(k);
  CHECK_MESSAGE(missing.empty(), "missing: " << (missing.empty() ? "" : missing[0]) << " (+" << missing.size() << ")");
  CHECK_MESSAGE(extra.empty(), "unexpected: " << (extra.empty() ? "" : extra[0]) << " (+" << extra.size() << ")");
  CHECK_MESSAGE(wrong.empty(), "shape: " << (wrong.empty() ? "" : wrong[0]));
  CHECK(int64_t(sd.size()) == official["num_tensors"].get<int64_t>());
  CHECK(m.num_parameters() == official["total_parameters"].get<int64_t>());
  CHECK(m.num_parameters(true) == official["trainable_parameters"].get<int64_t>());
  // FLOPs against vigt-reference.md 7.1 (6 cameras of 182 x 336): 1194 / 194.8 / 963.4 GFLOPs.
  const FlopCount f = forward_flops(m.config, 6, 182, 336);
  CHECK(f.vit / 1e9 == doctest::Approx(1194).epsilon(0.005));
  CHECK(f.projectors / 1e9 == doctest::Approx(194.8).epsilon(0.005));
  CHECK(f.dpt / 1e9 == doctest::Approx(963.4).epsilon(0.005));
  const std::string text = summary_text(m, 6, 182, 336, 300000);
  CHECK(text.find("parameters: 389125217\n") != std::string::npos);
}

TEST_CASE("model/tiny and micro configs build with the documented sizes") {
  ViGT tiny(ViGTConfig::from_file(config_path("tiny")), 0);
  CHECK(tiny.num_parameters() == 5152769);  // vigt-reference.md 7.2
  ViGT micro(ViGTConfig::from_file(config_path("micro")), 0);
  CHECK(micro.num_parameters() == 573825);  // the official-micro fixture
}

TEST_CASE("model/config errors name the file and the key") {
  CHECK_THROWS_WITH_AS(ViGTConfig::from_json_text("{\"vigt_hf_config\": {\"cam2bev_bev_shap\": [4, 4]}}", "x.json"),
                       doctest::Contains("x.json: vigt_hf_config: unknown key 'cam2bev_bev_shap'"), std::runtime_error);
  CHECK_THROWS_WITH_AS(ViGTConfig::from_json_text("{not json", "y.json"), doctest::Contains("y.json: not valid JSON"), std::runtime_error);
  CHECK_THROWS_WITH_AS(ViGTConfig::from_file("/nonexistent/c.json"), doctest::Contains("/nonexistent/c.json"), std::runtime_error);
}

TEST_CASE("model/padding masks every padded key (not one too few)") {
  // Two samples of different camera counts: the shorter one's BEV features must be the same
  // whether it runs alone or padded in a batch. The release's mask (arange > len) leaves the
  // first pad position unmasked, which would change them.
  ViGTConfig c = ViGTConfig::from_file(config_path("micro"));
  ViGT m(c, 3);
  NoGradGuard no_grad;
  Generator gen(11);
  Tensor a = normal({3, 3, 28, 56}, 0, 1, DType::f32, gen), b = normal({1, 3, 28, 56}, 0, 1, DType::f32, gen);
  EncodeTrace trace;
  Tensor both = m.encode({CameraSet::from_stacked(a, 1), CameraSet::from_stacked(b, 0)}, &trace);
  Tensor alone = m.encode({CameraSet::from_stacked(b, 0)});
  REQUIRE(trace.key_padding_mask.defined());
  const auto mask = to_vector(trace.key_padding_mask);
  const int64_t L = 1 + 2 * 4;  // tokens per camera at 28 x 56
  for (int64_t i = 0; i < 3 * L; ++i) CHECK(mask[3 * L + i] == (i >= L ? 1.0 : 0.0));
  const auto x = to_vector(select(both, 0, 1)), y = to_vector(select(alone, 0, 0));
  double err = 0, mx = 0;
  for (size_t i = 0; i < x.size(); ++i) { err = std::max(err, std::abs(x[i] - y[i])); mx = std::max(mx, std::abs(y[i])); }
  // Same sums up to the masked (exactly zero-weighted) keys: only GEMM blocking may differ.
  CHECK(err <= 1e-5 * mx);
}

TEST_CASE("model/cameras of different sizes in one sample, camera order does not matter") {
  ViGT m(ViGTConfig::from_file(config_path("micro")), 4);
  NoGradGuard no_grad;
  Generator gen(12);
  Tensor wide = normal({3, 28, 56}, 0, 1, DType::f32, gen), tall = normal({3, 56, 28}, 0, 1, DType::f32, gen);
  Tensor wide2 = normal({3, 28, 56}, 0, 1, DType::f32, gen);
  Tensor a = m.encode({CameraSet{{wide, tall, wide2}, 0}});
  Tensor b = m.encode({CameraSet{{tall, wide2, wide}, 2}});  // same cameras, same front camera
  const auto x = to_vector(a), y = to_vector(b);
  double err = 0, mx = 0;
  for (size_t i = 0; i < x.size(); ++i) { err = std::max(err, std::abs(x[i] - y[i])); mx = std::max(mx, std::abs(y[i])); }
  CHECK(err <= 1e-5 * mx);  // cross-attention ignores key order (up to summation order)
  Tensor c = m.encode({CameraSet{{tall, wide2, wide}, 1}});  // another camera is the front one
  CHECK(to_vector(c) != x);
}

TEST_CASE("model/camera-slot embedding: off keeps the release's keys, on, the slot changes the output") {
  ViGTConfig cfg = ViGTConfig::from_file(config_path("micro"));
  ViGT plain(cfg, 4);
  cfg.camera_slot_embedding = true;
  ViGT slotted(cfg, 4);
  const auto plain_params = plain.named_parameters(false), slotted_params = slotted.named_parameters(false);
  CHECK(slotted_params.size() == plain_params.size() + 1);
  CHECK(slotted.camera_slot_embed.shape() == Shape{ViGT::kMaxCameraSlots, cfg.cam2bev_input_channels});
  // Drawn last: every release parameter starts with the same value with or without the embedding.
  std::map<std::string, Tensor> slotted_by_name(slotted_params.begin(), slotted_params.end());
  for (const auto& [name, t] : plain_params) {
    REQUIRE(slotted_by_name.count(name) == 1);
    CHECK_MESSAGE(to_vector(t) == to_vector(slotted_by_name[name]), name);
  }
  NoGradGuard no_grad;
  Generator gen(3);
  Tensor a = normal({3, 28, 56}, 0, 1, DType::f32, gen), b = normal({3, 28, 56}, 0, 1, DType::f32, gen);
  CHECK_THROWS_WITH_AS(slotted.encode({CameraSet{{a, b}, 0}}), doctest::Contains("slot per camera"), std::invalid_argument);
  CameraSet s01{{a, b}, 0, {0, 1}}, s02{{a, b}, 0, {0, 2}};
  CHECK(to_vector(slotted.encode({s01})) != to_vector(slotted.encode({s02})));
  CHECK(to_vector(plain.encode({s01})) == to_vector(plain.encode({s02})));  // the plain model ignores slots
  CameraSet bad{{a, b}, 0, {0, ViGT::kMaxCameraSlots}};
  CHECK_THROWS_WITH_AS(slotted.encode({bad}), doctest::Contains("outside"), std::invalid_argument);
}

TEST_CASE("model/camera-slot embedding: gradients reach exactly the slots in use, init scales are settable") {
  ViGTConfig cfg = ViGTConfig::from_file(config_path("micro"));
  cfg.camera_slot_embedding = true;
  ViGT m(cfg, 4);
  Generator gen(3);
  Tensor a = normal({3, 28, 56}, 0, 1, DType::f32, gen), b = normal({3, 28, 56}, 0, 1, DType::f32, gen);
  backward(sum(m.encode({CameraSet{{a, b}, 0, {0, 2}}})));
  const Tensor g = m.camera_slot_embed.grad();
  REQUIRE(g.defined());
  for (int64_t slot = 0; slot < ViGT::kMaxCameraSlots; ++slot) {
    const std::vector<double> row = to_vector(select(g, 0, slot));
    const bool used = slot == 0 || slot == 2, any = std::any_of(row.begin(), row.end(), [](double v) { return v != 0; });
    CHECK_MESSAGE(any == used, "slot " << slot);
  }
  // The initial draws' scales: 0.02 by default (DINOv2's pos_embed), settable for from-scratch runs.
  auto std_of = [](const Tensor& t) {
    const std::vector<double> v = to_vector(t);
    double s2 = 0;
    for (double x : v) s2 += x * x;
    return std::sqrt(s2 / double(v.size()));
  };
  CHECK(std_of(m.camera_slot_embed) == doctest::Approx(0.02).epsilon(0.15));
  CHECK(std_of(m.cam_encoder->backbone->pos_embed) == doctest::Approx(0.02).epsilon(0.15));
  cfg.camera_slot_embedding_init_std = 1.0;
  cfg.backbone.pos_embed_init_std = 0.5;
  ViGT wide(cfg, 4);
  CHECK(std_of(wide.camera_slot_embed) == doctest::Approx(0.88).epsilon(0.1));  // truncated at +-2 sigma: 0.88
  CHECK(std_of(wide.cam_encoder->backbone->pos_embed) == doctest::Approx(0.5).epsilon(0.15));
  const ViGTConfig parsed = ViGTConfig::from_json_text(
      "{\"camera_slot_embedding_init_std\": 0.7, \"backbone_constructor\": {\"pos_embed_init_std\": 0.3}}", "e.json");
  CHECK(parsed.camera_slot_embedding_init_std == 0.7);
  CHECK(parsed.backbone.pos_embed_init_std == 0.3);
  cfg.backbone.pos_embed_init_std = 0;
  CHECK_THROWS_WITH_AS(cfg.validate("f.json"), doctest::Contains("f.json: backbone pos_embed_init_std must be in (0, 10)"), std::runtime_error);
}

TEST_CASE("model/occupancy_prior sets only the decoder's occupancy bias, to logit(prior)") {
  ViGTConfig cfg = ViGTConfig::from_file(config_path("micro"));
  ViGT plain(cfg, 5);
  cfg.occupancy_prior = 1e-3;
  ViGT prior(cfg, 5);
  const auto a = plain.named_parameters(), b = prior.named_parameters();
  REQUIRE(a.size() == b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    const bool is_bias = a[i].first == "model.decoder.occ_predictor.occupancy.bias";
    CHECK_MESSAGE((to_vector(a[i].second) == to_vector(b[i].second)) != is_bias, a[i].first);
  }
  const std::vector<double> bias = to_vector(prior.decoder->occupancy->bias);
  REQUIRE(bias.size() == 1);
  CHECK(bias[0] == doctest::Approx(std::log(1e-3 / (1 - 1e-3))).epsilon(1e-6));  // f32 storage: ~1e-7 relative
  CHECK(ViGTConfig::from_json_text("{\"occupancy_prior\": 0.01}", "p.json").occupancy_prior == 0.01);
  cfg.occupancy_prior = 1.0;
  CHECK_THROWS_WITH_AS(cfg.validate("p.json"), doctest::Contains("p.json: occupancy_prior must be in [0, 1)"), std::runtime_error);
}

TEST_CASE("model/the resampled position embedding is cached per grid size, only outside training, and follows the weights") {
  const ViGTConfig cfg = ViGTConfig::from_file(config_path("micro"));
  ViGT m(cfg, 2);
  const Backbone& bb = *m.cam_encoder->backbone;
  const int64_t M = cfg.backbone.pos_grid();
  const int64_t h0 = M + 1, w0 = M + 3;  // not the base grid: a real bicubic resample
  {
    NoGradGuard no_grad;
    const Tensor a = bb.interpolate_pos_encoding(h0, w0), again = bb.interpolate_pos_encoding(h0, w0);
    CHECK(a.raw_data() == again.raw_data());  // the cached tensor itself
    const Tensor other = bb.interpolate_pos_encoding(h0 + 1, w0);
    CHECK(other.size(0) == 1 + (h0 + 1) * w0);
    CHECK(bb.interpolate_pos_encoding(h0, w0).raw_data() == a.raw_data());  // both sizes stay cached
    // An optimizer step (any in-place change, which bumps the version) invalidates it.
    const std::vector<double> before = to_vector(a);
    copy_into(m.cam_encoder->backbone->pos_embed, m.cam_encoder->backbone->pos_embed * 2.0);
    const Tensor b = bb.interpolate_pos_encoding(h0, w0);
    CHECK(b.raw_data() != a.raw_data());
    const std::vector<double> after = to_vector(b);
    for (size_t i = 0; i < after.size(); i += 97) CHECK(after[i] == doctest::Approx(2 * before[i]).epsilon(1e-6));
  }
  // With gradients on, the resample is part of the graph: recomputed every time, and it has a grad_fn.
  const Tensor t1 = bb.interpolate_pos_encoding(h0, w0), t2 = bb.interpolate_pos_encoding(h0, w0);
  CHECK(t1.raw_data() != t2.raw_data());
  CHECK(t1.requires_grad());
}

TEST_CASE("model/conv stem: replaces patch_embed.proj, gives the stride's token grid, and trains") {
  ViGTConfig cfg = ViGTConfig::from_file(config_path("micro"));
  cfg.backbone.conv_stem = {8, 16};  // two stride-2 layers: stride 4
  cfg.backbone.patch_size = 4;
  cfg.backbone.img_size = 28;  // a 7 x 7 position-embedding grid
  cfg.validate("test");
  ViGT m(cfg, 5);
  const int64_t E = cfg.backbone.embed_dim;
  std::map<std::string, Shape> shapes;
  for (const auto& [k, t] : m.state_dict()) shapes[k] = t.shape();
  auto shape_of = [&](const std::string& suffix) {
    for (const auto& [k, s] : shapes)
      if (k.size() >= suffix.size() && k.compare(k.size() - suffix.size(), suffix.size(), suffix) == 0) return s;
    return Shape{};
  };
  CHECK(shape_of("backbone.patch_embed.stem.0.weight") == Shape{8, 3, 3, 3});
  CHECK(shape_of("backbone.patch_embed.stem.1.weight") == Shape{16, 8, 3, 3});
  CHECK(shape_of("backbone.patch_embed.stem_proj.weight") == Shape{E, 16, 1, 1});
  CHECK(shape_of("backbone.patch_embed.proj.weight").empty());
  Generator gen(4);
  Tensor images = normal({2, 3, 28, 56}, 0, 1, DType::f32, gen);
  CHECK(m.cam_encoder->prepare_tokens(images, 0).shape() == Shape{2, 1 + 7 * 14, E});  // 28/4 x 56/4 tokens
  // Gradients reach the first stem layer through the whole encoder.
  backward(sum(m.encode({CameraSet::from_stacked(images, 0)})));
  const Tensor g = m.cam_encoder->backbone->conv_stem->stem->operator[](0).weight.grad();
  REQUIRE(g.defined());
  double norm = 0;
  for (double v : to_vector(g)) norm += v * v;
  CHECK(norm > 0);
  // The stride and patch_size must agree, and a layer needs channels.
  cfg.backbone.patch_size = 2;
  CHECK_THROWS_WITH_AS(cfg.validate("c.json"), doctest::Contains("c.json: backbone conv_stem: 2 stride-2 layers make a stride of 4, so patch_size must be that, not 2"),
                       std::runtime_error);
  CHECK_THROWS_WITH_AS(ViGTConfig::from_json_text("{\"backbone_constructor\": {\"img_size\": 32, \"patch_size\": 2, \"conv_stem\": [0]}}", "d.json"),
                       doctest::Contains("conv_stem channels must be positive"), std::runtime_error);
  // FLOPs: the stem's layers take the place of the patch convolution's, the blocks are the same.
  ViGTConfig patchy = cfg;
  patchy.backbone.patch_size = 4;
  patchy.backbone.conv_stem.clear();
  cfg.backbone.patch_size = 4;
  const double stem = 2.0 * (14 * 28) * 8 * 3 * 9 + 2.0 * (7 * 14) * 16 * 8 * 9 + 2.0 * (7 * 14) * double(E) * 16;
  const double patch = 2.0 * (7 * 14) * double(E) * 3 * 4 * 4;
  CHECK(forward_flops(cfg, 1, 28, 56).vit - forward_flops(patchy, 1, 28, 56).vit == doctest::Approx(stem - patch));
}

TEST_CASE("model/projector routing bias: zero at the start (the same output), learned per slot and column") {
  ViGTConfig cfg = ViGTConfig::from_file(config_path("micro"));
  ViGT plain(cfg, 4);
  cfg.projector_routing_bias = true;
  cfg.projector_routing_bins = 4;
  ViGT routed(cfg, 4);
  const BevProjector& p0 = (*routed.projectors)[0];
  const int64_t Q = cfg.cam2bev_bev_shape[0] * cfg.cam2bev_bev_shape[1];
  CHECK(p0.routing_bias.shape() == Shape{Q, kMaxCameraSlots, 4});
  CHECK(routed.named_parameters(false).size() == plain.named_parameters(false).size() + size_t(cfg.cam2bev_num_layers));
  Generator gen(3);
  Tensor a = normal({3, 28, 56}, 0, 1, DType::f32, gen), b = normal({3, 28, 42}, 0, 1, DType::f32, gen);
  const CameraSet cams{{a, b}, 0, {0, 2}};
  {
    // Zeros (no random draw): the release parameters start the same, and the output is the plain model's
    // up to the composed attention's rounding (f32, sums of ~20 terms).
    NoGradGuard no_grad;
    const std::vector<double> x = to_vector(routed.encode({cams})), y = to_vector(plain.encode({cams}));
    double err = 0, mx = 0;
    for (size_t i = 0; i < x.size(); ++i) err = std::max(err, std::abs(x[i] - y[i])), mx = std::max(mx, std::abs(y[i]));
    CHECK(err <= 1e-5 * mx);
  }
  // The prior a query gives camera tokens: its slot's bins interpolated at each column, the same on every
  // row, 0 on CLS and padding. Slot 2, bins (0, 1, 2, 3) + q: a 3-column grid reads the bins at
  // t = 4 (j + 0.5) / 3 - 0.5 = 1/6, 3/2, 17/6.
  std::vector<double> table(size_t(Q * kMaxCameraSlots * 4), 0.0);
  for (int64_t q = 0; q < Q; ++q)
    for (int64_t u = 0; u < 4; ++u) table[size_t((q * kMaxCameraSlots + 2) * 4 + u)] = double(u) + double(q);
  {
    NoGradGuard no_grad;
    copy_into(p0.routing_bias, from_vector(table, p0.routing_bias.shape()));
  }
  const Tensor s = p0.routing_scores({{CameraGrid{2, 2, 3}}}, 9);  // 6 patches, CLS, 2 padding
  REQUIRE(s.shape() == Shape{1, Q, 9});
  const std::vector<double> v = to_vector(s);
  for (int64_t q = 0; q < Q; ++q) {
    const double* row = v.data() + q * 9;
    for (int r = 0; r < 2; ++r) {
      CHECK(row[r * 3 + 0] == doctest::Approx(double(q) + 1.0 / 6.0));
      CHECK(row[r * 3 + 1] == doctest::Approx(double(q) + 1.5));
      CHECK(row[r * 3 + 2] == doctest::Approx(double(q) + 17.0 / 6.0));
    }
    CHECK(row[6] == 0.0);
    CHECK(row[7] == 0.0);
    CHECK(row[8] == 0.0);
  }
  // Gradients reach the slots in use only; a camera count without slots, or a bad slot, is refused.
  backward(sum(routed.encode({cams})));
  const Tensor g = p0.routing_bias.grad();
  REQUIRE(g.defined());
  for (int64_t slot = 0; slot < kMaxCameraSlots; ++slot) {
    const std::vector<double> row = to_vector(select(g, 1, slot));
    const bool used = slot == 0 || slot == 2, any = std::any_of(row.begin(), row.end(), [](double x) { return x != 0; });
    CHECK_MESSAGE(any == used, "slot " << slot);
  }
  NoGradGuard no_grad;
  CHECK_THROWS_WITH_AS(routed.encode({CameraSet{{a, b}, 0}}), doctest::Contains("slot per camera"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(p0.routing_scores({{CameraGrid{kMaxCameraSlots, 2, 3}}}, 9), doctest::Contains("outside"), std::invalid_argument);
  cfg.camera_token_queries = true;
  CHECK_THROWS_WITH_AS(cfg.validate("cfg"), doctest::Contains("camera_token_queries"), std::runtime_error);
}
