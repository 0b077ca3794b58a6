#include "data/synth/lidar.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include "data/synth/render.h"

namespace vigt::synth {
namespace {

// Entry distance of a ray into the axis-aligned box, or +inf (origin outside the box assumed;
// a sensor inside the box would see its inside, which no rig does).
double box_entry(const Vec3& o, const Vec3& d, const Vec3& lo, const Vec3& hi, Vec3& normal) {
  double enter = -1e30, exit = 1e30;
  int axis = -1;
  for (int a = 0; a < 3; ++a) {
    const double oa = o[a], da = d[a];
    if (std::abs(da) < 1e-14) {
      if (oa < lo[a] || oa > hi[a]) return INFINITY;
      continue;
    }
    double t0 = (lo[a] - oa) / da, t1 = (hi[a] - oa) / da;
    if (t0 > t1) std::swap(t0, t1);
    if (t0 > enter) enter = t0, axis = a;
    exit = std::min(exit, t1);
  }
  if (enter > exit || enter <= 0 || axis < 0) return INFINITY;
  normal = {axis == 0 ? (d.x > 0 ? -1.0 : 1.0) : 0, axis == 1 ? (d.y > 0 ? -1.0 : 1.0) : 0, axis == 2 ? (d.z > 0 ? -1.0 : 1.0) : 0};
  return enter;
}

}  // namespace

LidarSweep simulate_lidar(const RayCaster& caster, const LidarModel& lidar, uint64_t sweep_key, const EgoBody& ego) {
  const Scene& sc = caster.scene();
  LidarSweep sweep;
  sweep.model = lidar;
  const int rings = int(lidar.elevations_deg.size()), steps = lidar.azimuth_steps;
  sweep.rays = int64_t(rings) * steps;
  // Per-unit dropout rate p in [0.03, 0.08] (domain.md 5.6.3).
  Rng rng(mix64(sweep_key, 0xD209));
  const double p_drop = rng.uniform(0.03, 0.08);
  // Weak returns: no return when rho |cos| / (r / r0)^2 < thr. With r0 = 30 m and thr = 0.0015,
  // the HDL-32E's -2.67 deg ring on asphalt (rho 0.08, cos 0.047, 39 m) still returns, the
  // -1.33 deg ring (79 m) is beyond the range limit anyway, and grazing asphalt beyond ~45 m or
  // dark tyres far away drop out.
  const double r0 = 30, thr = 0.0015;
  const Vec3 o_ego = lidar.lidar_to_ego.t;
  const Vec3 o = sc.ego_to_world.apply(o_ego);
  const double jitter = deg2rad(0.02);
  // Rings in parallel, each into its own buffer, joined in ring order: the sweep is the same for any
  // thread count (every ray's noise comes from its own Philox counter).
  std::vector<std::vector<float>> ring_points(static_cast<size_t>(rings));
  std::vector<std::vector<uint8_t>> ring_ego(static_cast<size_t>(rings));
#pragma omp parallel for schedule(dynamic, 1)
  for (int ring = 0; ring < rings; ++ring) {
    std::vector<float>& points = ring_points[size_t(ring)];
    std::vector<uint8_t>& ego_hit = ring_ego[size_t(ring)];
    points.reserve(size_t(steps) * 5);
    const double el0 = deg2rad(lidar.elevations_deg[size_t(ring)]);
    for (int a = 0; a < steps; ++a) {
      const uint64_t ray = uint64_t(ring) * uint64_t(steps) + uint64_t(a);
      const auto r1 = philox4x32(sweep_key, ray);
      const auto r2 = philox4x32(sweep_key, ray | (uint64_t(1) << 40));
      const double az = 2 * kPi * (a + 0.5) / steps + jitter * (2 * unit_from_u32(r1[0]) - 1);
      const double el = el0 + jitter * (2 * unit_from_u32(r1[1]) - 1);
      const Vec3 ds{std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el)};
      const Vec3 de = lidar.lidar_to_ego.rotate(ds);
      Vec3 n_ego;
      double t_ego = INFINITY;
      for (const EgoBody::Box& b : ego.boxes) {
        Vec3 n;
        const double t = box_entry(o_ego, de, b.lo, b.hi, n);
        if (t < t_ego) t_ego = t, n_ego = n;
      }
      const Vec3 d = sc.ego_to_world.rotate(de);
      const Hit hit = caster.intersect(o, d, std::min(lidar.max_range, t_ego));
      double t, rho, cos_inc;
      bool glass = false, is_ego = false;
      if (t_ego <= lidar.max_range && (hit.kind == HitKind::none || t_ego <= hit.t)) {
        t = t_ego, rho = 0.2, cos_inc = std::abs(dot(n_ego, de)), is_ego = true;
      } else if (hit.kind != HitKind::none) {
        t = hit.t;
        const SurfaceSample s = sample_surface(sc, hit, o + d * t);
        rho = s.reflectivity, glass = s.glass, cos_inc = std::abs(dot(hit.normal, d));
      } else {
        continue;  // sky: no return
      }
      if (t < lidar.min_range) continue;
      if (unit_from_u32(r1[2]) < p_drop) continue;
      if (glass && unit_from_u32(r1[3]) < 0.5) continue;
      if (rho * cos_inc / ((t / r0) * (t / r0)) < thr) continue;
      const double range = t + 0.02 * normal_from_u32(r2[0], r2[1]);  // range noise sigma 2 cm
      const double intensity = std::clamp(std::round(255.0 * rho * cos_inc * (1 + 0.1 * normal_from_u32(r2[2], r2[3]))), 0.0, 255.0);
      points.insert(points.end(), {float(ds.x * range), float(ds.y * range), float(ds.z * range), float(intensity), float(ring)});
      ego_hit.push_back(is_ego ? 1 : 0);
    }
  }
  size_t returns = 0;
  for (const std::vector<uint8_t>& e : ring_ego) returns += e.size();
  sweep.points.reserve(5 * returns);
  sweep.ego_hit.reserve(returns);
  for (int ring = 0; ring < rings; ++ring) {
    sweep.points.insert(sweep.points.end(), ring_points[size_t(ring)].begin(), ring_points[size_t(ring)].end());
    sweep.ego_hit.insert(sweep.ego_hit.end(), ring_ego[size_t(ring)].begin(), ring_ego[size_t(ring)].end());
  }
  return sweep;
}

}  // namespace vigt::synth
