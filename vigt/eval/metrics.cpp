#include "vigt/eval/metrics.h"

#include <nanoflann.hpp>

#include <algorithm>
#include <cmath>
#include <memory>
#include <stdexcept>

namespace vigt::eval {

namespace {

// The rays AbsRel and its depth bias score: finite values and a range of at least min_range.
bool scored_ray(double pred, double gt, double min_range) { return std::isfinite(gt) && std::isfinite(pred) && gt >= min_range; }

}  // namespace

double abs_rel(const float* pred, const float* gt, int64_t n, double min_range, int64_t* used) {
  double sum = 0;
  int64_t k = 0;
  for (int64_t i = 0; i < n; ++i) {
    const double g = gt[i], p = pred[i];
    if (!scored_ray(p, g, min_range)) continue;
    sum += std::abs(p - g) / g;
    ++k;
  }
  if (used) *used = k;
  return k ? sum / double(k) : kNaN;
}

DepthBias depth_bias(const float* pred, const float* gt, int64_t n, double min_range) {
  int64_t k = 0, short_rays = 0, long_rays = 0;
  for (int64_t i = 0; i < n; ++i) {
    const double g = gt[i], p = pred[i];
    if (!scored_ray(p, g, min_range)) continue;
    short_rays += p < 0.8 * g;
    long_rays += p > 1.2 * g;
    ++k;
  }
  DepthBias b;
  if (k) b.short_fraction = double(short_rays) / double(k), b.long_fraction = double(long_rays) / double(k);
  return b;
}

namespace {

struct Cloud {
  std::vector<double> xyz;  // [n, 3]
  size_t kdtree_get_point_count() const { return xyz.size() / 3; }
  double kdtree_get_pt(size_t i, size_t d) const { return xyz[3 * i + d]; }
  template <class Box> bool kdtree_get_bbox(Box&) const { return false; }
};
using Tree = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<double, Cloud, double>, Cloud, 3>;

// Mean over `queries` of the distance to the nearest point of `tree`. Each query is independent and
// the sum runs in index order afterwards, so the result does not depend on the thread count.
double mean_nearest(const Tree& tree, const float* queries, int64_t n) {
  std::vector<double> d(static_cast<size_t>(n));
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < n; ++i) {
    const double q[3] = {queries[3 * i], queries[3 * i + 1], queries[3 * i + 2]};
    uint32_t idx = 0;  // nanoflann 1.4 default index type
    double dist2 = 0;
    tree.knnSearch(q, 1, &idx, &dist2);
    d[size_t(i)] = std::sqrt(dist2);  // nanoflann's L2 adaptor returns squared distances
  }
  double s = 0;
  for (double v : d) s += v;
  return s / double(n);
}

}  // namespace

ChamferResult chamfer_distance(const float* pred, int64_t np, const float* gt, int64_t ng) {
  ChamferResult r;
  if (np <= 0 || ng <= 0) return r;
  Cloud cp, cg;
  cp.xyz.assign(pred, pred + 3 * np);
  cg.xyz.assign(gt, gt + 3 * ng);
  Tree tp(3, cp, nanoflann::KDTreeSingleIndexAdaptorParams(10));
  Tree tg(3, cg, nanoflann::KDTreeSingleIndexAdaptorParams(10));
  tp.buildIndex();
  tg.buildIndex();
  r.accuracy = mean_nearest(tg, pred, np);
  r.completeness = mean_nearest(tp, gt, ng);
  r.chamfer = 0.5 * (r.accuracy + r.completeness);
  return r;
}

double VoxelCounts::iou() const {
  const int64_t u = tp + fp + fn;
  return u ? double(tp) / double(u) : kNaN;
}

double VoxelCounts::f1() const {
  const int64_t d = 2 * tp + fp + fn;
  return d ? 2.0 * double(tp) / double(d) : kNaN;
}

VoxelCounts voxel_counts(const uint8_t* pred, const uint8_t* gt, const uint8_t* mask, int64_t n) {
  VoxelCounts c;
  for (int64_t i = 0; i < n; ++i) {
    if (mask && !mask[i]) continue;
    const bool p = pred[i] != 0, g = gt[i] != 0;
    if (p && g) ++c.tp;
    else if (p) ++c.fp;
    else if (g) ++c.fn;
    else ++c.tn;
  }
  return c;
}

std::vector<uint8_t> occupied_from_semantics(const std::vector<uint8_t>& semantics) {
  std::vector<uint8_t> o(semantics.size());
  for (size_t i = 0; i < semantics.size(); ++i) o[i] = semantics[i] != kFreeLabel;
  return o;
}

bool is_ground_class(uint8_t label) { return label >= 11 && label <= 14; }

std::vector<float> ground_height_from_semantics(const std::vector<uint8_t>& semantics, const VoxelGrid& g, float fallback) {
  if (int64_t(semantics.size()) != g.size()) throw std::invalid_argument("ground_height_from_semantics: semantics size does not match the grid");
  std::vector<float> h(size_t(g.nx * g.ny), fallback);
  for (int64_t i = 0; i < g.nx; ++i)
    for (int64_t j = 0; j < g.ny; ++j)
      for (int64_t k = g.nz - 1; k >= 0; --k)
        if (is_ground_class(semantics[size_t(g.index(i, j, k))])) {
          h[size_t(i * g.ny + j)] = float(g.origin[2] + (double(k) + 0.5) * g.voxel);
          break;
        }
  return h;
}

std::vector<uint8_t> non_ground_voxels(const std::vector<uint8_t>& semantics, const std::vector<float>& gh,
                                       const VoxelGrid& g, double margin) {
  if (int64_t(semantics.size()) != g.size() || int64_t(gh.size()) != g.nx * g.ny)
    throw std::invalid_argument("non_ground_voxels: semantics or ground height size does not match the grid");
  std::vector<uint8_t> m(semantics.size());
  for (int64_t i = 0; i < g.nx; ++i)
    for (int64_t j = 0; j < g.ny; ++j)
      for (int64_t k = 0; k < g.nz; ++k) {
        const size_t v = size_t(g.index(i, j, k));
        const double zc = g.origin[2] + (double(k) + 0.5) * g.voxel;
        m[v] = !is_ground_class(semantics[v]) && zc >= double(gh[size_t(i * g.ny + j)]) + margin;
      }
  return m;
}

std::vector<uint8_t> object_rays(const float* points, int64_t n, const std::vector<float>& gh, const VoxelGrid& g,
                                 double margin) {
  if (int64_t(gh.size()) != g.nx * g.ny) throw std::invalid_argument("object_rays: ground height size does not match the grid");
  std::vector<uint8_t> m(size_t(n), 0);
  for (int64_t r = 0; r < n; ++r) {
    const int64_t i = int64_t(std::floor((points[3 * r] - g.origin[0]) / g.voxel));
    const int64_t j = int64_t(std::floor((points[3 * r + 1] - g.origin[1]) / g.voxel));
    if (i < 0 || j < 0 || i >= g.nx || j >= g.ny) continue;
    m[size_t(r)] = double(points[3 * r + 2]) >= double(gh[size_t(i * g.ny + j)]) + margin;
  }
  return m;
}

std::vector<double> average_rank(const std::vector<std::vector<double>>& table) {
  const size_t M = table.size();
  size_t C = 0;
  for (const auto& row : table) C = std::max(C, row.size());
  std::vector<double> sum(M, 0.0);
  std::vector<int64_t> cnt(M, 0);
  for (size_t c = 0; c < C; ++c)
    for (size_t m = 0; m < M; ++m) {
      if (c >= table[m].size() || !std::isfinite(table[m][c])) continue;
      int64_t better = 0;
      for (size_t o = 0; o < M; ++o)
        if (c < table[o].size() && std::isfinite(table[o][c]) && table[o][c] < table[m][c]) ++better;
      sum[m] += double(1 + better);
      ++cnt[m];
    }
  std::vector<double> out(M);
  for (size_t m = 0; m < M; ++m) out[m] = cnt[m] ? sum[m] / double(cnt[m]) : kNaN;
  return out;
}

}  // namespace vigt::eval
