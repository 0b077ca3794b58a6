#pragma once
// Training queries from LiDAR rays (paper 3.3 and appendix; domain.md 1.2-1.5).
//
// For a ray from its sensor origin o to the return at distance d (unit direction u), a query is
// o + t u with a label:
//   positives (1):  t ~ U[d, min(d + tau, t_out)]                 just behind the surface
//   stratified (0): t = (k + U(0,1)) * s / K, k = 0..K-1, s = min(d, t_out)   free space, spread along the ray
//   symmetric (0):  t ~ U[max(0, d - tau), d)                      just in front of the surface
// where t_out is where the ray leaves the ROI box. Counts are balanced (as many negatives as
// positives) with the paper's 4:1 stratified:symmetric ratio. A return beyond the ROI gives
// negatives only (its segment inside the ROI is still free space); returns inside the ego box are
// expected to be filtered out already (load_frame does).
#include <array>
#include <cstdint>

#include "tensor/tensor.h"

namespace vigt::data {

struct QuerySamplerConfig {
  int64_t positives = 2048;        // per sample (paper: 150K; CPU default: 2048)
  int64_t negatives = 2048;        // stratified + symmetric
  double symmetric_fraction = 0.2; // of the negatives (paper: 30K of 150K)
  int64_t bins = 5;                // K
  double tau = 0.1;                // metres
  std::array<double, 3> roi_min{-40, -40, -1};
  std::array<double, 3> roi_max{40, 40, 5.4};
  // Returns outside the ROI: true keeps their inside-ROI segment as negatives (default), false drops them.
  bool negatives_from_outside_returns = true;
};

struct QuerySet {
  Tensor points;  // f32 [N, 3], ego frame
  Tensor labels;  // f32 [N], 1 occupied, 0 free
  Tensor kind;    // u8 [N]: 0 positive, 1 stratified, 2 symmetric
  Tensor ray;     // i64 [N]: index of the LiDAR point whose ray made the query
};

// points, origins: f32 [P, 3] ego frame. Deterministic in (seed, sample_id): the same pair gives
// the same queries at any thread count. Throws DataError when no ray can give the asked kinds
// (e.g. no return inside the ROI), naming `what` (the sample's file or id).
QuerySet sample_queries(const Tensor& points, const Tensor& origins, const QuerySamplerConfig& config, uint64_t seed,
                        uint64_t sample_id, const std::string& what);

// Where the ray o + t u (|u| = 1, o inside the box) leaves the box [lo, hi]: the slab method.
double ray_exit_distance(const std::array<double, 3>& o, const std::array<double, 3>& u, const std::array<double, 3>& lo,
                         const std::array<double, 3>& hi);

}  // namespace vigt::data
