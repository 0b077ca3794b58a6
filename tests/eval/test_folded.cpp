// The folded decoder (domain.md 4.5) against the plain ViGT::decode path, attention maps.
#include <doctest/doctest.h>
#include <omp.h>

#include <cmath>
#include <memory>
#include <vector>

#include "autograd/grad_mode.h"
#include "autograd/ops/ops.h"
#include "nn/init.h"
#include "vigt/eval/attention.h"
#include "vigt/eval/model_field.h"
#include "vigt/vigt_model.h"

using namespace vigt;

namespace {
std::unique_ptr<model::ViGT> tiny_model() {
  auto m = std::make_unique<model::ViGT>(model::ViGTConfig::from_file(std::string(VIGT_CONFIGS_DIR) + "/tiny.json"), 3);
  // Trained-like decoder weights: the init zeroes fc2 and makes the offset tiny, which would leave
  // half the folded path untested.
  Generator gen(99);
  for (auto& [name, p] : m->decoder->named_parameters()) nn::init::normal_(p, 0.0, name.find("dq_predictor.1") != std::string::npos ? 0.05 : 0.3, gen);
  m->eval();
  return m;
}
}  // namespace

TEST_CASE("folded/fast path equals ViGT::decode") {
  NoGradGuard ng;
  auto m = tiny_model();
  const auto& c = m->config;
  Generator gen(5);
  Tensor bev = empty({1, c.implicit_f_channels, c.dpt_output_shape[0], c.dpt_output_shape[1]});
  nn::init::normal_(bev, 0.0, 1.0, gen);
  // Points over and beyond the ROI (clamped coordinates, border sampling), 1000 of them (not a
  // multiple of the 256-point block).
  std::vector<float> pts;
  for (int i = 0; i < 1000; ++i) {
    const double u = std::fmod(i * 0.6180339887, 1.0), v = std::fmod(i * 0.4142135623, 1.0), w = std::fmod(i * 0.7320508075, 1.0);
    pts.insert(pts.end(), {float(-45 + 90 * u), float(-45 + 90 * v), float(-2 + 9 * w)});
  }
  std::vector<float> plain(1000), fast(1000), fast1(1000);
  eval::model_field(*m, bev)(pts.data(), 1000, plain.data());
  auto folded = std::make_shared<eval::FoldedDecoder>(*m->decoder, bev);
  (*folded)(pts.data(), 1000, fast.data());
  double max_err = 0, scale = 0;
  for (int i = 0; i < 1000; ++i) {
    max_err = std::max(max_err, double(std::abs(plain[size_t(i)] - fast[size_t(i)])));
    scale = std::max(scale, double(std::abs(plain[size_t(i)])));
  }
  MESSAGE("folded vs plain: max |dlogit| " << max_err << " at logit scale " << scale);
  // float32 reassociation only: the fold changes the summation order of F-long dot products
  // (|terms| ~ 1, F = 32 -> ~1e-6 relative each) through 6 residual blocks; 1e-4 of the scale
  // leaves a margin of ~10x and still fails on any indexing or layout error (errors of O(scale)).
  CHECK(max_err <= 1e-4 * std::max(scale, 1.0));
  CHECK(scale > 1.0);  // the logits are not trivially zero
  // Deterministic at any thread count: bit-identical at 1 and 2 threads.
  const int prev = omp_get_max_threads();
  omp_set_num_threads(1);
  (*folded)(pts.data(), 1000, fast1.data());
  omp_set_num_threads(prev);
  CHECK(fast1 == fast);
}

TEST_CASE("folded/attention maps are softmax rows over the camera tokens") {
  NoGradGuard ng;
  auto m = tiny_model();
  model::CameraSet cams;
  Generator gen(8);
  for (int c = 0; c < 2; ++c) {
    Tensor im = empty({3, 56, 98});
    nn::init::normal_(im, 0.0, 1.0, gen);
    cams.images.push_back(im);
  }
  cams.front_index = 0;
  model::EncodeTrace trace;
  m->encode({cams}, &trace);
  const eval::AttentionMaps a = eval::projector_attention(*m, cams, trace, 3);
  REQUIRE(a.cameras.size() == 2);
  CHECK(a.cameras[1].offset == 4 * 7 + 1);  // 56/14 x 98/14 patches + CLS
  const int64_t Q = a.bev_h * a.bev_w, L = a.weights.size(1);
  CHECK(Q == 64);
  const float* w = a.weights.data<float>();
  for (int64_t q = 0; q < Q; ++q) {
    double s = 0;
    for (int64_t l = 0; l < L; ++l) s += w[q * L + l];
    CHECK(s == doctest::Approx(1.0).epsilon(1e-5));
  }
  // The two directions partition the same weights: camera c's share of query q equals the sum of
  // its BEV-to-camera map.
  const auto c2b = a.camera_to_bev(1);
  const auto b2c = a.bev_to_camera(10, 1);
  double s = 0;
  for (float v : b2c) s += v;
  CHECK(c2b[10] == doctest::Approx(s).epsilon(1e-6));
  for (double v : to_vector(a.weights)) REQUIRE(std::isfinite(v));
}

TEST_CASE("folded/attention selectivity: uniform rows give entropy 1 and spread 0, one-hot rows entropy 0") {
  eval::AttentionMaps a;
  a.bev_h = 2, a.bev_w = 2;
  a.weights = full({4, 8}, 1.0 / 8.0);  // every query spreads evenly over 8 tokens
  eval::AttentionMaps::Selectivity s = a.selectivity();
  CHECK(s.entropy == doctest::Approx(1.0).epsilon(1e-6));
  CHECK(s.spread == doctest::Approx(0.0).epsilon(1e-6));
  // Query q looks only at token q: entropy 0; the mean row puts 1/4 on tokens 0-3, so each row is
  // at total-variation distance (3/4 + 3 x 1/4) / 2 = 3/4 from it.
  std::vector<double> onehot(32, 0.0);
  for (int q = 0; q < 4; ++q) onehot[size_t(q * 8 + q)] = 1.0;
  a.weights = from_vector(onehot, {4, 8});
  s = a.selectivity();
  CHECK(s.entropy == doctest::Approx(0.0).epsilon(1e-9));
  CHECK(s.spread == doctest::Approx(0.75).epsilon(1e-6));
}

TEST_CASE("folded/geometric routing: attention on each cell's own patch column scores 1, uniform its share") {
  // One camera at the origin looking along ego +x (camera x = -ego y, y = -ego z, z = ego x), 56 x 28
  // pixels in 4 x 2 patches of 14, fx = fy = 20, centre (28, 14). A 3 x 3 BEV grid over [-10, 10]^2:
  // only row 2 (x = +10) is in front; its cells y = -10, 0, +10 land at u = 48, 28, 8: columns 3, 2, 0.
  eval::AttentionMaps a;
  a.bev_h = 3, a.bev_w = 3;
  a.cameras = {eval::CameraTokens{0, 2, 4}};  // 8 patch tokens, then the CLS token: L = 9
  eval::AttentionMaps::CameraGeometry g;
  g.k = {20, 0, 28, 0, 20, 14, 0, 0, 1};
  g.ego_to_cam = {0, -1, 0, 0, 0, 0, -1, 0, 1, 0, 0, 0, 0, 0, 0, 1};
  const std::array<double, 3> lo{-10, -10, -1}, hi{10, 10, 5};
  std::vector<double> w(9 * 9, 0.0);
  const int columns[3] = {3, 2, 0};
  for (int col = 0; col < 3; ++col)
    for (int row = 0; row < 2; ++row) w[size_t((6 + col) * 9 + row * 4 + columns[col])] = 0.5;  // query 6 + col, both patch rows
  for (int q = 0; q < 6; ++q) w[size_t(q * 9 + 8)] = 1.0;  // the unseen cells look anywhere (here: CLS)
  a.weights = from_vector(w, {9, 9});
  eval::AttentionMaps::Routing r = a.geometric_routing({g}, lo, hi, 0.0, 14);
  CHECK(r.cells == 3);
  CHECK(r.learned == doctest::Approx(1.0));
  CHECK(r.uniform == doctest::Approx(2.0 / 9.0));
  // Uniform attention scores exactly its share; attention one column off scores 0.
  a.weights = full({9, 9}, 1.0 / 9.0);
  r = a.geometric_routing({g}, lo, hi, 0.0, 14);
  CHECK(r.learned == doctest::Approx(r.uniform));
  for (double& x : w) x = 0;
  for (int col = 0; col < 3; ++col) w[size_t((6 + col) * 9 + (columns[col] + 1) % 4)] = 1.0;
  a.weights = from_vector(w, {9, 9});
  CHECK(a.geometric_routing({g}, lo, hi, 0.0, 14).learned == doctest::Approx(0.0));
  CHECK_THROWS_AS(a.geometric_routing({g, g}, lo, hi, 0.0, 14), std::invalid_argument);
}
