#pragma once
// Occ3D-style ground truth (domain.md 5.7) in the ego frame:
//   semantics    uint8 [200][200][16] (x, y, z; C order), 0.4 m voxels over the ROI
//                [-40, 40] x [-40, 40] x [-1, 5.4]; 17 = free, other ids as scene.h `label`
//   mask_lidar   uint8 0/1: voxels a simulated LiDAR ray passed through or ended in
//   mask_camera  uint8 0/1: voxels seen from a camera (Occ3D definition: for every occupied
//                voxel whose centre lies in a camera's image, the voxels on the segment camera
//                centre -> voxel centre up to and including the first occupied one)
//   ground_height float32 [200][200]: ego-frame z of the ground surface at each column centre
//
// Rules decided here (docs/synthetic-data.md), Occ3D's convention: a voxel is occupied when the
// scene's surface passes through it (Occ3D labels every voxel holding a LiDAR / mesh point), so
// every LiDAR return lies in an occupied voxel. A primitive (a solid) occupies each voxel it
// overlaps, exactly (voxel_overlaps; interiors of solids are occupied too); the ground occupies
// only the voxels its surface crosses in the column (Occ3D labels the surface layer, not solid
// earth), with the class (road / sidewalk / terrain) of the surface point found in each;
// primitives are written after the ground, in scene order, so a car voxel that also holds road
// says car. (An earlier rule, "one of 2x2x2 sub-samples at centre +- voxel/4 inside", left 6-14 %
// of all returns in voxels labelled free: thin poles and slivers of cars.)
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "data/synth/lidar.h"
#include "data/synth/raycast.h"
#include "data/synth/rig.h"

namespace vigt::synth {

struct VoxelGridSpec {
  double x0 = -40, y0 = -40, z0 = -1, voxel = 0.4;  // ego frame, metres
  int nx = 200, ny = 200, nz = 16;
  int64_t size() const { return int64_t(nx) * ny * nz; }
  int64_t index(int ix, int iy, int iz) const { return (int64_t(ix) * ny + iy) * nz + iz; }
  Vec3 centre(int ix, int iy, int iz) const {
    return {x0 + (ix + 0.5) * voxel, y0 + (iy + 0.5) * voxel, z0 + (iz + 0.5) * voxel};
  }
};

struct OccupancyGT {
  VoxelGridSpec spec;
  std::vector<uint8_t> semantics, mask_lidar, mask_camera;  // spec.size() each
  std::vector<float> ground_height;                        // nx * ny
};

// Computes the ground truth of one sample.
//   caster: the scene; rig: the cameras (intrinsics, mounts) for mask_camera;
//   sweeps: the simulated sweeps (sensor frame) whose non-ego returns build mask_lidar.
OccupancyGT compute_occupancy(const RayCaster& caster, const Rig& rig, const std::vector<LidarSweep>& sweeps,
                              const VoxelGridSpec& spec = {});

// The semantics and ground height alone (masks left empty): what an oracle at a finer voxel size
// needs, where the masks' camera walks would cost minutes (tests/eval/test_oracle.cpp).
OccupancyGT compute_semantics(const RayCaster& caster, const VoxelGridSpec& spec);

// True when the solid primitive and voxel (ix, iy, iz) (closed boxes) share a point, to 0.1 mm.
bool voxel_overlaps(const Scene& scene, const Primitive& primitive, const VoxelGridSpec& spec, int ix, int iy, int iz);

// Ego-frame z of the ground surface on the vertical ego line through (x, y), metres.
double ego_ground_height(const Scene& scene, double x, double y);

// Walks the voxels the segment a -> b (ego frame) crosses inside the grid, in order, calling
// visit(ix, iy, iz) until it returns false or the voxel containing b has been visited.
template <typename Visit>
void traverse_voxels(const VoxelGridSpec& s, const Vec3& a, const Vec3& b, Visit visit);

template <typename Visit>
void traverse_voxels(const VoxelGridSpec& s, const Vec3& a, const Vec3& b, Visit visit) {
  const Vec3 d = b - a;
  double t0 = 0, t1 = 1;
  const double lo[3] = {s.x0, s.y0, s.z0};
  const int n[3] = {s.nx, s.ny, s.nz};
  for (int k = 0; k < 3; ++k) {
    const double hi = lo[k] + n[k] * s.voxel;
    if (std::abs(d[k]) < 1e-12) {
      if (a[k] < lo[k] || a[k] >= hi) return;
      continue;
    }
    double ta = (lo[k] - a[k]) / d[k], tb = (hi - a[k]) / d[k];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta), t1 = std::min(t1, tb);
  }
  if (t0 > t1) return;
  int idx[3], end[3], step[3];
  double t_next[3], t_delta[3];
  const double tm = std::min(t0 + 1e-9, t1);
  for (int k = 0; k < 3; ++k) {
    const double p = a[k] + d[k] * tm;
    idx[k] = std::clamp(int(std::floor((p - lo[k]) / s.voxel)), 0, n[k] - 1);
    end[k] = int(std::floor((b[k] - lo[k]) / s.voxel));
    step[k] = d[k] > 0 ? 1 : -1;
    if (std::abs(d[k]) < 1e-12) {
      t_next[k] = t_delta[k] = 1e30;
    } else {
      const double boundary = lo[k] + (idx[k] + (d[k] > 0 ? 1 : 0)) * s.voxel;
      t_next[k] = (boundary - a[k]) / d[k];
      t_delta[k] = s.voxel / std::abs(d[k]);
    }
  }
  while (true) {
    if (!visit(idx[0], idx[1], idx[2])) return;
    if (idx[0] == end[0] && idx[1] == end[1] && idx[2] == end[2]) return;
    const int k = t_next[0] < t_next[1] ? (t_next[0] < t_next[2] ? 0 : 2) : (t_next[1] < t_next[2] ? 1 : 2);
    if (t_next[k] > t1) return;
    idx[k] += step[k];
    if (idx[k] < 0 || idx[k] >= n[k]) return;
    t_next[k] += t_delta[k];
  }
}

}  // namespace vigt::synth
