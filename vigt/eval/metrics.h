#pragma once
// The paper's metrics (domain.md 2): AbsRel along LiDAR rays, Chamfer distance, binary-voxel F1 /
// IoU inside mask_camera (per frame and pooled), their non-ground / object-ray variants, and the
// average rank over a results table. Inputs are plain arrays, so the same code scores the model,
// the oracle and hand-made sets.
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "vigt/eval/render.h"

namespace vigt::eval {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Mean over rays of |pred - gt| / gt. pred, gt: [n] ranges in metres along the same rays; rays with
// gt < min_range (division blow-ups, domain.md 2.1) or a non-finite value are skipped; `used` gets
// how many were scored. NaN when none is.
double abs_rel(const float* pred, const float* gt, int64_t n, double min_range = 1.0, int64_t* used = nullptr);

// Which way AbsRel's errors go, over the rays abs_rel scores: the fraction rendered shorter than
// 0.8 x their LiDAR range and the fraction longer than 1.2 x. A model whose free space is not empty
// enough stops its rays early (depth is rendered with the occupancy as each 5 cm step's alpha):
// many short rays and no long ones. NaN when no ray is scored.
struct DepthBias {
  double short_fraction = kNaN, long_fraction = kNaN;
};
DepthBias depth_bias(const float* pred, const float* gt, int64_t n, double min_range = 1.0);

struct ChamferResult {
  double accuracy = kNaN;      // mean over predicted points of the distance to the nearest GT point (m)
  double completeness = kNaN;  // mean over GT points of the distance to the nearest prediction (m)
  double chamfer = kNaN;       // (accuracy + completeness) / 2, unsquared (DUSt3R / VGGT convention)
};
// pred [np, 3], gt [ng, 3]: f32 row-major points (metres). k-d trees (nanoflann) in double;
// NaN when either set is empty.
ChamferResult chamfer_distance(const float* pred, int64_t np, const float* gt, int64_t ng);

struct VoxelCounts {
  int64_t tp = 0, fp = 0, fn = 0, tn = 0;
  // TP / (TP + FP + FN); NaN when nothing is occupied in prediction or GT.
  double iou() const;
  // 2 TP / (2 TP + FP + FN); NaN likewise.
  double f1() const;
  VoxelCounts& operator+=(const VoxelCounts& o) { tp += o.tp; fp += o.fp; fn += o.fn; tn += o.tn; return *this; }
};
// pred, gt_occupied: [n] 0/1; mask: [n] (nonzero = scored) or null for all voxels.
VoxelCounts voxel_counts(const uint8_t* pred, const uint8_t* gt_occupied, const uint8_t* mask, int64_t n);

// Occ3D semantics -> binary occupancy: label != free (17).
constexpr uint8_t kFreeLabel = 17;
std::vector<uint8_t> occupied_from_semantics(const std::vector<uint8_t>& semantics);
// Ground classes of nuScenes-lidarseg as the synthetic GT uses them: 11 driveable_surface,
// 12 other_flat, 13 sidewalk, 14 terrain.
bool is_ground_class(uint8_t label);
// Per column [nx * ny] the ground height: the centre of the column's highest ground-class voxel, or
// `fallback` where the column has none (real Occ3D files carry no ground height).
std::vector<float> ground_height_from_semantics(const std::vector<uint8_t>& semantics, const VoxelGrid& grid,
                                                float fallback = 0.0f);
// The non-ground subset [nx*ny*nz] 0/1 (domain.md 2.3): not a ground class and the voxel centre at
// least `margin` above the column's ground height (ground_height [nx * ny], metres).
std::vector<uint8_t> non_ground_voxels(const std::vector<uint8_t>& semantics, const std::vector<float>& ground_height,
                                       const VoxelGrid& grid, double margin = 0.6);
// Object rays: 1 where the GT return (points [n, 3]) lies at least `margin` above the ground height of
// its column (nearest column; 0 outside the grid).
std::vector<uint8_t> object_rays(const float* points, int64_t n, const std::vector<float>& ground_height,
                                 const VoxelGrid& grid, double margin = 0.6);

// Per-frame values averaged over frames (NaN frames skipped) next to pooled voxel counts.
struct RunningMean {
  double sum = 0;
  int64_t count = 0;
  void add(double v) { if (std::isfinite(v)) { sum += v; ++count; } }
  double mean() const { return count ? sum / double(count) : kNaN; }
};

// Average rank (domain.md 2.4): rank every method within each column (lower value = better, rank 1
// best, ties share the best rank of the tie, i.e. 1 + the number of strictly better methods), then
// average each method's ranks over the columns where it has a finite value.
// table[m][c]: method m, cell c; returns [methods].
std::vector<double> average_rank(const std::vector<std::vector<double>>& table);

}  // namespace vigt::eval
