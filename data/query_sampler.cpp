#include "data/query_sampler.h"

#include <cmath>
#include <limits>
#include <vector>

#include "data/data_error.h"
#include "tensor/random.h"

namespace vigt::data {

double ray_exit_distance(const std::array<double, 3>& o, const std::array<double, 3>& u, const std::array<double, 3>& lo,
                         const std::array<double, 3>& hi) {
  double t_out = std::numeric_limits<double>::infinity();
  for (int a = 0; a < 3; ++a) {
    if (u[a] > 0) t_out = std::min(t_out, (hi[a] - o[a]) / u[a]);
    else if (u[a] < 0) t_out = std::min(t_out, (lo[a] - o[a]) / u[a]);
  }
  return std::max(0.0, t_out);
}

QuerySet sample_queries(const Tensor& points, const Tensor& origins, const QuerySamplerConfig& cfg, uint64_t seed,
                        uint64_t sample_id, const std::string& what) {
  if (points.dim() != 2 || points.size(1) != 3 || origins.shape() != points.shape() || points.dtype() != DType::f32 || origins.dtype() != DType::f32)
    throw DataError(what, "query sampler needs f32 points and origins of shape [P, 3], got " + shape_str(points.shape()) + " and " + shape_str(origins.shape()));
  if (cfg.positives < 0 || cfg.negatives < 0 || cfg.bins < 1 || cfg.tau <= 0 || cfg.symmetric_fraction < 0 || cfg.symmetric_fraction > 1)
    throw DataError(what, "invalid query sampler settings");
  const Tensor p = contiguous_copy(points), o = contiguous_copy(origins);
  const float* pp = p.data<float>();
  const float* op = o.data<float>();
  const int64_t P = p.size(0);

  struct Ray { std::array<double, 3> o, u; double d, t_out; int64_t index; };
  std::vector<Ray> inside, any;  // returns inside the ROI; every ray with free space in the ROI
  for (int64_t i = 0; i < P; ++i) {
    Ray r;
    r.index = i;
    double d2 = 0;
    for (int a = 0; a < 3; ++a) {
      r.o[a] = op[3 * i + a];
      r.u[a] = double(pp[3 * i + a]) - r.o[a];
      d2 += r.u[a] * r.u[a];
    }
    r.d = std::sqrt(d2);
    if (!(r.d > 0) || !std::isfinite(r.d)) continue;
    for (int a = 0; a < 3; ++a) r.u[a] /= r.d;
    bool origin_inside = true;
    for (int a = 0; a < 3; ++a) origin_inside = origin_inside && r.o[a] > cfg.roi_min[a] && r.o[a] < cfg.roi_max[a];
    if (!origin_inside) continue;
    r.t_out = ray_exit_distance(r.o, r.u, cfg.roi_min, cfg.roi_max);
    if (r.d < r.t_out) inside.push_back(r);
    if (r.d < r.t_out || cfg.negatives_from_outside_returns) any.push_back(r);
  }
  const int64_t n_sym = int64_t(std::llround(double(cfg.negatives) * cfg.symmetric_fraction));
  const int64_t n_strat = cfg.negatives - n_sym;
  if ((cfg.positives > 0 || n_sym > 0) && inside.empty())
    throw DataError(what, "no LiDAR return inside the ROI, so no positive or near-surface query can be made (" + std::to_string(P) + " points)");
  if (n_strat > 0 && any.empty()) throw DataError(what, "no LiDAR ray crosses the ROI");

  const int64_t N = cfg.positives + n_strat + n_sym;
  QuerySet q;
  q.points = empty({N, 3});
  q.labels = empty({N});
  q.kind = empty({N}, DType::u8);
  q.ray = empty({N}, DType::i64);
  float* qp = q.points.data<float>();
  float* ql = q.labels.data<float>();
  uint8_t* qk = q.kind.data<uint8_t>();
  int64_t* qr = q.ray.data<int64_t>();
  // One Philox stream per (seed, sample): query j uses counters of its own, so nothing depends on
  // the order threads would run in.
  Generator gen(seed ^ (0x9E3779B97F4A7C15ull * (sample_id + 1)));
  auto pick = [&](const std::vector<Ray>& rays) -> const Ray& { return rays[size_t(gen.next_u64() % rays.size())]; };
  auto emit = [&](int64_t j, const Ray& r, double t, float label, uint8_t kind) {
    for (int a = 0; a < 3; ++a) qp[3 * j + a] = float(r.o[a] + t * r.u[a]);
    ql[j] = label;
    qk[j] = kind;
    qr[j] = r.index;
  };
  int64_t j = 0;
  for (int64_t i = 0; i < cfg.positives; ++i, ++j) {
    const Ray& r = pick(inside);
    const double hi = std::min(r.d + cfg.tau, r.t_out);
    emit(j, r, r.d + gen.next_double() * (hi - r.d), 1.0f, 0);
  }
  // Stratified: K consecutive queries share a ray, one per bin.
  const Ray* ray = nullptr;
  for (int64_t i = 0; i < n_strat; ++i, ++j) {
    const int64_t k = i % cfg.bins;
    if (k == 0) ray = &pick(any);
    const double seg = std::min(ray->d, ray->t_out);
    emit(j, *ray, (double(k) + gen.next_double()) * seg / double(cfg.bins), 0.0f, 1);
  }
  for (int64_t i = 0; i < n_sym; ++i, ++j) {
    const Ray& r = pick(inside);
    const double lo = std::max(0.0, r.d - cfg.tau);
    emit(j, r, lo + gen.next_double() * (r.d - lo), 0.0f, 2);
  }
  return q;
}

}  // namespace vigt::data
