// The LiDAR-ray query sampler: counts and ratios, where each kind of query lies along its ray,
// ROI clipping, determinism, and the error when nothing can be sampled.
#include <doctest/doctest.h>

#include <cmath>

#include "data/data_error.h"
#include "data/frame.h"
#include "data/query_sampler.h"
#include "tests/shared_path.h"

using namespace vigt;
using namespace vigt::data;

namespace {
double dist(const float* a, const float* b) {
  double s = 0;
  for (int i = 0; i < 3; ++i) s += (double(a[i]) - double(b[i])) * (double(a[i]) - double(b[i]));
  return std::sqrt(s);
}
}  // namespace

TEST_CASE("query sampler/real frame: counts, ratios and positions along each ray") {
  LoadOptions opt;
  opt.load_images = false;
  Frame f = load_frame(test::shared_path("data/nuscenes-sample"), opt);
  QuerySamplerConfig cfg;  // 2048 positives, 2048 negatives = 1638 stratified + 410 symmetric
  QuerySet q = sample_queries(f.points, f.ray_origins, cfg, 7, 0, "sample");
  REQUIRE(q.points.shape() == Shape{4096, 3});
  const float* qp = q.points.data<float>();
  const float* pts = f.points.data<float>();
  const float* org = f.ray_origins.data<float>();
  const uint8_t* kind = q.kind.data<uint8_t>();
  const float* lab = q.labels.data<float>();
  const int64_t* ray = q.ray.data<int64_t>();
  int64_t counts[3] = {0, 0, 0};
  // float32 storage of points ~40 m away: ~4e-6 m of rounding per coordinate.
  const double slack = 1e-4;
  for (int64_t j = 0; j < 4096; ++j) {
    counts[kind[j]]++;
    const float* o = org + 3 * ray[j];
    const double d = dist(pts + 3 * ray[j], o), t = dist(qp + 3 * j, o);
    // The query lies on its ray: o, the query and the return are collinear.
    double cross = 0;
    for (int a = 0; a < 3; ++a) {
      const int b = (a + 1) % 3, c = (a + 2) % 3;
      const double ua = qp[3 * j + b] - o[b], ub = pts[3 * ray[j] + c] - o[c], va = qp[3 * j + c] - o[c], vb = pts[3 * ray[j] + b] - o[b];
      cross = std::max(cross, std::abs(ua * ub - va * vb));
    }
    CHECK(cross <= 1e-3 * (d + 1) * (d + 1));
    for (int a = 0; a < 3; ++a) {
      CHECK(qp[3 * j + a] >= cfg.roi_min[a] - slack);
      CHECK(qp[3 * j + a] <= cfg.roi_max[a] + slack);
    }
    if (kind[j] == 0) {
      CHECK(lab[j] == 1.0f);
      CHECK(t >= d - slack);
      CHECK(t <= d + cfg.tau + slack);
    } else if (kind[j] == 2) {
      CHECK(lab[j] == 0.0f);
      CHECK(t >= d - cfg.tau - slack);
      CHECK(t <= d + slack);
    } else {
      CHECK(lab[j] == 0.0f);
      CHECK(t <= d + slack);
    }
  }
  CHECK(counts[0] == 2048);
  CHECK(counts[1] == 1638);
  CHECK(counts[2] == 410);
  // Stratified queries come in groups of K on one ray, the k-th in the k-th fifth of the segment.
  for (int64_t g = 2048; g + 5 <= 2048 + 1635; g += 5) {
    const float* o = org + 3 * ray[g];
    const float* p = pts + 3 * ray[g];
    const double d = dist(p, o);
    const std::array<double, 3> od{o[0], o[1], o[2]}, u{(p[0] - o[0]) / d, (p[1] - o[1]) / d, (p[2] - o[2]) / d};
    const double seg = std::min(d, ray_exit_distance(od, u, cfg.roi_min, cfg.roi_max));  // clipped at the ROI
    for (int64_t k = 0; k < 5; ++k) {
      REQUIRE(ray[g + k] == ray[g]);
      const double t = dist(qp + 3 * (g + k), o);
      CHECK(t >= double(k) * seg / 5 - slack);
      CHECK(t <= double(k + 1) * seg / 5 + slack);
    }
  }
}

TEST_CASE("query sampler/deterministic per (seed, sample)") {
  Tensor pts = from_vector({10, 0, 0.5, 0, 12, 1, -20, 3, 0}, {3, 3});
  Tensor org = from_vector({0, 0, 1.8, 0, 0, 1.8, 0, 0, 1.8}, {3, 3});
  QuerySamplerConfig cfg;
  cfg.positives = cfg.negatives = 100;
  auto a = sample_queries(pts, org, cfg, 1, 5, "t"), b = sample_queries(pts, org, cfg, 1, 5, "t");
  CHECK(to_vector(a.points) == to_vector(b.points));
  CHECK(to_vector(a.points) != to_vector(sample_queries(pts, org, cfg, 1, 6, "t").points));
  CHECK(to_vector(a.points) != to_vector(sample_queries(pts, org, cfg, 2, 5, "t").points));
}

TEST_CASE("query sampler/a return beyond the ROI gives negatives only, inside the ROI") {
  // One ray straight up-and-forward leaving through the 5.4 m ceiling at x = 18 m, return at 60 m.
  Tensor pts = from_vector({60, 0, 1 + 60.0 * 4.4 / 18.0}, {1, 3});
  Tensor org = from_vector({0, 0, 1}, {1, 3});
  QuerySamplerConfig cfg;
  cfg.positives = 0;
  cfg.negatives = 50;
  cfg.symmetric_fraction = 0;
  QuerySet q = sample_queries(pts, org, cfg, 3, 0, "t");
  const auto v = to_vector(q.points);
  for (size_t j = 0; j < v.size(); j += 3) {
    CHECK(v[j + 2] <= 5.4 + 1e-5);
    CHECK(v[j] <= 18.0 + 1e-4);
  }
  CHECK(to_vector(q.labels) == std::vector<double>(50, 0.0));
  cfg.positives = 10;
  CHECK_THROWS_WITH_AS(sample_queries(pts, org, cfg, 3, 0, "scene_0007"), doctest::Contains("scene_0007: no LiDAR return inside the ROI"), DataError);
  cfg.negatives_from_outside_returns = false;
  cfg.positives = 0;
  CHECK_THROWS_AS(sample_queries(pts, org, cfg, 3, 0, "t"), DataError);
}

TEST_CASE("query sampler/slab exit distance") {
  CHECK(ray_exit_distance({0, 0, 1}, {1, 0, 0}, {-40, -40, -1}, {40, 40, 5.4}) == doctest::Approx(40));
  CHECK(ray_exit_distance({0, 0, 1}, {0, 0, 1}, {-40, -40, -1}, {40, 40, 5.4}) == doctest::Approx(4.4));
  const double s = std::sqrt(0.5);
  CHECK(ray_exit_distance({0, 0, 0}, {-s, s, 0}, {-40, -40, -1}, {40, 40, 5.4}) == doctest::Approx(40 / s));
}
