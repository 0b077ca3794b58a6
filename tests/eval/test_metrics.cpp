// Hand-computed metric values (label `metrics`) and the plane-depth acceptance test.
#include <doctest/doctest.h>

#include <cmath>
#include <vector>

#include "vigt/eval/metrics.h"
#include "vigt/eval/render.h"

using namespace vigt::eval;

TEST_CASE("metrics/chamfer: hand-made point sets") {
  // P = {(0,0,0), (1,0,0)}, G = {(0,0,0), (0,2,0), (3,0,0)}.
  //   accuracy     = (0 + 1) / 2                       = 0.5      (p1's nearest: (0,0,0) at 1)
  //   completeness = (0 + 2 + 2) / 3                   = 4/3      ((0,2,0): |(1,-2,0)| = sqrt5 > 2 = to p0;
  //                                                                 (3,0,0): 2 to p1)
  //   chamfer      = (0.5 + 4/3) / 2                   = 11/12
  const std::vector<float> P = {0, 0, 0, 1, 0, 0}, G = {0, 0, 0, 0, 2, 0, 3, 0, 0};
  const ChamferResult r = chamfer_distance(P.data(), 2, G.data(), 3);
  CHECK(r.accuracy == doctest::Approx(0.5).epsilon(1e-12));
  CHECK(r.completeness == doctest::Approx(4.0 / 3.0).epsilon(1e-12));
  CHECK(r.chamfer == doctest::Approx(11.0 / 12.0).epsilon(1e-12));
  // Unsquared: a single pair 3-4-5 apart gives 5, not 25.
  const std::vector<float> a = {0, 0, 0}, b = {3, 4, 0};
  CHECK(chamfer_distance(a.data(), 1, b.data(), 1).chamfer == doctest::Approx(5.0));
  CHECK(std::isnan(chamfer_distance(a.data(), 0, b.data(), 1).chamfer));
}

TEST_CASE("metrics/absrel: hand-made ranges") {
  // |11-10|/10 = 0.1, |18-20|/20 = 0.1, |5-5|/5 = 0; the 0.5 m ray is below min_range 1 and skipped.
  const std::vector<float> pred = {11, 18, 5, 3}, gt = {10, 20, 5, 0.5f};
  int64_t used = 0;
  CHECK(abs_rel(pred.data(), gt.data(), 4, 1.0, &used) == doctest::Approx(0.2 / 3.0).epsilon(1e-7));
  CHECK(used == 3);
}

TEST_CASE("metrics/depth bias: the fractions of rays rendered short and long") {
  // 7 < 0.8 x 10 (short), 8.5 and 11.5 inside the band, 13 > 1.2 x 10 (long), 0.1 at a 0.5 m range skipped,
  // NaN skipped: 1 short and 1 long of 4 scored.
  const std::vector<float> pred = {7, 8.5f, 11.5f, 13, 0.1f, NAN}, gt = {10, 10, 10, 10, 0.5f, 10};
  const DepthBias b = depth_bias(pred.data(), gt.data(), 6, 1.0);
  CHECK(b.short_fraction == doctest::Approx(0.25));
  CHECK(b.long_fraction == doctest::Approx(0.25));
  CHECK(std::isnan(depth_bias(pred.data(), gt.data(), 0).short_fraction));
}

TEST_CASE("metrics/voxels: F1 and IoU of hand-made grids inside a mask") {
  //          v0 v1 v2 v3 v4 v5 v6
  // pred      1  1  0  1  0  1  1
  // gt        1  0  1  1  0  0  1
  // mask      1  1  1  1  1  0  0     -> TP 2 (v0, v3), FP 1 (v1), FN 1 (v2), TN 1 (v4); v5, v6 unscored
  const std::vector<uint8_t> pred = {1, 1, 0, 1, 0, 1, 1}, gt = {1, 0, 1, 1, 0, 0, 1}, mask = {1, 1, 1, 1, 1, 0, 0};
  const VoxelCounts c = voxel_counts(pred.data(), gt.data(), mask.data(), 7);
  CHECK(c.tp == 2);
  CHECK(c.fp == 1);
  CHECK(c.fn == 1);
  CHECK(c.tn == 1);
  CHECK(c.iou() == doctest::Approx(0.5));        // 2 / (2 + 1 + 1)
  CHECK(c.f1() == doctest::Approx(2.0 / 3.0));   // 4 / (4 + 1 + 1)
  // Per-frame mean vs pooled: frame B has TP 1, FP 0, FN 3 -> IoU 0.25; pooled IoU = 3 / 8.
  const std::vector<uint8_t> pb = {1, 0, 0, 0}, gb = {1, 1, 1, 1};
  VoxelCounts b = voxel_counts(pb.data(), gb.data(), nullptr, 4);
  CHECK(b.iou() == doctest::Approx(0.25));
  RunningMean m;
  m.add(c.iou());
  m.add(b.iou());
  CHECK(m.mean() == doctest::Approx(0.375));
  VoxelCounts pooled = c;
  pooled += b;
  CHECK(pooled.iou() == doctest::Approx(3.0 / 8.0));
  CHECK(pooled.f1() == doctest::Approx(6.0 / 11.0));  // TP 3, FP 1, FN 4
}

TEST_CASE("metrics/non-ground subset and object rays") {
  VoxelGrid g;
  g.nx = 1, g.ny = 1, g.nz = 16;
  std::vector<uint8_t> sem(16, kFreeLabel);
  sem[2] = 11;  // road at z in [-0.2, 0.2]
  sem[3] = 4;   // car at [0.2, 0.6]: centre 0.4 < 0 + 0.6 -> counted as ground level
  sem[4] = 4;   // car at [0.6, 1.0]: centre 0.8 -> non-ground
  const std::vector<float> gh = {0.0f};
  const auto ng = non_ground_voxels(sem, gh, g, 0.6);
  CHECK(ng[2] == 0);
  CHECK(ng[3] == 0);
  CHECK(ng[4] == 1);
  CHECK(ng[15] == 1);  // free sky voxels above the margin belong to the subset (false positives count)
  const auto h = ground_height_from_semantics(sem, g);
  CHECK(h[0] == doctest::Approx(0.0));  // centre of the road voxel
  const std::vector<float> pts = {-39.9f, -39.9f, 0.59f, -39.9f, -39.9f, 0.61f, 100, 0, 1};
  const auto obj = object_rays(pts.data(), 3, gh, g, 0.6);
  CHECK(obj == std::vector<uint8_t>{0, 1, 0});
}

TEST_CASE("metrics/average rank reproduces the paper's Table 2") {
  // Depth-map ("D") rows of Table 2: NuScenes, AV2, Waymo, ONCE, NuPlan x (AbsRel, CD).
  const std::vector<std::vector<double>> t = {
      {0.195, 4.019, 0.164, 3.724, 0.084, 2.381, 0.450, 6.230, 0.167, 3.696},  // VGGT      3.9
      {0.250, 4.466, 0.230, 3.906, 0.152, 3.534, 0.515, 6.124, 0.236, 4.590},  // DUSt3R    6.9
      {0.191, 4.583, 0.190, 4.752, 0.120, 2.949, 0.498, 8.402, 0.181, 4.826},  // MASt3R    6.4
      {0.217, 3.945, 0.201, 4.013, 0.127, 3.037, 0.390, 5.039, 0.182, 3.443},  // MonST3R   4.8
      {0.173, 3.931, 0.162, 3.992, 0.083, 2.629, 0.465, 7.190, 0.163, 4.331},  // Stream3R  4
      {0.189, 4.062, 0.194, 3.681, 0.101, 2.478, 0.447, 5.970, 0.156, 3.000},  // Cut3R     3.5
      {0.289, 5.606, 0.174, 4.488, 0.383, 5.426, 0.403, 5.360, 0.265, 4.300},  // DA3       6.4
      {0.245, 3.637, 0.316, 10.864, 0.526, 8.442, 0.298, 7.490, 0.332, 5.295}, // RenderOcc 7.3
      {0.068, 1.807, 0.131, 2.965, 0.121, 2.431, 0.169, 5.821, 0.118, 3.298},  // Ours      1.8
  };
  const std::vector<double> expected = {3.9, 6.9, 6.4, 4.8, 4.0, 3.5, 6.4, 7.3, 1.8};
  const auto r = average_rank(t);
  REQUIRE(r.size() == expected.size());
  for (size_t m = 0; m < r.size(); ++m) CHECK(r[m] == doctest::Approx(expected[m]).epsilon(1e-9));
  // Ties share the best rank; a missing cell is skipped for that method only.
  const auto tie = average_rank({{1.0, NAN}, {1.0, 2.0}, {3.0, 1.0}});
  CHECK(tie[0] == doctest::Approx(1.0));
  CHECK(tie[1] == doctest::Approx(1.5));  // ranks 1 and 2
  CHECK(tie[2] == doctest::Approx(2.0));  // ranks 3 and 1
}

TEST_CASE("metrics/plane at x = 10 m renders depth 10 m within one step") {
  // Occupied for x >= 10, free before: the first sample midpoint past 10 m stops the ray.
  const LogitField plane = [](const float* p, int64_t n, float* l) {
    for (int64_t i = 0; i < n; ++i) l[i] = p[3 * i] >= 10.0f ? 30.0f : -30.0f;
  };
  // Along +x from the origin, and obliquely (depth = 10 / cos along the ray); origins outside the
  // ego box so no sample is zeroed.
  const std::vector<float> o = {0, 5, 1, 0, 5, 1, 0, -5, 0.5f};
  const double a = 0.3;  // radians in the x-y plane
  const std::vector<float> d = {1, 0, 0, float(std::cos(a)), float(std::sin(a)), 0, 2, 0, 0.1f};
  for (DepthMode mode : {DepthMode::normalized, DepthMode::unnormalized, DepthMode::background_at_exit}) {
    RayOptions opt;
    opt.mode = mode;
    const RayResult r = render_rays(plane, o.data(), d.data(), 3, opt);
    const double expect[3] = {10.0, 10.0 / std::cos(a), 10.0 * std::sqrt(4.0 + 0.01) / 2.0};
    for (int i = 0; i < 3; ++i) {
      CAPTURE(depth_mode_name(mode));
      CAPTURE(i);
      CHECK(std::abs(r.depth[size_t(i)] - expect[i]) <= 0.05);
      CHECK(r.depth[size_t(i)] >= expect[i] - 1e-4);  // midpoints past the surface: never short
      CHECK(r.opacity[size_t(i)] == doctest::Approx(1.0).epsilon(1e-9));
    }
  }
}
