// Bilinear / bicubic interpolate (size and scale-factor forms, align_corners both ways, up and down),
// the antialiased bilinear downscale, hand-computed index rules, and the ViT pos-embed fixture.
#include <omp.h>

#include <cmath>
#include <optional>
#include <stdexcept>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"
#include "shared_path.h"
#include "tensor/random.h"
#include "tensor/safetensors.h"
#include "tensor/view.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

// --- f64 references: one axis at a time, written from PyTorch's documented formulas -------------

struct Axis {
  int64_t in, out;
  bool align_corners;
  std::optional<double> scale;  // user scale factor
};

double ref_source(const Axis& a, int64_t i) {
  if (a.align_corners) return a.out > 1 ? double(i) * double(a.in - 1) / double(a.out - 1) : 0.0;
  const double r = a.scale ? 1.0 / *a.scale : double(a.in) / double(a.out);
  return (double(i) + 0.5) * r - 0.5;
}

// Weight of input index k for output i along one axis (dense: one entry per input index).
std::vector<double> ref_linear_row(const Axis& a, int64_t i) {
  std::vector<double> w(size_t(a.in), 0.0);
  if (a.in == a.out) { w[size_t(i)] = 1; return w; }  // PyTorch copies an unchanged axis
  const double s = std::max(ref_source(a, i), 0.0);
  const int64_t k0 = std::min<int64_t>(int64_t(std::floor(s)), a.in - 1);
  const int64_t k1 = std::min<int64_t>(k0 + 1, a.in - 1);
  const double f = std::clamp(s - double(k0), 0.0, 1.0);
  w[size_t(k0)] += 1 - f;
  w[size_t(k1)] += f;
  return w;
}

// Keys' cubic convolution kernel, A = -0.75, as a function of the distance d.
double keys(double d) {
  const double A = -0.75;
  d = std::abs(d);
  if (d <= 1) return (A + 2) * d * d * d - (A + 3) * d * d + 1;
  if (d < 2) return A * d * d * d - 5 * A * d * d + 8 * A * d - 4 * A;
  return 0;
}

std::vector<double> ref_cubic_row(const Axis& a, int64_t i) {
  std::vector<double> w(size_t(a.in), 0.0);
  const double s = ref_source(a, i);  // not clamped for cubic
  const int64_t f = int64_t(std::floor(s));
  for (int64_t k = f - 1; k <= f + 2; ++k) w[size_t(std::clamp<int64_t>(k, 0, a.in - 1))] += keys(s - double(k));
  return w;
}

// Triangle filter of support max(in/out, 1), centred on (i + 0.5) * in/out, over PyTorch's window
// [trunc(center - support + 0.5), trunc(center + support + 0.5)) clipped to the input, normalised.
std::vector<double> ref_aa_row(const Axis& a, int64_t i) {
  std::vector<double> w(size_t(a.in), 0.0);
  const double scale = double(a.in) / double(a.out), support = std::max(scale, 1.0);
  const double center = (double(i) + 0.5) * scale;
  const int64_t lo = std::max<int64_t>(int64_t(center - support + 0.5), 0);
  const int64_t hi = std::min<int64_t>(int64_t(center + support + 0.5), a.in);
  double total = 0;
  for (int64_t k = lo; k < hi; ++k) {
    w[size_t(k)] = std::max(0.0, 1.0 - std::abs((double(k) + 0.5 - center) / support));
    total += w[size_t(k)];
  }
  for (double& v : w) v /= total;
  return w;
}

using RowFn = std::vector<double> (*)(const Axis&, int64_t);

ref::Array ref_resize(const ref::Array& x, const Axis& ah, const Axis& aw, RowFn row) {
  const int64_t n = x.shape[0], c = x.shape[1];
  ref::Array out({n, c, ah.out, aw.out});
  for (int64_t oh = 0; oh < ah.out; ++oh) {
    const auto wy = row(ah, oh);
    for (int64_t ow = 0; ow < aw.out; ++ow) {
      const auto wx = row(aw, ow);
      for (int64_t b = 0; b < n; ++b)
        for (int64_t ch = 0; ch < c; ++ch) {
          double s = 0;
          for (int64_t ih = 0; ih < ah.in; ++ih)
            for (int64_t iw = 0; iw < aw.in; ++iw) s += wy[size_t(ih)] * wx[size_t(iw)] * x.at({b, ch, ih, iw});
          out.at({b, ch, oh, ow}) = s;
        }
    }
  }
  return out;
}

struct ResizeCfg {
  Shape x;
  std::array<int64_t, 2> size;         // used when scale is empty
  std::optional<std::array<double, 2>> scale;
  bool align_corners;
};

std::string label(const ResizeCfg& c) {
  std::string s = shape_str(c.x) + " -> ";
  if (c.scale) s += "scale (" + std::to_string((*c.scale)[0]) + ", " + std::to_string((*c.scale)[1]) + ")";
  else s += std::to_string(c.size[0]) + "x" + std::to_string(c.size[1]);
  return s + (c.align_corners ? " align_corners" : "");
}

// f32 tolerance: an output is a weighted sum of <= 16 inputs in [-1, 1] with weights summing to 1
// (|weights| summing to <= ~1.5 for bicubic), so the sum itself errs by a few u = 6e-8. The source
// index is computed in f32 as PyTorch does, off by ~2u * src <= 2.4e-7 * 12 ~ 3e-6 at these sizes,
// which moves a bilinear output by at most |x1 - x0| <= 2 times that and a bicubic one by the
// kernel slope (< 2 per axis): atol 1e-5 bilinear, 2e-5 bicubic.
std::vector<OpCase> resize_cases(const std::string& mode, const std::vector<ResizeCfg>& cfgs) {
  const bool cubic = mode == "bicubic";
  std::vector<OpCase> cases;
  for (const auto& cfg : cfgs) {
    OpCase c;
    c.name = mode + " " + label(cfg);
    c.inputs = {InputSpec{cfg.x}};
    c.op = [cfg, cubic](const std::vector<Tensor>& in) {
      if (cfg.scale) return cubic ? interpolate_bicubic_scale(in[0], *cfg.scale, cfg.align_corners) : interpolate_bilinear_scale(in[0], *cfg.scale, cfg.align_corners);
      return cubic ? interpolate_bicubic(in[0], cfg.size, cfg.align_corners) : interpolate_bilinear(in[0], cfg.size, cfg.align_corners);
    };
    c.reference = [cfg, cubic](const std::vector<Tensor>& in) {
      const int64_t h = cfg.x[2], w = cfg.x[3];
      Axis ah{h, cfg.size[0], cfg.align_corners, std::nullopt}, aw{w, cfg.size[1], cfg.align_corners, std::nullopt};
      if (cfg.scale) {
        ah = {h, int64_t(std::floor(double(h) * (*cfg.scale)[0])), cfg.align_corners, (*cfg.scale)[0]};
        aw = {w, int64_t(std::floor(double(w) * (*cfg.scale)[1])), cfg.align_corners, (*cfg.scale)[1]};
      }
      return ref_resize(ref::Array::of(in[0]), ah, aw, cubic ? ref_cubic_row : ref_linear_row).tensor();
    };
    c.rtol = 1e-5;
    c.atol = cubic ? 2e-5 : 1e-5;
    cases.push_back(c);
  }
  return cases;
}

std::vector<OpCase> bilinear_cases() {
  return resize_cases("bilinear", {
                                      {{1, 2, 3, 4}, {5, 7}, std::nullopt, true},             // up, align_corners
                                      {{2, 1, 6, 7}, {4, 3}, std::nullopt, true},             // down, align_corners
                                      {{1, 2, 3, 4}, {7, 5}, std::nullopt, false},            // up
                                      {{2, 1, 7, 6}, {3, 4}, std::nullopt, false},            // down
                                      {{1, 1, 4, 5}, {4, 8}, std::nullopt, false},            // H unchanged: copied
                                      {{1, 1, 2, 3}, {1, 1}, std::nullopt, true},             // out size 1, align_corners
                                      {{1, 2, 4, 5}, {0, 0}, std::array<double, 2>{1.7, 0.6}, false},
                                      {{1, 1, 4, 5}, {0, 0}, std::array<double, 2>{2.0, 1.5}, true},
                                      {{1, 1, 5, 4}, {0, 0}, std::array<double, 2>{1.1, 0.9}, false},  // floor(5.5) = 5: copy rule
                                  });
}

std::vector<OpCase> bicubic_cases() {
  return resize_cases("bicubic", {
                                     {{1, 2, 4, 5}, {7, 9}, std::nullopt, false},
                                     {{1, 2, 8, 9}, {5, 4}, std::nullopt, false},
                                     {{1, 1, 4, 5}, {6, 3}, std::nullopt, true},
                                     {{1, 3, 8, 8}, {0, 0}, std::array<double, 2>{4.1 / 8, 7.1 / 8}, false},  // the pos-embed rule
                                     {{1, 1, 5, 6}, {0, 0}, std::array<double, 2>{2.3, 1.6}, false},
                                     {{1, 1, 6, 6}, {0, 0}, std::array<double, 2>{1.05, 1.0}, false},  // same size, scale != 1: no copy
                                 });
}

// Forward only: gradcheck off (the noncontiguous check then compares forwards only).
// f32 tolerance: PyTorch computes the filter centre (i + 0.5) * in/out in f32, so it is off by up to
// half an ulp, 6e-8 * in; each triangle weight moves by that over the support (>= 1) and the output,
// a normalised sum of values in [-1, 1], by <= 2 * 6e-8 * in per axis. Two axes: 2.4e-7 * in, plus
// 1e-6 for the f32 sums and the f32 buffer between the passes (99 -> 98 measures 5.7e-6).
std::vector<OpCase> antialias_cases() {
  struct Cfg { Shape x; std::array<int64_t, 2> size; };
  const std::vector<Cfg> cfgs = {{{1, 3, 12, 14}, {6, 5}}, {{2, 1, 9, 7}, {4, 7}}, {{1, 2, 5, 8}, {9, 3}}, {{1, 1, 56, 99}, {56, 98}}};
  std::vector<OpCase> cases;
  for (const auto& cfg : cfgs) {
    OpCase c;
    c.name = "bilinear antialias " + shape_str(cfg.x) + " -> " + std::to_string(cfg.size[0]) + "x" + std::to_string(cfg.size[1]);
    c.inputs = {InputSpec{cfg.x, -1, 1, false}};
    c.op = [cfg](const std::vector<Tensor>& in) { return interpolate_bilinear_antialias(in[0], cfg.size); };
    c.reference = [cfg](const std::vector<Tensor>& in) {
      const Axis ah{cfg.x[2], cfg.size[0], false, std::nullopt}, aw{cfg.x[3], cfg.size[1], false, std::nullopt};
      // An unchanged axis is skipped by PyTorch; the triangle of support 1 is the identity there too.
      return ref_resize(ref::Array::of(in[0]), ah, aw, ref_aa_row).tensor();
    };
    c.rtol = 1e-5;
    c.atol = 1e-6 + 2.4e-7 * double(std::max(cfg.x[2], cfg.x[3]));
    c.gradcheck = false;
    cases.push_back(c);
  }
  return cases;
}

std::vector<double> ramp_resize(int64_t n_in, int64_t n_out, bool align_corners) {
  std::vector<double> v(static_cast<size_t>(n_in));
  for (int64_t i = 0; i < n_in; ++i) v[size_t(i)] = double(i);
  return to_vector(interpolate_bilinear(from_vector(v, {1, 1, 1, n_in}, DType::f64), {1, n_out}, align_corners));
}

void check_values(const std::vector<double>& got, const std::vector<double>& expected, double tol) {
  REQUIRE(got.size() == expected.size());
  for (size_t i = 0; i < got.size(); ++i) CHECK_MESSAGE(std::abs(got[i] - expected[i]) <= tol, "index " << i << ": got " << got[i] << ", expected " << expected[i]);
}

}  // namespace

VIGT_OP_TEST("interpolate_bilinear", bilinear_cases)
VIGT_OP_TEST("interpolate_bicubic", bicubic_cases)
// The backbone's image resize, differentiable (the official fixture has the gradient w.r.t. the
// input images, which flows through it): forward, gradcheck and noncontiguous through the harness.
VIGT_OP_TEST("interpolate_bilinear_antialias", antialias_cases)

TEST_CASE("op/interpolate_bilinear align_corners variants on a 1-D ramp (hand-computed)") {
  // A ramp x[k] = k makes the output equal to the (clamped) source coordinate, so these are the index rules.
  // 4 -> 7, align_corners=True: src = i * 3/6 = i/2.
  check_values(ramp_resize(4, 7, true), {0, 0.5, 1, 1.5, 2, 2.5, 3}, 1e-15);
  // 4 -> 7, align_corners=False: src = (i + 0.5) * 4/7 - 0.5, clamped below at 0; at i = 6 src = 45/14 > 3,
  // whose floor 3 is the last index, so the output stays 3 (no right neighbour).
  check_values(ramp_resize(4, 7, false), {0, 5.0 / 14, 13.0 / 14, 1.5, 29.0 / 14, 37.0 / 14, 3}, 1e-15);
  // 7 -> 4, align_corners=True: src = i * 6/3 = 2i.
  check_values(ramp_resize(7, 4, true), {0, 2, 4, 6}, 1e-15);
  // 7 -> 4, align_corners=False: src = (i + 0.5) * 7/4 - 0.5.
  check_values(ramp_resize(7, 4, false), {0.375, 2.125, 3.875, 5.625}, 1e-15);
  // scale_factor 1.9 on 4: size floor(7.6) = 7 but src = (i + 0.5) / 1.9 - 0.5, not (i + 0.5) * 4/7 - 0.5;
  // at i = 3: 3.5 / 1.9 - 0.5 = 1.3421052631578947 (the size rule would give 1.5).
  const Tensor ramp = from_vector({0, 1, 2, 3}, {1, 1, 1, 4}, DType::f64);
  const auto scaled = to_vector(interpolate_bilinear_scale(ramp, {1.0, 1.9}, false));
  REQUIRE(scaled.size() == 7);
  CHECK(std::abs(scaled[3] - 1.3421052631578947) < 1e-15);
  CHECK(std::abs(to_vector(interpolate_bilinear(ramp, {1, 7}, false))[3] - 1.5) < 1e-15);
}

TEST_CASE("op/interpolate_bicubic scale-factor source index (hand-computed)") {
  // 8 -> scale_factor 4.1/8 = 0.5125: output size floor(8 * 0.5125) = 4, and output 1 reads source
  // 1.5 / 0.5125 - 0.5 = 2.4268292682926829 (with size=4 it would be 1.5 * 2 - 0.5 = 2.5).
  // A one-hot input e_2 makes output 1 equal the cubic weight of tap 2 at distance d = src - 2:
  //   d = 0.42682926829: k1(d) = (1.25 d - 2.25) d^2 + 1 = 0.68728...   (size rule: d = 0.5 -> 0.59375)
  Tensor x = zeros({1, 1, 1, 8}, DType::f64);
  x.data<double>()[2] = 1.0;
  const double d_scale = 1.5 / (4.1 / 8) - 0.5 - 2;
  auto k1 = [](double d) { return (1.25 * d - 2.25) * d * d + 1; };
  const auto by_scale = to_vector(interpolate_bicubic_scale(x, {1.0, 4.1 / 8}, false));
  const auto by_size = to_vector(interpolate_bicubic(x, {1, 4}, false));
  REQUIRE(by_scale.size() == 4);
  REQUIRE(by_size.size() == 4);
  CHECK(std::abs(d_scale - 0.42682926829268286) < 1e-15);
  CHECK(std::abs(by_scale[1] - k1(d_scale)) < 1e-14);
  CHECK(std::abs(by_scale[1] - 0.6872888) < 1e-6);
  CHECK(std::abs(by_size[1] - 0.59375) < 1e-15);
  // Output 0 under the scale rule: src = 0.5 / 0.5125 - 0.5 = 0.4756..., taps -1..2 clamp to 0,0,1,2,
  // so tap 2 is at distance 1.5244 and weighs k2(1.5244) = ((-0.75 d + 3.75) d - 6) d + 3 < 0.
  const double d0 = 2 - (0.5 / 0.5125 - 0.5);
  CHECK(std::abs(by_scale[0] - (((-0.75 * d0 + 3.75) * d0 - 6) * d0 + 3)) < 1e-14);
}

TEST_CASE("op/interpolate_bilinear_antialias 8 -> 4 ramp (hand-computed)") {
  // Downscale by 2: support 2, triangle weights over 4 taps [1, 3, 3, 1] / 8 in the interior, so
  // output i = 2i + 0.5 on a ramp; at the borders the window is cut and renormalised:
  // i = 0 taps 0..2 weights [3, 3, 1]/7 -> 5/7; i = 3 taps 5..7 weights [1, 3, 3]/7 -> 44/7.
  const Tensor ramp = from_vector({0, 1, 2, 3, 4, 5, 6, 7}, {1, 1, 1, 8}, DType::f64);
  check_values(to_vector(interpolate_bilinear_antialias(ramp, {1, 4})), {5.0 / 7, 2.5, 4.5, 44.0 / 7}, 1e-14);
}

TEST_CASE("op/interpolate rejects bad arguments") {
  CHECK_THROWS_WITH_AS(interpolate_bilinear(zeros({2, 3, 4}), {2, 2}, false), doctest::Contains("interpolate_bilinear"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(interpolate_bicubic(zeros({1, 1, 4, 4}), {0, 2}, false), doctest::Contains("output size"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(interpolate_bicubic_scale(zeros({1, 1, 4, 4}), {0.1, 1.0}, false), doctest::Contains("empty output"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(interpolate_bilinear_scale(zeros({1, 1, 4, 4}), {-1.0, 1.0}, false), doctest::Contains("positive"), std::invalid_argument);
}

TEST_CASE("op/interpolate_bicubic reproduces the official ViT pos-embed resample (fixture)") {
  // MoGe/DINOv2 interpolate_pos_encoding: the 8x8 patch grid of pos_embed [1, 65, 64] (row 0 = CLS),
  // as [1, 64, 8, 8], bicubic with scale_factor ((4 + 0.1)/8, (7 + 0.1)/8) -> [1, 64, 4, 7], back to
  // [28, 64] rows, CLS row prepended unchanged. The official run does this in float32 (README); both
  // are f32 sums of 16 products of values ~0.02-1 with weights <= 1.2: they agree to a few u of the
  // values, ~1e-7, so 1e-6 is a tight test of the index rule (the size rule is off by ~1e-2).
  const auto weights = SafetensorsFile::open(vigt::test::shared_path("fixtures/official-micro/weights.safetensors").string());
  const auto io = SafetensorsFile::open(vigt::test::shared_path("fixtures/official-micro/io.safetensors").string());
  const Tensor pos = weights.get("model.encoder.cam_encoder.backbone.pos_embed");  // [1, 65, 64]
  const Tensor expected = io.get("vit/pos_embed_interp");                           // [29, 64]
  REQUIRE(pos.shape() == Shape{1, 65, 64});
  REQUIRE(expected.shape() == Shape{29, 64});
  const Tensor p32 = cast(pos, DType::f32);
  const Tensor grid = view::permute(view::reshape_view(view::narrow(p32, 1, 1, 64), {1, 8, 8, 64}), {0, 3, 1, 2});  // [1, 64, 8, 8], strided
  const Tensor resampled = interpolate_bicubic_scale(grid, {(4 + 0.1) / 8, (7 + 0.1) / 8}, false);  // [1, 64, 4, 7]
  REQUIRE(resampled.shape() == Shape{1, 64, 4, 7});
  const Tensor rows = contiguous_copy(view::permute(resampled, {0, 2, 3, 1}));  // [1, 4, 7, 64]
  const auto got = to_vector(rows), want = to_vector(expected), cls = to_vector(view::select(p32, 1, 0));
  double worst = 0;
  for (size_t i = 0; i < 64; ++i) worst = std::max(worst, std::abs(want[i] - cls[i]));
  for (size_t i = 0; i < got.size(); ++i) worst = std::max(worst, std::abs(want[64 + i] - got[i]));
  MESSAGE("pos-embed resample: max |diff| vs official = " << worst);
  CHECK(worst <= 1e-6);
  // The size rule (what a reimplementation that passes size=(4, 7) gets) is measurably different.
  const auto by_size = to_vector(contiguous_copy(view::permute(interpolate_bicubic(grid, {4, 7}, false), {0, 2, 3, 1})));
  double size_diff = 0;
  for (size_t i = 0; i < by_size.size(); ++i) size_diff = std::max(size_diff, std::abs(want[64 + i] - by_size[i]));
  MESSAGE("size rule instead: max |diff| = " << size_diff);
  CHECK(size_diff > 1e-4);
}

TEST_CASE("op/interpolate forward and backward are the same at any thread count") {
  // Backward scatters several outputs into one input pixel; each plane is owned by one thread and
  // walked in a fixed order, so the result must be bitwise independent of the thread count.
  Tensor x = uniform({2, 6, 24, 20}, -1, 1, DType::f32).set_requires_grad();
  auto run = [&](int threads) {
    const int before = omp_get_max_threads();
    omp_set_num_threads(threads);
    std::vector<std::vector<double>> r;
    for (int cubic = 0; cubic < 2; ++cubic) {
      x.set_grad(Tensor());
      Tensor y = cubic ? interpolate_bicubic_scale(x, {1.7, 2.3}, false) : interpolate_bilinear(x, {37, 50}, true);
      Generator gen(11);
      backward(y, uniform(y.shape(), -1, 1, DType::f32, gen));
      r.push_back(to_vector(y));
      r.push_back(to_vector(x.grad()));
    }
    omp_set_num_threads(before);
    return r;
  };
  CHECK(run(1) == run(3));
}
