#include "data/synth/render.h"

#include <algorithm>
#include <cmath>

namespace vigt::synth {
namespace {

// Lane paint at a road point: 0 = none, 1 = white, 2 = yellow. All sizes metric (domain.md 5.3):
// dashes 3 m on / 6 m off, 0.15 m wide; solid edge lines 0.3 m inside the kerb; zebra stripes
// 0.5 m wide, 1-4 m from a cross street's edge.
int lane_paint(const Ground& g, double x, double y) {
  int inside = 0, which = -1;
  for (size_t i = 0; i < g.roads.size(); ++i)
    if (std::abs(g.roads[i].lat_of(x, y)) < 0.5 * g.roads[i].width) ++inside, which = which < 0 ? int(i) : which;
  if (inside != 1) {
    // Crosswalks are drawn only in a single road; an intersection box has no paint.
    return 0;
  }
  const Road& r = g.roads[size_t(which)];
  const double lat = r.lat_of(x, y), s = r.s_of(x, y), half = 0.5 * r.width;
  // Zebra: on this road, next to a cross street that has crosswalks.
  for (const Road& c : g.roads) {
    if (&c == &r || !(c.crosswalks || r.crosswalks)) continue;
    const double d = std::abs(c.lat_of(x, y)) - 0.5 * c.width;
    if (d > 1.0 && d < 4.0) return std::fmod(lat + 100.0, 1.0) < 0.5 ? 1 : 0;
  }
  if (std::abs(lat) > half - 0.45 && std::abs(lat) < half - 0.3) return 1;  // edge lines
  const double lw = r.width / r.lanes;
  for (int k = 1; k < r.lanes; ++k) {
    const double lk = -half + k * lw;
    if (std::abs(lat - lk) < 0.075) {
      const bool centre = 2 * k == r.lanes;
      if (centre && r.solid_centre) return 2;
      return std::fmod(s + 1000.0, 9.0) < 3.0 ? 1 : 0;
    }
  }
  return 0;
}

Vec3 ground_albedo(const Scene& sc, const Vec3& p, double& reflectivity) {
  const Ground& g = sc.ground;
  const uint64_t seed = sc.seed;
  switch (g.region(p.x, p.y)) {
    case GroundRegion::road: {
      const int paint = lane_paint(g, p.x, p.y);
      const double wear = 0.85 + 0.3 * value_noise(p.x * 0.8, p.y * 0.8, seed ^ 7);
      if (paint) {
        reflectivity = 0.6;
        return paint == 2 ? Vec3{0.65, 0.5, 0.08} * wear : Vec3{0.7, 0.7, 0.68} * wear;
      }
      reflectivity = 0.08;
      // Asphalt: fine grain (0.15 m) and repair patches (4 m).
      const double grain = 0.75 + 0.5 * fbm2(p.x, p.y, 0.15, seed ^ 11);
      const double patch = value_noise(p.x * 0.25, p.y * 0.25, seed ^ 13) > 0.78 ? 0.75 : 1.0;
      const double v = 0.11 * grain * patch;
      return {v, v, v * 1.04};
    }
    case GroundRegion::sidewalk: {
      reflectivity = 0.25;
      // Tiles with a 0.3-0.6 m period (per scene) and darker grout lines.
      const double period = 0.3 + 0.3 * lattice_hash(1, 2, 3, seed);
      const double a = p.x / period, b = p.y / period;
      const double fa = a - std::floor(a), fb = b - std::floor(b);
      const double tile = 0.9 + 0.2 * lattice_hash(int64_t(std::floor(a)), int64_t(std::floor(b)), 5, seed);
      const double grout = (fa < 0.06 || fb < 0.06) ? 0.6 : 1.0;
      const double v = 0.36 * tile * grout;
      return {v, v * 0.97, v * 0.93};
    }
    case GroundRegion::terrain:
    default: {
      reflectivity = 0.2;
      const double n = fbm2(p.x, p.y, 0.6, seed ^ 17);
      const double dirt = smooth_step(0.55, 0.8, value_noise(p.x * 0.2, p.y * 0.2, seed ^ 19));
      const Vec3 grass{0.1 * (0.7 + 0.6 * n), 0.2 * (0.7 + 0.6 * n), 0.05 * (0.7 + 0.6 * n)};
      const Vec3 soil{0.22 * (0.8 + 0.4 * n), 0.17 * (0.8 + 0.4 * n), 0.11 * (0.8 + 0.4 * n)};
      return grass * (1 - dirt) + soil * dirt;
    }
  }
}

constexpr double kReflectivity[int(Material::count)] = {
    0.08, 0.25, 0.2,    // asphalt, sidewalk, terrain
    0.3, 0.4, 0.1,      // building, car paint, car glass
    0.05, 0.35, 0.9,    // tire, pole, sign (retro-reflective)
    0.2, 0.35, 0.3,     // trunk, foliage, pedestrian
    0.6, 0.5, 0.2,      // cone, barrier, ego
};

Vec3 sky_colour(const Scene& sc, const Vec3& d) {
  const double up = std::max(d.z, 0.0);
  const double t = std::sqrt(up);
  Vec3 c = sc.sky_horizon * (1 - t) + sc.sky_zenith * t;
  const double cs = std::max(0.0, dot(d, sc.sun.direction));
  const double glow = 0.12 * std::pow(cs, 8) + 2.0 * std::pow(cs, 400);
  return c + Vec3{1.0, 0.95, 0.85} * (glow * sc.sun.intensity);
}

}  // namespace

SurfaceSample sample_surface(const Scene& sc, const Hit& hit, const Vec3& p) {
  SurfaceSample s;
  if (hit.kind == HitKind::ground) {
    s.albedo = ground_albedo(sc, p, s.reflectivity);
    return s;
  }
  const Primitive& q = sc.primitives[size_t(hit.primitive)];
  s.reflectivity = kReflectivity[int(q.material)];
  const Vec3 l = hit.local;
  const Vec3 nl = q.dir_to_local(hit.normal);
  const uint64_t ts = q.texture_seed;
  switch (q.material) {
    case Material::building: {
      if (nl.z > 0.5) {  // flat roof
        s.albedo = Vec3{0.28, 0.27, 0.26} * (0.85 + 0.3 * value_noise(l.x, l.y, ts));
        break;
      }
      // Facade in metric UV: u along the wall from its corner, v = height above the street.
      const bool x_face = std::abs(nl.x) > std::abs(nl.y);
      const double u = (x_face ? l.y + q.half.y : l.x + q.half.x);
      const double v = p.z - q.base_z;
      const double ww = q.window_width, gap = 0.8 * ww + 0.6, cell = ww + gap;
      const double fu = std::fmod(u + 1000 * cell, cell), fv = std::fmod(v + 1000.0 * q.floor_height, double(q.floor_height));
      const int64_t col = int64_t(std::floor(u / cell)), floor_ix = int64_t(std::floor(v / q.floor_height));
      const bool window = v > q.floor_height && fu > gap / 2 && fu < gap / 2 + ww && fv > 0.9 && fv < 2.3;
      const bool door = v >= 0 && v < 2.2 && std::fmod(u + 1200.0, 12.0) > 5.0 && std::fmod(u + 1200.0, 12.0) < 6.3;
      if (window) {
        const double lit = lattice_hash(col, floor_ix, 1, ts) > 0.85 ? 3.0 : 1.0;
        s.albedo = q.color2 * lit;
        s.reflectivity = 0.1;
      } else if (door) {
        s.albedo = Vec3{0.18, 0.11, 0.07};
      } else {
        s.albedo = q.color * (0.88 + 0.24 * value_noise(u * 0.5, v * 0.5, ts));
      }
      break;
    }
    case Material::car_glass:
      if (nl.z > 0.5) {
        s.albedo = q.color2;  // cabin roof keeps the paint
        s.reflectivity = kReflectivity[int(Material::car_paint)];
      } else {
        s.albedo = q.color;
        s.glass = true;
      }
      break;
    case Material::tire: {
      const double r2 = l.x * l.x + l.z * l.z;
      s.albedo = (std::abs(nl.y) > 0.5 && r2 < 0.25 * q.half.x * q.half.x) ? Vec3{0.3, 0.3, 0.32} : q.color;
      break;
    }
    case Material::trunk:
      s.albedo = q.color * (0.75 + 0.5 * value_noise(std::atan2(l.y, l.x) * 3, l.z * 0.6, ts));
      break;
    case Material::foliage:
      s.albedo = q.color * (0.55 + 0.9 * fbm2(l.x + 0.7 * l.z, l.y - 0.7 * l.z, 0.35, ts));
      break;
    case Material::pedestrian: {
      const double z = l.z + q.half.z;  // height above the feet
      if (z > 2 * q.half.z - 0.25) s.albedo = Vec3{0.55, 0.4, 0.3};  // head
      else if (z < 0.85) s.albedo = q.color2;                        // legs
      else s.albedo = q.color;
      break;
    }
    case Material::cone:
      s.albedo = std::abs(l.z) < 0.08 ? Vec3{0.8, 0.8, 0.8} : q.color;
      break;
    case Material::barrier:
      s.albedo = std::fmod(l.x + l.z + 100.0, 0.6) < 0.3 ? Vec3{0.7, 0.08, 0.05} : q.color;
      break;
    default:
      s.albedo = q.color;
      break;
  }
  return s;
}

void camera_ray(const CameraModel& c, double u, double v, Vec3& origin, Vec3& direction) {
  const Vec3 d_cam = normalized(Vec3{(u - c.cx) / c.fx, (v - c.cy) / c.fy, 1.0});
  origin = c.cam_to_ego.t;
  direction = c.cam_to_ego.rotate(d_cam);
}

Tensor render_camera(const RayCaster& caster, const CameraModel& cam, uint64_t camera_key, const RenderOptions& options) {
  const Scene& sc = caster.scene();
  const int W = cam.width, H = cam.height, S = std::max(1, options.ssaa);
  // Per-camera look (domain.md 5.5.5): exposure x U(0.85, 1.15) around a base that keeps a
  // sunlit grey surface mid-grey, white balance +-5 %, vignetting, noise sigma 1-3 / 255.
  Rng rng(mix64(camera_key, 0xCA3));
  const double exposure = rng.uniform(0.85, 1.15) * 0.9 / (0.7 * sc.sun.intensity + sc.sun.ambient);
  const Vec3 wb{1 + rng.symmetric(0.05), 1 + rng.symmetric(0.05), 1 + rng.symmetric(0.05)};
  const double vignette = rng.uniform(0.1, 0.3);
  const double sigma = rng.uniform(1, 3) / 255.0;
  const uint64_t noise_key = mix64(camera_key, 0x401);

  Tensor out = empty({3, H, W}, DType::u8);
  uint8_t* px = out.data<uint8_t>();
  const Vec3 sun = sc.sun.direction;
  const Vec3 o_ego = cam.cam_to_ego.t;
  const Vec3 o = sc.ego_to_world.apply(o_ego);
  const double inv_s2 = 1.0 / (S * S);
  // Rows in parallel: every pixel depends only on its own rays and its own Philox counter, so the
  // image is the same for any thread count. Dynamic: sky rows cost a fraction of ground rows.
#pragma omp parallel for schedule(dynamic, 1)
  for (int j = 0; j < H; ++j)
    for (int i = 0; i < W; ++i) {
      Vec3 acc{0, 0, 0};
      for (int b = 0; b < S; ++b)
        for (int a = 0; a < S; ++a) {
          Vec3 oe, de;
          camera_ray(cam, i + (a + 0.5) / S, j + (b + 0.5) / S, oe, de);
          const Vec3 d = sc.ego_to_world.rotate(de);
          const Hit hit = caster.intersect(o, d, options.max_distance);
          Vec3 c;
          if (hit.kind == HitKind::none) {
            c = sky_colour(sc, d);
          } else {
            const Vec3 p = o + d * hit.t;
            const SurfaceSample surf = sample_surface(sc, hit, p);
            const double ndl = dot(hit.normal, sun);
            double direct = 0;
            if (ndl > 0 && !caster.occluded(p + hit.normal * 2e-3, sun, 200.0)) direct = ndl * sc.sun.intensity;
            const double sky_light = sc.sun.ambient * (0.7 + 0.3 * hit.normal.z);
            c = surf.albedo * (direct + sky_light);
            const double fog = 1.0 - std::exp(-hit.t / sc.fog_distance);
            c = c * (1 - fog) + sc.sky_horizon * fog;
          }
          acc = acc + c;
        }
      acc = acc * inv_s2;
      // Camera: exposure, white balance, vignetting (in linear light), gamma 2.2, noise, 8 bit.
      const double ru = (i + 0.5) / W - 0.5, rv = (j + 0.5) / H - 0.5;
      const double vig = 1.0 - vignette * 2.0 * (ru * ru + rv * rv);
      const auto r = philox4x32(noise_key, uint64_t(j) * uint64_t(W) + uint64_t(i));
      const double u1 = (double(r[0] >> 8) + 1.0) * (1.0 / 16777217.0), u2 = unit_from_u32(r[1]);
      const double rad = std::sqrt(-2.0 * std::log(u1));
      const double noise[3] = {rad * std::cos(2 * kPi * u2), rad * std::sin(2 * kPi * u2), normal_from_u32(r[2], r[3])};
      const double lin[3] = {acc.x * wb.x, acc.y * wb.y, acc.z * wb.z};
      for (int ch = 0; ch < 3; ++ch) {
        const double e = std::max(0.0, lin[ch] * exposure * vig);
        const double g = std::pow(e, 1.0 / 2.2) + sigma * noise[ch];
        px[size_t(ch) * size_t(H * W) + size_t(j * W + i)] = uint8_t(std::lround(std::clamp(g, 0.0, 1.0) * 255.0));
      }
    }
  return out;
}

Tensor render_depth(const RayCaster& caster, const CameraModel& cam, double max_distance) {
  const Scene& sc = caster.scene();
  Tensor out = zeros({cam.height, cam.width}, DType::f32);
  float* dp = out.data<float>();
  const Vec3 o = sc.ego_to_world.apply(cam.cam_to_ego.t);
  const Mat3 ego_to_cam = cam.cam_to_ego.R.transposed();
#pragma omp parallel for schedule(dynamic, 1)
  for (int j = 0; j < cam.height; ++j)
    for (int i = 0; i < cam.width; ++i) {
      Vec3 oe, de;
      camera_ray(cam, i + 0.5, j + 0.5, oe, de);
      const Hit hit = caster.intersect(o, sc.ego_to_world.rotate(de), max_distance);
      if (hit.kind != HitKind::none) dp[j * cam.width + i] = float(hit.t * (ego_to_cam * de).z);
    }
  return out;
}

}  // namespace vigt::synth
