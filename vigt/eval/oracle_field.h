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
  //          eroded by `erode` (default voxel/4): the synthetic GT marks a voxel occupied when one of
  //          its sub-samples at +-voxel/4 from the centre is inside an object, so along an axis the
  //          surface lies in (face - voxel/4, face + 3 voxel/4]; the eroded face (face + voxel/4)
  //          is then unbiased, within +-voxel/2 of it, instead of 0.1 m early on average.
  enum class Mode { voxels, surface } mode = Mode::voxels;
  double erode = 0.1;   // metres (surface mode only)
  float logit = 30.0f;  // +logit inside, -logit outside: alpha = 1 - 9e-14, so a hit stops the ray at once
};

// semantics [nx*ny*nz] (17 = free, [x][y][z]); ground_height [nx*ny] metres (required for surface mode).
LogitField oracle_field(std::shared_ptr<const std::vector<uint8_t>> semantics, const VoxelGrid& grid,
                        std::shared_ptr<const std::vector<float>> ground_height = nullptr, OracleOptions options = {});

}  // namespace vigt::eval
