#include "data/synth/occupancy.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <vector>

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

namespace {

// Two oriented boxes (centre, unit axes as rows, half extents), closed: the separating axis test
// over the 3 + 3 face normals and the 9 edge cross products, exact.
bool boxes_overlap(const Vec3& ca, const Vec3 (&ua)[3], const double (&ha)[3], const Vec3& cb, const Vec3 (&ub)[3], const double (&hb)[3]) {
  double R[3][3], AR[3][3];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) R[i][j] = dot(ua[i], ub[j]), AR[i][j] = std::abs(R[i][j]) + 1e-12;
  const Vec3 d = cb - ca;
  const double t[3] = {dot(d, ua[0]), dot(d, ua[1]), dot(d, ua[2])};
  for (int i = 0; i < 3; ++i)
    if (std::abs(t[i]) > ha[i] + hb[0] * AR[i][0] + hb[1] * AR[i][1] + hb[2] * AR[i][2]) return false;
  for (int j = 0; j < 3; ++j)
    if (std::abs(t[0] * R[0][j] + t[1] * R[1][j] + t[2] * R[2][j]) > hb[j] + ha[0] * AR[0][j] + ha[1] * AR[1][j] + ha[2] * AR[2][j])
      return false;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      const int i1 = (i + 1) % 3, i2 = (i + 2) % 3, j1 = (j + 1) % 3, j2 = (j + 2) % 3;
      const double ra = ha[i1] * AR[i2][j] + ha[i2] * AR[i1][j], rb = hb[j1] * AR[i][j2] + hb[j2] * AR[i][j1];
      if (std::abs(t[i2] * R[i1][j] - t[i1] * R[i2][j]) > ra + rb) return false;
    }
  return true;
}

// Distance from the origin to the convex hull of 2-D points (0 when the origin is inside).
double hull_distance_to_origin(std::vector<std::array<double, 2>> pts) {
  if (pts.empty()) return INFINITY;
  std::sort(pts.begin(), pts.end());
  auto cross = [](const std::array<double, 2>& o, const std::array<double, 2>& a, const std::array<double, 2>& b) {
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
  };
  std::vector<std::array<double, 2>> h(2 * pts.size());  // Andrew's monotone chain, counter-clockwise
  size_t k = 0;
  for (size_t i = 0; i < pts.size(); ++i) {
    while (k >= 2 && cross(h[k - 2], h[k - 1], pts[i]) <= 0) --k;
    h[k++] = pts[i];
  }
  for (size_t i = pts.size() - 1, t = k + 1; i-- > 0;) {
    while (k >= t && cross(h[k - 2], h[k - 1], pts[i]) <= 0) --k;
    h[k++] = pts[i];
  }
  h.resize(k > 1 ? k - 1 : 1);
  auto seg = [](const std::array<double, 2>& a, const std::array<double, 2>& b) {
    const double dx = b[0] - a[0], dy = b[1] - a[1], l2 = dx * dx + dy * dy;
    const double t = l2 > 0 ? std::clamp(-(a[0] * dx + a[1] * dy) / l2, 0.0, 1.0) : 0.0;
    return std::hypot(a[0] + t * dx, a[1] + t * dy);
  };
  if (h.size() == 1) return std::hypot(h[0][0], h[0][1]);
  bool inside = h.size() >= 3;
  double best = INFINITY;
  const std::array<double, 2> origin{0, 0};
  for (size_t i = 0; i < h.size(); ++i) {
    const auto& a = h[i];
    const auto& b = h[(i + 1) % h.size()];
    inside = inside && cross(a, b, origin) >= 0;
    best = std::min(best, seg(a, b));
  }
  return inside ? 0.0 : best;
}

// A cylinder (axis `axis` of its local frame, radius half.x, half length along the axis) and a
// voxel: the voxel clipped to the cylinder's slab |l_axis| <= half length is a convex polytope
// whose vertices are the voxel corners inside the slab and the voxel edges' crossings of its two
// planes; seen along the axis, its hull comes within the radius of the axis iff they overlap.
bool cylinder_overlaps(const Scene& sc, const Primitive& p, const VoxelGridSpec& spec, int ix, int iy, int iz, int axis) {
  const double h = 0.5 * spec.voxel, r = p.half.x, len = axis == 2 ? p.half.z : p.half.y;
  const int u = 0, w = axis == 2 ? 1 : 2;  // the two radial local axes
  const Vec3 c = spec.centre(ix, iy, iz);
  Vec3 corner[8];
  for (int k = 0; k < 8; ++k)
    corner[k] = p.to_local(sc.ego_to_world.apply(c + Vec3{(k & 1) ? h : -h, (k & 2) ? h : -h, (k & 4) ? h : -h}));
  std::vector<std::array<double, 2>> pts;
  for (int k = 0; k < 8; ++k)
    if (std::abs(corner[k][axis]) <= len) pts.push_back({corner[k][u], corner[k][w]});
  for (int k = 0; k < 8; ++k)
    for (int bit = 1; bit < 8; bit <<= 1) {
      if (k & bit) continue;
      const Vec3 &a = corner[k], &b = corner[k | bit];
      for (double plane : {-len, len}) {
        const double da = a[axis] - plane, db = b[axis] - plane;
        if ((da < 0) == (db < 0) || da == db) continue;
        const double t = da / (da - db);
        pts.push_back({a[u] + t * (b[u] - a[u]), a[w] + t * (b[w] - a[w])});
      }
    }
  return hull_distance_to_origin(std::move(pts)) <= r;
}

}  // namespace

bool voxel_overlaps(const Scene& sc, const Primitive& p, const VoxelGridSpec& spec, int ix, int iy, int iz) {
  if (p.shape == ShapeKind::box) {
    const Mat3& E = sc.ego_to_world.R;  // ego axes in the world frame: its columns
    const Vec3 ua[3] = {{E.m[0][0], E.m[1][0], E.m[2][0]}, {E.m[0][1], E.m[1][1], E.m[2][1]}, {E.m[0][2], E.m[1][2], E.m[2][2]}};
    const Vec3 ub[3] = {p.dir_to_world({1, 0, 0}), p.dir_to_world({0, 1, 0}), {0, 0, 1}};
    const double ha[3] = {0.5 * spec.voxel, 0.5 * spec.voxel, 0.5 * spec.voxel}, hb[3] = {p.half.x, p.half.y, p.half.z};
    return boxes_overlap(sc.ego_to_world.apply(spec.centre(ix, iy, iz)), ua, ha, p.center, ub, hb);
  }
  if (p.shape == ShapeKind::cylinder_z) return cylinder_overlaps(sc, p, spec, ix, iy, iz, 2);
  if (p.shape == ShapeKind::cylinder_y) return cylinder_overlaps(sc, p, spec, ix, iy, iz, 1);
  // Ellipsoids: alternating projections between the voxel (an ego-frame box: clamp) and the convex solid
  // (closest_point): the distance |a - b| between the iterates falls to 0 when the two intersect
  // and to their gap otherwise. Each b = closest_point(a) also gives a supporting plane of the
  // solid, (x - b).(a - b) <= 0, so the voxel lying wholly beyond it certifies "disjoint".
  const double h = 0.5 * spec.voxel;
  const Vec3 c = spec.centre(ix, iy, iz), lo = c - Vec3{h, h, h}, hi = c + Vec3{h, h, h};
  Vec3 a = c;
  double d = 0;
  for (int it = 0; it < 200; ++it) {
    const Vec3 b = sc.world_to_ego.apply(p.closest_point(sc.ego_to_world.apply(a)));
    const Vec3 n = a - b;
    d = norm(n);
    if (d < 1e-4) return true;  // a point of the voxel within 0.1 mm of the solid
    if (dot(c - b, n) - h * (std::abs(n.x) + std::abs(n.y) + std::abs(n.z)) > 0) return false;
    const Vec3 a2{std::clamp(b.x, lo.x, hi.x), std::clamp(b.y, lo.y, hi.y), std::clamp(b.z, lo.z, hi.z)};
    if (norm(a2 - a) < 1e-9) break;  // stalled: tangent contact
    a = a2;
  }
  return d < 1e-3;
}

OccupancyGT compute_semantics(const RayCaster& caster, const VoxelGridSpec& spec) {
  const Scene& sc = caster.scene();
  OccupancyGT gt;
  gt.spec = spec;
  gt.semantics.assign(size_t(spec.size()), label::free);
  gt.ground_height.assign(size_t(spec.nx) * size_t(spec.ny), 0.f);
  const double v = spec.voxel;

  // --- ground surface layer
  static const uint8_t kGroundLabel[3] = {label::road, label::sidewalk, label::terrain};
  for (int ix = 0; ix < spec.nx; ++ix)
    for (int iy = 0; iy < spec.ny; ++iy) {
      const Vec3 c = spec.centre(ix, iy, 0);
      gt.ground_height[size_t(ix) * size_t(spec.ny) + size_t(iy)] = float(ego_ground_height(sc, c.x, c.y));
      // 3 x 3 surface points per column, its edges and corners included: every layer the surface
      // crosses inside the column holds one of them (neighbouring points differ by at most a curb,
      // <= 0.2 m, plus 0.2 m x slope < 0.4 m, so none skips a layer; between them the smooth
      // surface departs from the points' range by < 1 mm: curvature x 0.2^2 / 8). Not exact at a
      // kerb: the road's lowest point is on the kerb line, up to crown x 0.4 / width (~5 mm) below
      // the nearest point.
      for (int sub = 0; sub < 9; ++sub) {
        const double x = c.x + (sub % 3 - 1) * 0.5 * v, y = c.y + (sub / 3 - 1) * 0.5 * v;
        const double z = ego_ground_height(sc, x, y);
        const int iz = int(std::floor((z - spec.z0) / v));
        if (iz < 0 || iz >= spec.nz) continue;
        const Vec3 w = sc.ego_to_world.apply({x, y, z});
        gt.semantics[size_t(spec.index(ix, iy, iz))] = kGroundLabel[int(sc.ground.region(w.x, w.y))];
      }
    }

  // --- primitives: every voxel of each primitive's (ego-frame) bounding box that the solid
  // overlaps (voxel_overlaps)
  const double reach = 0.5 * v * std::sqrt(3.0) + 1e-9;  // centre to corner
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
          // Boxes and cylinders: a centre farther outside than the voxel's half diagonal decides
          // the voxel at once (same answer, most of the bounding box).
          const Vec3 c = spec.centre(ix, iy, iz);
          if (p.classify(sc.ego_to_world.apply(c), reach) < 0) continue;
          if (voxel_overlaps(sc, p, spec, ix, iy, iz)) gt.semantics[size_t(spec.index(ix, iy, iz))] = p.semantic;
        }
  }
  return gt;
}

OccupancyGT compute_occupancy(const RayCaster& caster, const Rig& rig, const std::vector<LidarSweep>& sweeps,
                              const VoxelGridSpec& spec) {
  OccupancyGT gt = compute_semantics(caster, spec);
  gt.mask_lidar.assign(size_t(spec.size()), 0);
  gt.mask_camera.assign(size_t(spec.size()), 0);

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
