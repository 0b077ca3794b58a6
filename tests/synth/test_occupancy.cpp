// Occ3D-style ground truth: semantics of known primitives and of the ground layer, mask_lidar
// against the simulated returns, mask_camera against the rig's coverage, the voxel DDA.
#include <doctest/doctest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <map>

#include "data/synth/sample.h"

using namespace vigt;
using namespace vigt::synth;

namespace {

const SynthSample& val_sample(int64_t index) {
  // Scenes 4 (nuscenes6, val) and 3 (waymo5, heldout) of seed 5 carry ground truth by default.
  static std::map<int64_t, SynthSample> cache;
  auto it = cache.find(index);
  if (it == cache.end()) it = cache.emplace(index, generate_sample(5, index)).first;
  return it->second;
}

int voxel_of(double v, double lo, double size) { return int(std::floor((v - lo) / size)); }

}  // namespace

TEST_CASE("synth/occupancy/voxel_traversal") {
  VoxelGridSpec s;
  std::vector<std::array<int, 3>> seen;
  traverse_voxels(s, {0.1, 0.1, 0.1}, {2.1, 0.1, 0.1}, [&](int x, int y, int z) { seen.push_back({x, y, z}); return true; });
  // x from 0.1 to 2.1 m crosses voxels 100..105 (0.4 m each from -40); y, z fixed.
  REQUIRE(seen.size() == 6);
  for (int k = 0; k < 6; ++k) CHECK(seen[size_t(k)] == std::array<int, 3>{100 + k, 100, 2});
  // A segment starting outside the grid enters it; a diagonal visits face-adjacent voxels only.
  seen.clear();
  traverse_voxels(s, {-50, 0.1, 0.1}, {-39.0, 1.3, 1.1}, [&](int x, int y, int z) { seen.push_back({x, y, z}); return true; });
  REQUIRE(!seen.empty());
  CHECK(seen.front()[0] == 0);
  CHECK(seen.back() == std::array<int, 3>{2, 103, 5});
  for (size_t k = 1; k < seen.size(); ++k) {
    const int step = std::abs(seen[k][0] - seen[k - 1][0]) + std::abs(seen[k][1] - seen[k - 1][1]) + std::abs(seen[k][2] - seen[k - 1][2]);
    CHECK(step == 1);
  }
}

TEST_CASE("synth/occupancy/semantics") {
  const SynthSample& s = val_sample(4);
  REQUIRE(s.split == Split::val);
  REQUIRE(s.gt.has_value());
  const OccupancyGT& g = *s.gt;
  const VoxelGridSpec& v = g.spec;
  CHECK(g.semantics.size() == 200u * 200 * 16);
  // Each primitive whose centre (ego frame) is inside the ROI labels the voxel holding its centre.
  int checked = 0;
  for (const Primitive& p : s.scene->primitives) {
    const Vec3 e = s.scene->world_to_ego.apply(p.center);
    const int ix = voxel_of(e.x, v.x0, v.voxel), iy = voxel_of(e.y, v.y0, v.voxel), iz = voxel_of(e.z, v.z0, v.voxel);
    if (ix < 0 || iy < 0 || iz < 0 || ix >= v.nx || iy >= v.ny || iz >= v.nz) continue;
    const uint8_t got = g.semantics[size_t(v.index(ix, iy, iz))];
    // A later primitive may overlap (a car body and its wheels): the label is then another one of
    // the same object class, never free.
    CHECK(got != label::free);
    if (p.material == Material::building) CHECK(got == label::manmade);
    ++checked;
  }
  CHECK(checked > 20);
  // The ground layer: in every column the voxel holding the ground height is labelled (unless an
  // object sits on it), and the voxels well above the ground near the ego are free.
  std::map<uint8_t, int> ground_labels;
  for (int ix = 0; ix < v.nx; ++ix)
    for (int iy = 0; iy < v.ny; ++iy) {
      const double h = g.ground_height[size_t(ix * v.ny + iy)];
      const int iz = voxel_of(h, v.z0, v.voxel);
      if (iz < 0 || iz >= v.nz) continue;
      const uint8_t l = g.semantics[size_t(v.index(ix, iy, iz))];
      ++ground_labels[l];
    }
  const int columns = v.nx * v.ny;
  CHECK(ground_labels[label::free] < columns / 100);  // sub-columns may straddle a voxel boundary
  CHECK(ground_labels[label::road] > columns / 20);
  CHECK(ground_labels[label::sidewalk] > columns / 50);
  CHECK(ground_labels[label::terrain] > columns / 20);
  // Straight above the ego (inside the 2 m margin kept empty) everything from 1 m above the
  // ground up to the ceiling is free.
  for (int ix = voxel_of(-2.0, v.x0, v.voxel); ix <= voxel_of(4.5, v.x0, v.voxel); ++ix)
    for (int iy = voxel_of(-2.0, v.y0, v.voxel); iy <= voxel_of(2.0, v.y0, v.voxel); ++iy)
      for (int iz = voxel_of(1.0, v.z0, v.voxel); iz < v.nz; ++iz) CHECK(g.semantics[size_t(v.index(ix, iy, iz))] == label::free);
  // The ground is not flat in the GT either: its height spans more than one voxel layer's worth
  // of relief somewhere in the ROI, or at least several centimetres.
  const auto [mn, mx] = std::minmax_element(g.ground_height.begin(), g.ground_height.end());
  CHECK(*mx - *mn > 0.1);
}

TEST_CASE("synth/occupancy/mask_lidar_covers_returns") {
  const SynthSample& s = val_sample(4);
  const OccupancyGT& g = *s.gt;
  const VoxelGridSpec& v = g.spec;
  int64_t inside = 0, masked = 0, occupied_near = 0;
  for (const LidarSweep& sw : s.sweeps)
    for (int64_t i = 0; i < sw.size(); ++i) {
      if (sw.ego_hit[size_t(i)]) continue;
      const float* q = &sw.points[size_t(5 * i)];
      const Vec3 e = sw.model.lidar_to_ego.apply({q[0], q[1], q[2]});
      const int ix = voxel_of(e.x, v.x0, v.voxel), iy = voxel_of(e.y, v.y0, v.voxel), iz = voxel_of(e.z, v.z0, v.voxel);
      if (ix < 1 || iy < 1 || iz < 1 || ix >= v.nx - 1 || iy >= v.ny - 1 || iz >= v.nz - 1) continue;
      ++inside;
      masked += g.mask_lidar[size_t(v.index(ix, iy, iz))];
      // The return lies on a surface: an occupied voxel within one voxel of it (2 cm range noise
      // can put the point just outside the surface's voxels; the noise-free test is below).
      bool near = false;
      for (int dx = -1; dx <= 1 && !near; ++dx)
        for (int dy = -1; dy <= 1 && !near; ++dy)
          for (int dz = -1; dz <= 1 && !near; ++dz) near = g.semantics[size_t(v.index(ix + dx, iy + dy, iz + dz))] != label::free;
      occupied_near += near;
    }
  REQUIRE(inside > 5000);
  CHECK(masked == inside);  // every end voxel is observed
  CHECK(double(occupied_near) / inside > 0.99);
  // Observed voxels are a minority of the grid, and they include free space along the rays.
  int64_t observed = 0, observed_free = 0;
  for (size_t k = 0; k < g.mask_lidar.size(); ++k) observed += g.mask_lidar[k], observed_free += g.mask_lidar[k] && g.semantics[k] == label::free;
  CHECK(observed_free > observed / 2);
  CHECK(observed < int64_t(g.mask_lidar.size()) / 2);
}

TEST_CASE("synth/occupancy/every_return_lies_in_an_occupied_voxel") {
  // Occ3D's convention: a voxel holding a LiDAR point is occupied. Each return is re-cast without
  // range noise (its direction is exact up to float rounding), and its voxel must be labelled;
  // the old rule (2x2x2 sub-samples) left 6-14 % of all returns in free voxels.
  const SynthSample& s = val_sample(4);
  const OccupancyGT& g = *s.gt;
  const VoxelGridSpec& v = g.spec;
  int64_t inside = 0, in_free = 0, objects = 0;
  for (const LidarSweep& sw : s.sweeps)
    for (int64_t i = 0; i < sw.size(); ++i) {
      if (sw.ego_hit[size_t(i)]) continue;
      const float* q = &sw.points[size_t(5 * i)];
      const Vec3 o = sw.model.lidar_to_ego.t;
      const Vec3 d = normalized(sw.model.lidar_to_ego.apply({q[0], q[1], q[2]}) - o);
      const Hit h = s.caster->intersect(s.scene->ego_to_world.apply(o), s.scene->ego_to_world.rotate(d), sw.model.max_range + 1);
      REQUIRE(h.kind != HitKind::none);
      const Vec3 p = o + d * h.t;
      const int ix = voxel_of(p.x, v.x0, v.voxel), iy = voxel_of(p.y, v.y0, v.voxel), iz = voxel_of(p.z, v.z0, v.voxel);
      if (ix < 0 || iy < 0 || iz < 0 || ix >= v.nx || iy >= v.ny || iz >= v.nz) continue;
      ++inside, objects += h.kind == HitKind::primitive;
      if (g.semantics[size_t(v.index(ix, iy, iz))] == label::free) {
        ++in_free;
        // Ground points may miss by the kerb approximation of the ground layer (occupancy.cpp:
        // the road's lowest point lies on the kerb line, <= ~1 cm from a sampled height), so a
        // ground point in a free voxel must sit within 1 cm of a layer face.
        const double f = (p.z - v.z0) / v.voxel;
        CHECK(h.kind == HitKind::ground);
        CHECK(std::min(f - std::floor(f), std::ceil(f) - f) * v.voxel < 0.01);
      }
    }
  REQUIRE(inside > 5000);
  REQUIRE(objects > 1000);
  MESSAGE(in_free << " of " << inside << " noise-free returns in free voxels");
  CHECK(in_free <= inside / 10000);
}

TEST_CASE("synth/occupancy/voxel_overlap_is_exact") {
  // voxel_overlaps against brute force on the primitives of a real scene: every voxel with one
  // of 9^3 lattice points (faces included) inside the solid must overlap it, and every voxel said
  // to overlap must have a point within the lattice's reach of the solid (half its diagonal
  // spacing: 0.05 m / 2 * sqrt(3)); so the test is exact to 4.4 cm either way, at every shape.
  const SynthSample& s = val_sample(4);
  const Scene& sc = *s.scene;
  const VoxelGridSpec v;
  int64_t tested = 0, overlapping = 0, per_shape[4] = {0, 0, 0, 0};
  for (size_t pi = 0; pi < sc.primitives.size(); ++pi) {
    const Primitive& p = sc.primitives[pi];
    const Vec3 c = sc.world_to_ego.apply(p.center);
    const int cx = voxel_of(c.x, v.x0, v.voxel), cy = voxel_of(c.y, v.y0, v.voxel), cz = std::clamp(voxel_of(c.z, v.z0, v.voxel), 0, v.nz - 1);
    if (cx < 8 || cy < 8 || cx >= v.nx - 8 || cy >= v.ny - 8) continue;
    // The voxels along a line through the centre, out past the primitive's extent.
    for (int k = -8; k <= 8; ++k) {
      const int ix = cx + k, iy = cy + k / 2, iz = std::clamp(cz + k / 4, 0, v.nz - 1);
      const bool got = voxel_overlaps(sc, p, v, ix, iy, iz);
      const Vec3 lo = v.centre(ix, iy, iz) - Vec3{0.2, 0.2, 0.2};
      bool any_inside = false;
      double nearest = 1e9;
      for (int a = 0; a < 9; ++a)
        for (int b = 0; b < 9; ++b)
          for (int e = 0; e < 9; ++e) {
            const Vec3 w = sc.ego_to_world.apply(lo + Vec3{a * 0.05, b * 0.05, e * 0.05});
            any_inside = any_inside || p.contains(w);
            nearest = std::min(nearest, norm(p.closest_point(w) - w));
          }
      CAPTURE(pi);
      CAPTURE(k);
      CAPTURE(int(p.shape));
      CAPTURE(nearest);
      if (any_inside) CHECK(got);
      if (got) CHECK(nearest <= 0.025 * std::sqrt(3.0) + 1e-9);
      ++tested, overlapping += got, ++per_shape[int(p.shape)];
    }
  }
  MESSAGE(tested << " voxels tested, " << overlapping << " overlapping");
  CHECK(overlapping > tested / 10);
  for (int k = 0; k < 4; ++k) CHECK(per_shape[k] > 0);  // boxes, both cylinders, ellipsoids
}

TEST_CASE("synth/occupancy/mask_camera_follows_rig_coverage") {
  // One scene, two rigs: nuscenes6 sees behind the car (CAM_BACK), waymo5 has no rear camera. The
  // occupied voxels 5-20 m straight behind the ego are camera-observed with the first and never
  // with the second; the nuScenes rig observes more of the grid overall.
  auto observed_fraction = [](const OccupancyGT& g, double x0, double x1) {
    const VoxelGridSpec& v = g.spec;
    int total = 0, seen = 0;
    for (int ix = voxel_of(x0, v.x0, v.voxel); ix <= voxel_of(x1, v.x0, v.voxel); ++ix)
      for (int iy = voxel_of(-1.0, v.y0, v.voxel); iy <= voxel_of(1.0, v.y0, v.voxel); ++iy)
        for (int iz = 0; iz < v.nz; ++iz) {
          const size_t k = size_t(v.index(ix, iy, iz));
          if (g.semantics[k] == label::free) continue;
          ++total, seen += g.mask_camera[k];
        }
    return total ? double(seen) / total : -1.0;
  };
  const SynthSample& nu = val_sample(4);
  REQUIRE(nu.family == RigFamily::nuscenes6);
  const Rig waymo = make_rig(RigFamily::waymo5, nu.seed, 56);
  const OccupancyGT wa = compute_occupancy(*nu.caster, waymo, nu.sweeps);
  const OccupancyGT& g = *nu.gt;
  CHECK(wa.semantics == g.semantics);  // the rig changes the masks, never the scene
  const double nu_back = observed_fraction(g, -20, -5), wa_back = observed_fraction(wa, -20, -5);
  const double nu_front = observed_fraction(g, 5, 20), wa_front = observed_fraction(wa, 5, 20);
  MESSAGE("occupied voxels camera-observed behind / ahead: nuscenes6 " << nu_back << " / " << nu_front << ", waymo5 "
                                                                      << wa_back << " / " << wa_front);
  CHECK(nu_back > 0.05);
  CHECK(wa_back == 0.0);
  CHECK(nu_front > 0.05);
  CHECK(wa_front > 0.05);
  int64_t nu_seen = 0, wa_seen = 0;
  for (size_t k = 0; k < g.mask_camera.size(); ++k) nu_seen += g.mask_camera[k], wa_seen += wa.mask_camera[k];
  CHECK(nu_seen > wa_seen);
  // Voxels deep inside a building are never camera-observed (the facade stops every walk).
  for (const Primitive& p : nu.scene->primitives) {
    if (p.material != Material::building || p.half.x < 4 || p.half.y < 4) continue;
    const Vec3 e = nu.scene->world_to_ego.apply({p.center.x, p.center.y, nu.scene->ground.height(p.center.x, p.center.y) + 1.0});
    const int ix = voxel_of(e.x, g.spec.x0, g.spec.voxel), iy = voxel_of(e.y, g.spec.y0, g.spec.voxel), iz = voxel_of(e.z, g.spec.z0, g.spec.voxel);
    if (ix < 0 || iy < 0 || ix >= g.spec.nx || iy >= g.spec.ny || iz < 0 || iz >= g.spec.nz) continue;
    CHECK(g.mask_camera[size_t(g.spec.index(ix, iy, iz))] == 0);
  }
}

TEST_CASE("synth/occupancy/ground_height_map") {
  const SynthSample& s = val_sample(4);
  const OccupancyGT& g = *s.gt;
  for (int k = 0; k < 50; ++k) {
    const int ix = (k * 37) % 200, iy = (k * 91) % 200;
    const Vec3 c = g.spec.centre(ix, iy, 0);
    CHECK(g.ground_height[size_t(ix * 200 + iy)] == doctest::Approx(ego_ground_height(*s.scene, c.x, c.y)).epsilon(1e-6));
    // The fixed point really is on the surface (in the world frame).
    const Vec3 w = s.scene->ego_to_world.apply({c.x, c.y, double(g.ground_height[size_t(ix * 200 + iy)])});
    CHECK(std::abs(w.z - s.scene->ground.height(w.x, w.y)) < 1e-4);
  }
}
