#include "data/synth/occupancy.h"

#include <algorithm>
#include <cmath>

namespace vigt::synth {

double ego_ground_height(const Scene& sc, double x, double y) {
  // Fixed point along the ego vertical: moving dz in ego z moves world z by R[2][2] dz (~1) and
  // world xy by <= tan(tilt) dz, so with |grad h| < ~0.3 the iteration contracts by ~0.01 per step.
  const Mat3& R = sc.ego_to_world.R;
  double z = 0;
  for (int it = 0; it < 3; ++it) {
    const Vec3 w = sc.ego_to_world.apply({x, y, z});
    z += (sc.ground.height(w.x, w.y) - w.z) / R.m[2][2];
  }
  return z;
}

OccupancyGT compute_occupancy(const RayCaster& caster, const Rig& rig, const std::vector<LidarSweep>& sweeps,
                              const VoxelGridSpec& spec) {
  const Scene& sc = caster.scene();
  OccupancyGT gt;
  gt.spec = spec;
  gt.semantics.assign(size_t(spec.size()), label::free);
  gt.mask_lidar.assign(size_t(spec.size()), 0);
  gt.mask_camera.assign(size_t(spec.size()), 0);
  gt.ground_height.assign(size_t(spec.nx) * size_t(spec.ny), 0.f);
  const double v = spec.voxel;

  // --- ground surface layer
  static const uint8_t kGroundLabel[3] = {label::road, label::sidewalk, label::terrain};
  for (int ix = 0; ix < spec.nx; ++ix)
    for (int iy = 0; iy < spec.ny; ++iy) {
      const Vec3 c = spec.centre(ix, iy, 0);
      gt.ground_height[size_t(ix) * size_t(spec.ny) + size_t(iy)] = float(ego_ground_height(sc, c.x, c.y));
      for (int sub = 0; sub < 4; ++sub) {
        const double x = c.x + ((sub & 1) ? 0.25 : -0.25) * v, y = c.y + ((sub & 2) ? 0.25 : -0.25) * v;
        const double z = ego_ground_height(sc, x, y);
        const int iz = int(std::floor((z - spec.z0) / v));
        if (iz < 0 || iz >= spec.nz) continue;
        const Vec3 w = sc.ego_to_world.apply({x, y, z});
        gt.semantics[size_t(spec.index(ix, iy, iz))] = kGroundLabel[int(sc.ground.region(w.x, w.y))];
      }
    }

  // --- primitives: 2x2x2 sub-samples per voxel of each primitive's (ego-frame) bounding box
  const double reach = 0.25 * v * std::sqrt(3.0) + 1e-9;
  for (const Primitive& p : sc.primitives) {
    Vec3 lo, hi;
    p.world_bounds(lo, hi);
    Vec3 elo{1e30, 1e30, 1e30}, ehi{-1e30, -1e30, -1e30};
    for (int k = 0; k < 8; ++k) {
      const Vec3 e = sc.world_to_ego.apply({(k & 1) ? hi.x : lo.x, (k & 2) ? hi.y : lo.y, (k & 4) ? hi.z : lo.z});
      elo = {std::min(elo.x, e.x), std::min(elo.y, e.y), std::min(elo.z, e.z)};
      ehi = {std::max(ehi.x, e.x), std::max(ehi.y, e.y), std::max(ehi.z, e.z)};
    }
    const int x0 = std::max(0, int(std::floor((elo.x - spec.x0) / v))), x1 = std::min(spec.nx - 1, int(std::floor((ehi.x - spec.x0) / v)));
    const int y0 = std::max(0, int(std::floor((elo.y - spec.y0) / v))), y1 = std::min(spec.ny - 1, int(std::floor((ehi.y - spec.y0) / v)));
    const int z0 = std::max(0, int(std::floor((elo.z - spec.z0) / v))), z1 = std::min(spec.nz - 1, int(std::floor((ehi.z - spec.z0) / v)));
    for (int ix = x0; ix <= x1; ++ix)
      for (int iy = y0; iy <= y1; ++iy)
        for (int iz = z0; iz <= z1; ++iz) {
          const Vec3 c = spec.centre(ix, iy, iz);
          // Boxes and cylinders: decide whole voxels from the centre when it is deeper than the
          // sub-samples' reach (voxel/4 * sqrt(3)) inside or outside; same answer, ~10x fewer tests.
          const int quick = p.classify(sc.ego_to_world.apply(c), reach);
          bool inside = quick > 0;
          for (int k = 0; k < 8 && !inside && quick == 0; ++k) {
            const Vec3 e{c.x + ((k & 1) ? 0.25 : -0.25) * v, c.y + ((k & 2) ? 0.25 : -0.25) * v, c.z + ((k & 4) ? 0.25 : -0.25) * v};
            inside = p.contains(sc.ego_to_world.apply(e));
          }
          if (inside) gt.semantics[size_t(spec.index(ix, iy, iz))] = p.semantic;
        }
  }

  // --- mask_lidar: every voxel from each sensor origin to its (non-ego) return
  for (const LidarSweep& s : sweeps) {
    const Vec3 o = s.model.lidar_to_ego.t;
    for (int64_t i = 0; i < s.size(); ++i) {
      if (s.ego_hit[size_t(i)]) continue;
      const float* q = &s.points[size_t(i) * 5];
      const Vec3 p = s.model.lidar_to_ego.apply({double(q[0]), double(q[1]), double(q[2])});
      traverse_voxels(spec, o, p, [&](int ix, int iy, int iz) {
        gt.mask_lidar[size_t(spec.index(ix, iy, iz))] = 1;
        return true;
      });
    }
  }

  // --- mask_camera: for every occupied voxel whose centre a camera images, walk camera -> voxel
  // and mark what it passes up to and including the first occupied voxel.
  struct CamGeo { Vec3 o; Mat3 ego_to_cam; const CameraModel* m; };
  std::vector<CamGeo> cams;
  for (const CameraModel& c : rig.cameras) cams.push_back({c.cam_to_ego.t, c.cam_to_ego.R.transposed(), &c});
  // Every occupied voxel is a target, interior ones included: a walk towards an interior voxel
  // stops at the surface like the others, but along its own line, and the free voxels and surface
  // voxels it marks are part of the Occ3D definition (walking only to surface voxels was measured
  // to miss ~1.5 % of the observed voxels while saving half of this step's time).
  for (int ix = 0; ix < spec.nx; ++ix)
    for (int iy = 0; iy < spec.ny; ++iy)
      for (int iz = 0; iz < spec.nz; ++iz) {
        if (gt.semantics[size_t(spec.index(ix, iy, iz))] == label::free) continue;
        const Vec3 target = spec.centre(ix, iy, iz);
        for (const CamGeo& c : cams) {
          const Vec3 pc = c.ego_to_cam * (target - c.o);
          if (pc.z <= 1e-6) continue;
          const double u = c.m->fx * pc.x / pc.z + c.m->cx, vv = c.m->fy * pc.y / pc.z + c.m->cy;
          if (u < 0 || vv < 0 || u >= c.m->width || vv >= c.m->height) continue;
          traverse_voxels(spec, c.o, target, [&](int jx, int jy, int jz) {
            const size_t k = size_t(spec.index(jx, jy, jz));
            gt.mask_camera[k] = 1;
            return gt.semantics[k] == label::free;
          });
        }
      }
  return gt;
}

}  // namespace vigt::synth
