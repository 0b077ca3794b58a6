// Renderer details: sample placement, the three depth formulas, early termination within its
// stated bound, batching independence, the ego box, extreme logits, voxels, the pinhole camera.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <vector>

#include "vigt/eval/render.h"

using namespace vigt::eval;

namespace {
LogitField constant_field(float logit, int64_t* calls = nullptr) {
  return [logit, calls](const float*, int64_t n, float* l) {
    if (calls) ++*calls;
    for (int64_t i = 0; i < n; ++i) l[i] = logit;
  };
}
// A smooth field: occupancy rising with x.
const LogitField ramp = [](const float* p, int64_t n, float* l) {
  for (int64_t i = 0; i < n; ++i) l[i] = 0.8f * (p[3 * i] - 12.0f) + 0.3f * std::sin(p[3 * i + 1]);
};
}  // namespace

TEST_CASE("render/constant alpha matches the closed form") {
  // A ray from (0, 5, 1) along +x: samples at t_k = (k + 1/2) 0.05 inside the ROI up to x = 40
  // (800 samples). With alpha = sigmoid(l) constant, w_k = a (1-a)^k, so
  //   normalized depth = sum t_k w_k / sum w_k,   eq3 = sum t_k w_k,   exit = eq3 + (1-a)^800 * 40.
  const float l = -3.0f;
  const double a = 1.0 / (1.0 + std::exp(-double(l)));
  double sw = 0, stw = 0, T = 1;
  for (int k = 0; k < 800; ++k) {
    const double t = (k + 0.5) * 0.05;
    sw += T * a, stw += T * a * t, T *= 1 - a;
  }
  const std::vector<float> o = {0, 5, 1}, d = {1, 0, 0};
  RayOptions opt;
  opt.stop_transmittance = 0;  // full march: compare with the exact sums
  opt.mode = DepthMode::normalized;
  RayResult r = render_rays(constant_field(l), o.data(), d.data(), 1, opt);
  CHECK(r.depth[0] == doctest::Approx(stw / sw).epsilon(1e-6));
  CHECK(r.opacity[0] == doctest::Approx(sw).epsilon(1e-6));
  CHECK(r.queries == 800);
  CHECK(r.t_exit[0] == doctest::Approx(40.0));
  opt.mode = DepthMode::unnormalized;
  CHECK(render_rays(constant_field(l), o.data(), d.data(), 1, opt).depth[0] == doctest::Approx(stw).epsilon(1e-6));
  opt.mode = DepthMode::background_at_exit;
  CHECK(render_rays(constant_field(l), o.data(), d.data(), 1, opt).depth[0] == doctest::Approx(stw + T * 40.0).epsilon(1e-6));
}

TEST_CASE("render/sample placement: midpoints from the origin, inside the ROI only") {
  // Origin at x = -50 (outside): t_in = 10 (x = -40); first midpoint >= 10 is 10.025; the last
  // midpoint < t_out = 90 is 89.975 -> k = 200 .. 1799, 1600 samples.
  std::vector<float> xs;
  const LogitField rec = [&xs](const float* p, int64_t n, float* l) {
    for (int64_t i = 0; i < n; ++i) xs.push_back(p[3 * i]), l[i] = -20.0f;
  };
  const std::vector<float> o = {-50, 5, 1}, d = {1, 0, 0};
  RayOptions opt;
  opt.stop_transmittance = 0;
  const RayResult r = render_rays(rec, o.data(), d.data(), 1, opt);
  REQUIRE(xs.size() == 1600);
  CHECK(xs.front() == doctest::Approx(-39.975).epsilon(1e-6));
  CHECK(xs.back() == doctest::Approx(39.975).epsilon(1e-6));
  // A ray that misses the ROI: no query, depth 0, exit 0.
  const std::vector<float> o2 = {0, 0, 10}, d2 = {1, 0, 0};
  const RayResult m = render_rays(rec, o2.data(), d2.data(), 1, opt);
  CHECK(m.queries == 0);
  CHECK(m.depth[0] == 0.0f);
  CHECK(r.depth[0] > 0);
}

TEST_CASE("render/early termination stays within its stated bound and saves work") {
  const std::vector<float> o = {-30, 3, 1, -30, -7, 0.2f, 0, 6, 4}, d = {1, 0.1f, 0, 1, 0.3f, -0.01f, 1, -0.05f, -0.05f};
  for (DepthMode mode : {DepthMode::normalized, DepthMode::unnormalized, DepthMode::background_at_exit}) {
    RayOptions full, fast;
    full.mode = fast.mode = mode;
    full.stop_transmittance = 0;
    fast.stop_transmittance = 1e-4;
    const RayResult a = render_rays(ramp, o.data(), d.data(), 3, full), b = render_rays(ramp, o.data(), d.data(), 3, fast);
    CHECK(b.queries < a.queries);
    for (int i = 0; i < 3; ++i) {
      // Bound of render.h: stop/(1-stop) * 57 m diagonal (normalized), stop * t_exit otherwise.
      const double bound = mode == DepthMode::normalized ? 1e-4 / (1 - 1e-4) * double(a.t_exit[size_t(i)]) : 1e-4 * double(a.t_exit[size_t(i)]);
      CAPTURE(i);
      CHECK(std::abs(double(a.depth[size_t(i)]) - double(b.depth[size_t(i)])) <= bound + 1e-5);  // + float32 rounding of depth
    }
  }
}

TEST_CASE("render/results do not depend on the batch size") {
  std::vector<float> o, d;
  for (int i = 0; i < 97; ++i) {
    o.insert(o.end(), {-5.0f + 0.1f * float(i), 2.0f + 0.05f * float(i), 1.5f});
    d.insert(d.end(), {std::cos(0.06f * float(i)), std::sin(0.06f * float(i)), -0.04f});
  }
  RayOptions a, b;
  a.chunk = 65536;
  b.chunk = 7;
  const RayResult ra = render_rays(ramp, o.data(), d.data(), 97, a), rb = render_rays(ramp, o.data(), d.data(), 97, b);
  CHECK(ra.depth == rb.depth);
  CHECK(ra.opacity == rb.opacity);
  // (the work differs: a smaller round wastes fewer samples past an early stop)
}

TEST_CASE("render/log-space compositing survives extreme logits, and the ego box is transparent") {
  // logit +-1e4: sigmoid saturates; the log-space weights stay finite (no 1 - alpha cancellation).
  const LogitField wall = [](const float* p, int64_t n, float* l) {
    for (int64_t i = 0; i < n; ++i) l[i] = p[3 * i] >= 5.0f ? 1e4f : -1e4f;
  };
  const std::vector<float> o = {0, 3, 1}, d = {1, 0, 0};
  const RayResult r = render_rays(wall, o.data(), d.data(), 1);
  CHECK(std::isfinite(r.depth[0]));
  CHECK(r.depth[0] == doctest::Approx(5.025));
  CHECK(r.queries <= 256);  // stops after the first round (256 samples), not at x = 40
  // Inside the ego box (x in (-1, 3.5), |y| < 1) occupancy is zeroed: a wall at x = 2 is invisible
  // from the origin, the ray passes to the wall at x = 5 behind it.
  const LogitField two = [](const float* p, int64_t n, float* l) {
    for (int64_t i = 0; i < n; ++i) l[i] = (p[3 * i] >= 2.0f && p[3 * i] < 2.5f) || p[3 * i] >= 5.0f ? 30.0f : -30.0f;
  };
  const std::vector<float> o0 = {0, 0, 1};
  CHECK(render_rays(two, o0.data(), d.data(), 1).depth[0] == doctest::Approx(5.025));
  RayOptions off;
  off.ego_box.enabled = false;
  CHECK(render_rays(two, o0.data(), d.data(), 1, off).depth[0] == doctest::Approx(2.025));
  const std::vector<float> zero = {0, 0, 0};
  CHECK_THROWS_AS(render_rays(two, o0.data(), zero.data(), 1), std::invalid_argument);
}

TEST_CASE("render/voxels: max of seeded points, threshold, early exit, mask, determinism") {
  VoxelOptions opt;
  opt.grid.nx = 10, opt.grid.ny = 10, opt.grid.nz = 4;
  opt.grid.origin = {10, 10, 0};  // away from the ego box
  // Occupied where x >= 12.1: voxels with i >= 6 entirely, i = 5 ([12.0, 12.4]) partly: occupied iff
  // one of its 8 points has x >= 12.1 (probability 1 - 0.25^8 each, decided by the seeded points).
  int64_t calls = 0;
  const LogitField half = [&calls](const float* p, int64_t n, float* l) {
    ++calls;
    for (int64_t i = 0; i < n; ++i) l[i] = p[3 * i] >= 12.1f ? 5.0f : -5.0f;
  };
  const VoxelResult a = render_voxels(half, opt);
  for (int64_t i = 0; i < 10; ++i)
    for (int64_t j = 0; j < 10; ++j)
      for (int64_t k = 0; k < 4; ++k) {
        const int64_t v = opt.grid.index(i, j, k);
        if (i >= 6) CHECK(a.occupied[size_t(v)] == 1);
        if (i < 5) CHECK(a.occupied[size_t(v)] == 0);
        if (i == 5) {
          bool any = false;
          for (int q = 0; q < 8; ++q) any = any || float(10 + (5 + voxel_point_offset(0, v, q)[0]) * 0.4) >= 12.1f;
          CHECK(a.occupied[size_t(v)] == any);
        }
      }
  // Early exit: occupied voxels (i >= 6: 160) take 1 query, free ones (i < 5: 200) take 8.
  CHECK(a.queries < 160 + 200 * 8 + 40 * 8 + 1);
  CHECK(a.queries >= 160 + 200 * 8 + 40);
  // Seeded: same seed, same bits; only-mask leaves the rest 0 and unevaluated.
  CHECK(render_voxels(half, opt).occupied == a.occupied);
  std::vector<uint8_t> only(size_t(opt.grid.size()), 0);
  only[size_t(opt.grid.index(9, 9, 3))] = 1;
  const VoxelResult m = render_voxels(half, opt, only.data());
  CHECK(m.evaluated_voxels == 1);
  CHECK(m.queries == 1);
  CHECK(std::count(m.occupied.begin(), m.occupied.end(), 1) == 1);
  // Threshold compares logits: probability 0.5 exactly (logit 0) is occupied at 0.5, not at 0.6.
  CHECK(render_voxels(constant_field(0.0f), opt, only.data()).occupied[size_t(opt.grid.index(9, 9, 3))] == 1);
  opt.threshold = 0.6;
  CHECK(render_voxels(constant_field(0.0f), opt, only.data()).occupied[size_t(opt.grid.index(9, 9, 3))] == 0);
  // Offsets lie in [0, 1)^3.
  for (int q = 0; q < 8; ++q)
    for (double u : voxel_point_offset(7, 12345, q)) CHECK((u >= 0.0 && u < 1.0));
}

TEST_CASE("render/pinhole camera: the release's normalised intrinsics and lookat") {
  const auto cam = PinholeCamera::look_at({-4, 0, 10}, {12, 0, 0}, 90.0, 4, 2);
  std::vector<float> o, d;
  cam.rays(o, d);
  REQUIRE(d.size() == 4 * 2 * 3);
  // The image centre lies between the 4 central pixels; their mean direction is the view axis.
  double axis[3] = {16, 0, -10};
  const double n = std::sqrt(16.0 * 16 + 100);
  double mean[3] = {0, 0, 0};
  for (int p : {1, 2, 5, 6})
    for (int a = 0; a < 3; ++a) mean[a] += d[size_t(3 * p + a)] / 4;
  const double mn = std::sqrt(mean[0] * mean[0] + mean[1] * mean[1] + mean[2] * mean[2]);
  for (int a = 0; a < 3; ++a) CHECK(mean[a] / mn == doctest::Approx(axis[a] / n).epsilon(1e-6));
  // Pixel (u = 3, v = 0) looks right (ego -y) and up; OpenCV x right, y down.
  CHECK(d[size_t(3 * 3 + 1)] < 0);
  CHECK(d[size_t(3 * 3 + 2)] > d[size_t(3 * 7 + 2)]);
  CHECK(o[0] == -4.0f);
  // Image render: occupied floor below z = 0 appears in turbo colours, the sky stays black.
  const LogitField floor = [](const float* p, int64_t k, float* l) {
    for (int64_t i = 0; i < k; ++i) l[i] = p[3 * i + 2] <= 0.0f ? 30.0f : -30.0f;
  };
  const auto up = PinholeCamera::look_at({0, 5, 1.5}, {10, 5, 2.5}, 60.0, 8, 8);
  const ImageResult img = render_occupancy_image(floor, up, Roi{});
  const auto c0 = turbo((0.0 - -1.0) / 3.5);  // the floor's top samples lie just below z = 0
  CHECK(img.rgb[0] < 1e-9f);                     // top-left pixel: sky, black (free space has alpha 9e-14)
  const size_t bottom = size_t(3 * (7 * 8 + 4));
  CHECK(img.rgb[bottom] == doctest::Approx(c0[0]).epsilon(0.02));
}
