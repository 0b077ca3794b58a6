#pragma once
// An occupancy field made from ground-truth voxels, for testing the renderers and metrics end to
// end: the same render_rays / render_voxels code the model goes through must turn it back into the
// ground truth (F1 = IoU = 1) and into depths that match the LiDAR.
#include <cstdint>
#include <memory>
#include <vector>

#include "vigt/eval/render.h"

namespace vigt::eval {

struct OracleOptions {
  // voxels:  a point is occupied iff its voxel's label is not free (exactly the binary GT; what the
  //          voxel test uses).
  // surface: ground-class voxels are replaced by the ground surface: a point is occupied iff its voxel
  //          holds a non-ground class or it lies below the ground height (bilinear between column
  //          centres). Occ3D labels the whole 0.4 m surface layer, so a grazing LiDAR ray would enter
  //          a ground voxel up to 0.2 m / slope early (AbsRel ~0.1 at 2 m sensor height); with the
  //          surface the depth error is the voxel quantisation of objects only. Object voxels are
  //          eroded by `erode`: the GT marks every voxel the surface passes through (Occ3D's
  //          convention), so along an axis the surface lies anywhere in the outer voxel, (face,
  //          face + voxel]. Eroding by voxel/2 is unbiased on the faces of thick objects but
  //          deletes one-voxel structures (poles, trunks: their rays then fly on to the background);
  //          voxel/4 keeps them but stops rays 0.1 m early on average. The default 0.15 m (3/8
  //          voxel) is the best of the three, measured (docs/evaluation.md: AbsRel 0.025 vs 0.029
  //          at 0.1 m and 0.030 at 0.2 m, seed 11 scenes 0-15): a choice made on this data for
  //          this diagnostic, not a property of the metric.
  enum class Mode { voxels, surface } mode = Mode::voxels;
  double erode = 0.15;  // metres (surface mode only)
  float logit = 30.0f;  // +logit inside, -logit outside: alpha = 1 - 9e-14, so a hit stops the ray at once
};

// semantics [nx*ny*nz] (17 = free, [x][y][z]); ground_height [nx*ny] metres (required for surface mode).
LogitField oracle_field(std::shared_ptr<const std::vector<uint8_t>> semantics, const VoxelGrid& grid,
                        std::shared_ptr<const std::vector<float>> ground_height = nullptr, OracleOptions options = {});

}  // namespace vigt::eval
