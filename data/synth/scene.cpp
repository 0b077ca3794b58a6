#include "data/synth/scene.h"

#include <algorithm>
#include <cmath>

namespace vigt::synth {

// ---------------------------------------------------------------------------------------------
// Primitive

bool Primitive::contains(const Vec3& p) const {
  const Vec3 l = to_local(p);
  switch (shape) {
    case ShapeKind::box:
      return std::abs(l.x) <= half.x && std::abs(l.y) <= half.y && std::abs(l.z) <= half.z;
    case ShapeKind::cylinder_z:
      return l.x * l.x + l.y * l.y <= half.x * half.x && std::abs(l.z) <= half.z;
    case ShapeKind::cylinder_y:
      return l.x * l.x + l.z * l.z <= half.x * half.x && std::abs(l.y) <= half.y;
    case ShapeKind::ellipsoid: {
      const double a = l.x / half.x, b = l.y / half.y, c = l.z / half.z;
      return a * a + b * b + c * c <= 1.0;
    }
  }
  return false;
}

int Primitive::classify(const Vec3& p, double m) const {
  const Vec3 l = to_local(p);
  switch (shape) {
    case ShapeKind::box: {
      const double ax = std::abs(l.x), ay = std::abs(l.y), az = std::abs(l.z);
      if (ax > half.x + m || ay > half.y + m || az > half.z + m) return -1;
      if (ax <= half.x - m && ay <= half.y - m && az <= half.z - m) return 1;
      return 0;
    }
    case ShapeKind::cylinder_z:
    case ShapeKind::cylinder_y: {
      const bool vertical = shape == ShapeKind::cylinder_z;
      const double r = std::sqrt(vertical ? l.x * l.x + l.y * l.y : l.x * l.x + l.z * l.z);
      const double a = std::abs(vertical ? l.z : l.y), h = vertical ? half.z : half.y;
      if (r > half.x + m || a > h + m) return -1;
      if (r <= half.x - m && a <= h - m) return 1;
      return 0;
    }
    case ShapeKind::ellipsoid:
      return 0;
  }
  return 0;
}

Vec3 Primitive::closest_point(const Vec3& p) const {
  const Vec3 l = to_local(p);
  Vec3 q = l;
  switch (shape) {
    case ShapeKind::box:
      q = {std::clamp(l.x, -half.x, half.x), std::clamp(l.y, -half.y, half.y), std::clamp(l.z, -half.z, half.z)};
      break;
    case ShapeKind::cylinder_z: {
      const double r = std::hypot(l.x, l.y), s = r > half.x ? half.x / r : 1.0;
      q = {l.x * s, l.y * s, std::clamp(l.z, -half.z, half.z)};
      break;
    }
    case ShapeKind::cylinder_y: {
      const double r = std::hypot(l.x, l.z), s = r > half.x ? half.x / r : 1.0;
      q = {l.x * s, std::clamp(l.y, -half.y, half.y), l.z * s};
      break;
    }
    case ShapeKind::ellipsoid: {
      const double A[3] = {half.x * half.x, half.y * half.y, half.z * half.z}, y[3] = {l.x, l.y, l.z};
      if (y[0] * y[0] / A[0] + y[1] * y[1] / A[1] + y[2] * y[2] / A[2] <= 1.0) break;
      // Outside: q_i = A_i y_i / (A_i + t) with t >= 0 the root of f(t) = sum A_i y_i^2 / (A_i + t)^2 - 1.
      // f is convex and decreasing on t >= 0 with f(0) > 0, so Newton from t = 0 rises
      // monotonically to the root without overshooting.
      double t = 0;
      for (int it = 0; it < 100; ++it) {
        double f = -1, df = 0;
        for (int i = 0; i < 3; ++i) {
          const double d = A[i] + t, w = A[i] * y[i] * y[i] / (d * d);
          f += w, df -= 2 * w / d;
        }
        const double step = -f / df;
        t += step;
        if (step <= 1e-14 * (1 + t)) break;
      }
      q = {A[0] * y[0] / (A[0] + t), A[1] * y[1] / (A[1] + t), A[2] * y[2] / (A[2] + t)};
      break;
    }
  }
  if (q.x == l.x && q.y == l.y && q.z == l.z) return p;  // inside: exactly itself, no round trip
  return center + dir_to_world(q);
}

void Primitive::world_bounds(Vec3& lo, Vec3& hi) const {
  // Local half extents of the bounding box in the primitive frame, then rotated about z.
  double ex = half.x, ey = half.y, ez = half.z;
  if (shape == ShapeKind::cylinder_z) ey = half.x;
  if (shape == ShapeKind::cylinder_y) ez = half.x;
  const double wx = std::abs(cos_yaw) * ex + std::abs(sin_yaw) * ey;
  const double wy = std::abs(sin_yaw) * ex + std::abs(cos_yaw) * ey;
  lo = {center.x - wx, center.y - wy, center.z - ez};
  hi = {center.x + wx, center.y + wy, center.z + ez};
}

// ---------------------------------------------------------------------------------------------
// Ground

double Ground::base(double x, double y) const {
  double h = slope_x * x + slope_y * y + offset;
  for (const Wave& w : waves) h += w.amp * std::sin(w.kx * x + w.ky * y + w.phase);
  return h;
}

int Ground::road_at(double x, double y) const {
  for (size_t i = 0; i < roads.size(); ++i)
    if (std::abs(roads[i].lat_of(x, y)) < 0.5 * roads[i].width) return int(i);
  return -1;
}

void Ground::base_gradient(double x, double y, double& gx, double& gy) const {
  gx = slope_x, gy = slope_y;
  for (const Wave& w : waves) {
    const double c = w.amp * std::cos(w.kx * x + w.ky * y + w.phase);
    gx += c * w.kx, gy += c * w.ky;
  }
}

double Ground::relief(double x, double y) const {
  // Crown: a parabola, `crown` at the centre line, 0 at the kerbs. Where two roads overlap (an
  // intersection) the higher crown wins, which keeps the surface continuous across the edge.
  double rise = -1;
  for (const Road& r : roads) {
    const double half = 0.5 * r.width, lat = r.lat_of(x, y);
    if (std::abs(lat) < half) {
      const double q = lat / half;
      rise = std::max(rise, crown * (1.0 - q * q));
    }
  }
  return rise >= 0 ? rise : curb;
}

double Ground::height(double x, double y) const { return base(x, y) + relief(x, y); }

GroundRegion Ground::region(double x, double y) const {
  if (road_at(x, y) >= 0) return GroundRegion::road;
  for (const Road& r : roads) {
    const double lat = r.lat_of(x, y), half = 0.5 * r.width;
    if ((lat >= half && lat < half + r.sidewalk_left) || (lat <= -half && lat > -half - r.sidewalk_right))
      return GroundRegion::sidewalk;
  }
  return GroundRegion::terrain;
}

// ---------------------------------------------------------------------------------------------
// Scene grammar

namespace {

// 2-D placement map over the world (0.5 m cells): rejection sampling keeps objects apart.
class PlacementMap {
 public:
  explicit PlacementMap(double half_extent) : half_(half_extent), n_(int(std::ceil(2 * half_extent / kCell))) {
    cells_.assign(size_t(n_) * size_t(n_), 0);
  }
  // A rotated rectangle (centre, unit direction (c, s), half sizes) grown by `margin`.
  bool free(double cx, double cy, double c, double s, double hx, double hy, double margin) const {
    return visit(cx, cy, c, s, hx + margin, hy + margin, [&](size_t i) { return cells_[i] == 0; });
  }
  void mark(double cx, double cy, double c, double s, double hx, double hy) {
    visit(cx, cy, c, s, hx, hy, [&](size_t i) { cells_[i] = 1; return true; });
  }

 private:
  static constexpr double kCell = 0.5;
  template <typename F>
  bool visit(double cx, double cy, double c, double s, double hx, double hy, F f) const {
    const double wx = std::abs(c) * hx + std::abs(s) * hy, wy = std::abs(s) * hx + std::abs(c) * hy;
    const int x0 = cell(cx - wx), x1 = cell(cx + wx), y0 = cell(cy - wy), y1 = cell(cy + wy);
    for (int ix = x0; ix <= x1; ++ix)
      for (int iy = y0; iy <= y1; ++iy) {
        if (ix < 0 || iy < 0 || ix >= n_ || iy >= n_) continue;  // outside the map: unconstrained
        // Cell centre inside the rectangle (grown by half a cell so thin objects still mark one).
        const double px = -half_ + (ix + 0.5) * kCell - cx, py = -half_ + (iy + 0.5) * kCell - cy;
        const double lx = c * px + s * py, ly = -s * px + c * py;
        if (std::abs(lx) > hx + 0.5 * kCell || std::abs(ly) > hy + 0.5 * kCell) continue;
        if (!f(size_t(ix) * size_t(n_) + size_t(iy))) return false;
      }
    return true;
  }
  int cell(double v) const { return int(std::floor((v + half_) / kCell)); }
  double half_;
  int n_;
  std::vector<uint8_t> cells_;
};

Vec3 jitter_colour(Rng& rng, Vec3 base, double rel) {
  return {base.x * (1 + rng.symmetric(rel)), base.y * (1 + rng.symmetric(rel)), base.z * (1 + rng.symmetric(rel))};
}

Primitive make(ShapeKind shape, Material m, uint8_t semantic, Vec3 centre, double yaw, Vec3 half, Vec3 colour,
               Rng& rng) {
  Primitive p;
  p.shape = shape;
  p.material = m;
  p.semantic = semantic;
  p.center = centre;
  p.cos_yaw = std::cos(yaw);
  p.sin_yaw = std::sin(yaw);
  p.half = half;
  p.color = colour;
  p.texture_seed = uint32_t(rng.integer(0, 0x7fffffff));
  p.base_z = centre.z - half.z;
  return p;
}

// Lowest and highest ground under a rectangle footprint (corners, edge midpoints and centre).
void ground_range(const Ground& g, double cx, double cy, double c, double s, double hx, double hy, double& lo,
                  double& hi) {
  lo = 1e9, hi = -1e9;
  for (int i = -1; i <= 1; ++i)
    for (int j = -1; j <= 1; ++j) {
      const double lx = i * hx, ly = j * hy;
      const double h = g.height(cx + c * lx - s * ly, cy + s * lx + c * ly);
      lo = std::min(lo, h), hi = std::max(hi, h);
    }
}

const Vec3 kCarPaints[] = {{0.6, 0.6, 0.62}, {0.05, 0.05, 0.06}, {0.7, 0.05, 0.04}, {0.08, 0.15, 0.5},
                           {0.75, 0.75, 0.72}, {0.3, 0.32, 0.35}, {0.1, 0.3, 0.12}, {0.7, 0.5, 0.1}};
const Vec3 kFacades[] = {{0.55, 0.45, 0.35}, {0.6, 0.58, 0.52}, {0.35, 0.2, 0.15}, {0.7, 0.68, 0.6},
                         {0.4, 0.42, 0.45}, {0.62, 0.5, 0.38}};
const Vec3 kClothes[] = {{0.1, 0.1, 0.12}, {0.5, 0.1, 0.1}, {0.1, 0.2, 0.45}, {0.6, 0.55, 0.4}, {0.2, 0.35, 0.2}};

void add_car(Scene& sc, Rng& rng, double x, double y, double yaw, double L, double W, double H, bool truck) {
  const Ground& g = sc.ground;
  const double z0 = g.height(x, y);
  const double c = std::cos(yaw), s = std::sin(yaw);
  auto at = [&](double lx, double ly, double z) { return Vec3{x + c * lx - s * ly, y + s * lx + c * ly, z}; };
  const Vec3 paint = jitter_colour(rng, kCarPaints[rng.integer(0, 7)], 0.1);
  const uint8_t sem = truck ? label::truck : label::car;
  const double clearance = truck ? 0.45 : 0.25;
  const Vec3 glass{0.03, 0.035, 0.045};
  if (truck) {
    const double cab = rng.uniform(1.8, 2.4);
    const double cargo = L - cab - 0.1;
    const Vec3 cargo_colour = jitter_colour(rng, Vec3{0.75, 0.75, 0.75}, 0.15);
    sc.primitives.push_back(make(ShapeKind::box, Material::car_paint, sem, at(-L / 2 + cargo / 2, 0, z0 + (clearance + H) / 2), yaw,
                                 {cargo / 2, W / 2, (H - clearance) / 2}, cargo_colour, rng));
    const double cab_h = 0.8 * H;
    sc.primitives.push_back(make(ShapeKind::box, Material::car_paint, sem, at(L / 2 - cab / 2, 0, z0 + (clearance + cab_h * 0.6) / 2), yaw,
                                 {cab / 2, W / 2, (cab_h * 0.6 - clearance) / 2}, paint, rng));
    sc.primitives.push_back(make(ShapeKind::box, Material::car_glass, sem, at(L / 2 - cab / 2, 0, z0 + cab_h * 0.8), yaw,
                                 {cab / 2 * 0.95, W / 2 * 0.97, cab_h * 0.2}, glass, rng));
  } else {
    const double body_top = clearance + 0.55 * (H - clearance);
    sc.primitives.push_back(make(ShapeKind::box, Material::car_paint, sem, at(0, 0, z0 + (clearance + body_top) / 2), yaw,
                                 {L / 2, W / 2, (body_top - clearance) / 2}, paint, rng));
    const double cabin = rng.uniform(0.48, 0.6) * L;
    Primitive cab = make(ShapeKind::box, Material::car_glass, sem, at(-0.06 * L, 0, z0 + (body_top + H) / 2), yaw,
                         {cabin / 2, 0.45 * W, (H - body_top) / 2}, glass, rng);
    cab.color2 = paint;  // the cabin roof keeps the body paint
    sc.primitives.push_back(cab);
  }
  const double r = truck ? rng.uniform(0.45, 0.52) : rng.uniform(0.3, 0.37);
  const double inset = truck ? 0.5 : 0.3;
  const int axles = truck ? 3 : 2;
  for (int a = 0; a < axles; ++a) {
    const double lx = (L / 2 - r - inset) - a * (L - 2 * (r + inset)) / (axles - 1);
    for (int side = -1; side <= 1; side += 2)
      sc.primitives.push_back(make(ShapeKind::cylinder_y, Material::tire, sem, at(lx, side * (W / 2 - 0.12), z0 + r), yaw,
                                   {r, 0.12, r}, Vec3{0.03, 0.03, 0.03}, rng));
  }
  (truck ? sc.num_trucks : sc.num_cars)++;
}

}  // namespace

Scene generate_scene(uint64_t sample_seed) {
  Scene sc;
  sc.seed = sample_seed;
  Rng rng(mix64(sample_seed, 0x5CE7E));
  Ground& g = sc.ground;

  // --- ground: slope up to +-2 deg, 3 waves with 20-60 m wavelengths and 0.1-0.6 m total amplitude.
  const double slope = std::tan(deg2rad(rng.uniform(0, 2))), slope_dir = rng.uniform(0, 2 * kPi);
  g.slope_x = slope * std::cos(slope_dir), g.slope_y = slope * std::sin(slope_dir);
  const double amp_total = rng.uniform(0.1, 0.6);
  double amp_left = amp_total;
  for (int i = 0; i < 3; ++i) {
    const double a = i == 2 ? amp_left : amp_left * rng.uniform(0.3, 0.7);
    amp_left -= a;
    const double k = 2 * kPi / rng.uniform(20, 60), dir = rng.uniform(0, 2 * kPi);
    // Waves are peak to peak `a`, so amplitude a/2.
    g.waves.push_back({k * std::cos(dir), k * std::sin(dir), 0.5 * a, rng.uniform(0, 2 * kPi)});
  }
  g.crown = rng.uniform(0.03, 0.12);
  g.curb = rng.uniform(0.12, 0.2);

  // --- roads: the main road along world x, the ego in one of its lanes; sometimes a cross street.
  Road main;
  main.width = rng.uniform(6, 14);
  main.lanes = std::max(2, int(std::lround(main.width / rng.uniform(3.0, 3.7))));
  main.sidewalk_left = rng.uniform(2, 5), main.sidewalk_right = rng.uniform(2, 5);
  main.solid_centre = rng.bernoulli(0.4);
  const double lane_w = main.width / main.lanes;
  const int ego_lane = int(rng.integer(0, main.lanes - 1));
  main.oy = -(-0.5 * main.width + (ego_lane + 0.5) * lane_w);  // lat(0, 0) = that lane's centre
  g.roads.push_back(main);
  if (rng.bernoulli(0.45)) {
    Road cross;
    cross.cross = true;
    const double skew = deg2rad(rng.symmetric(12));
    cross.ux = -std::sin(skew), cross.uy = std::cos(skew);  // ~perpendicular to the main road
    cross.ox = rng.symmetric(35), cross.oy = 0;
    if (std::abs(cross.ox) < 12) cross.ox = cross.ox < 0 ? cross.ox - 12 : cross.ox + 12;  // not under the ego
    cross.width = rng.uniform(6, 12);
    cross.lanes = 2;
    cross.crosswalks = rng.bernoulli(0.7);
    cross.sidewalk_left = rng.uniform(2, 4), cross.sidewalk_right = rng.uniform(2, 4);
    g.roads.push_back(cross);
  }
  // Ground bounds: h(0,0) = 0 by `offset`; the world spans |x|, |y| <= ~85 m from the ego.
  g.offset = 0;
  g.offset = -g.height(0, 0);
  double wave_amp = 0, wave_grad = 0;
  for (const auto& w : g.waves) wave_amp += w.amp, wave_grad += w.amp * std::hypot(w.kx, w.ky);
  const double reach = 90;
  g.h_min = g.offset - slope * reach * 1.4143 - wave_amp - 0.01;
  g.h_max = g.offset + slope * reach * 1.4143 + wave_amp + std::max(g.crown, g.curb) + 0.01;
  double crown_grad = 0;
  for (const Road& r : g.roads) crown_grad = std::max(crown_grad, 4 * g.crown / r.width);  // d/dlat at the kerb
  g.lipschitz = slope + wave_grad + crown_grad;

  // --- ego pose on the road: yaw relative to the road, suspension pitch/roll (+-1 deg).
  const double ego_yaw = deg2rad(rng.symmetric(4)), pitch = deg2rad(rng.symmetric(1)), roll = deg2rad(rng.symmetric(1));
  sc.ego_to_world.R = rot_z(ego_yaw) * rot_y(pitch) * rot_x(roll);
  sc.ego_to_world.t = {0, 0, 0};
  sc.world_to_ego = sc.ego_to_world.inverse();

  PlacementMap occ(sc.world_half_extent + 4);
  {  // Ego box x in [-1, 3.5], |y| < 1 plus a 2 m margin stays empty.
    const Vec3 c = sc.ego_to_world.apply({1.25, 0, 0});
    occ.mark(c.x, c.y, std::cos(ego_yaw), std::sin(ego_yaw), 2.25 + 2, 1 + 2);
  }
  auto region_is = [&](double cx, double cy, double c, double s, double hx, double hy, GroundRegion want, bool exact) {
    // All 9 probe points of the footprint in `want` (or, with exact=false, none on the road).
    for (int i = -1; i <= 1; ++i)
      for (int j = -1; j <= 1; ++j) {
        const double lx = i * hx, ly = j * hy;
        const GroundRegion r = g.region(cx + c * lx - s * ly, cy + s * lx + c * ly);
        if (exact ? r != want : r == GroundRegion::road) return false;
      }
    return true;
  };
  const double E = sc.world_half_extent;
  auto in_world = [&](double x, double y) { return std::abs(x) <= E && std::abs(y) <= E; };

  // --- buildings along both sides of every road: gaps 0-10 m, frontage 6-25 m, depth 8-20 m,
  // heights 3-25 m, set back behind the sidewalk by a 0-3 m grass strip.
  for (const Road& r : g.roads) {
    const double heading = std::atan2(r.uy, r.ux);
    for (int side = -1; side <= 1; side += 2) {
      const double setback = 0.5 * r.width + (side > 0 ? r.sidewalk_left : r.sidewalk_right) + rng.uniform(0, 3);
      double s = -E - 10 + rng.uniform(0, 8);
      while (s < E + 10) {
        const double frontage = rng.uniform(6, 25), depth = rng.uniform(8, 20), height = rng.uniform(3, 25);
        const double lat = side * (setback + rng.uniform(0, 1.5) + depth / 2);
        const double sc_ = s + frontage / 2;
        const double cx = r.ox + r.ux * sc_ - r.uy * lat, cy = r.oy + r.uy * sc_ + r.ux * lat;
        const double c = std::cos(heading), sn = std::sin(heading);
        if (in_world(cx, cy) && region_is(cx, cy, c, sn, frontage / 2, depth / 2, GroundRegion::terrain, true) &&
            occ.free(cx, cy, c, sn, frontage / 2, depth / 2, 0.5)) {
          double lo, hi;
          ground_range(g, cx, cy, c, sn, frontage / 2, depth / 2, lo, hi);
          const double bottom = lo - 0.5, top = hi + height;
          Primitive b = make(ShapeKind::box, Material::building, label::manmade, {cx, cy, (bottom + top) / 2}, heading,
                             {frontage / 2, depth / 2, (top - bottom) / 2}, jitter_colour(rng, kFacades[rng.integer(0, 5)], 0.12), rng);
          b.floor_height = float(rng.uniform(2.8, 3.6));
          b.window_width = float(rng.uniform(0.7, 2.0));
          b.base_z = hi;
          b.color2 = jitter_colour(rng, rng.bernoulli(0.5) ? Vec3{0.05, 0.07, 0.1} : Vec3{0.15, 0.17, 0.2}, 0.2);  // windows
          sc.primitives.push_back(b);
          occ.mark(cx, cy, c, sn, frontage / 2, depth / 2);
          ++sc.num_buildings;
        }
        s += frontage + rng.uniform(0, 10);
      }
    }
  }

  // A random point on a road's sidewalk band (lat offset from the kerb in [a, b] metres).
  auto sidewalk_point = [&](const Road& r, double a, double b, double& x, double& y, double& heading) {
    const int side = rng.bernoulli(0.5) ? 1 : -1;
    const double sw = side > 0 ? r.sidewalk_left : r.sidewalk_right;
    const double lat = side * (0.5 * r.width + std::min(a + rng.uniform(0, b - a), sw - 0.2));
    const double s = rng.symmetric(E);
    x = r.ox + r.ux * s - r.uy * lat, y = r.oy + r.uy * s + r.ux * lat;
    heading = std::atan2(r.uy, r.ux);
  };
  auto pick_road = [&]() -> const Road& { return g.roads[size_t(rng.integer(0, int64_t(g.roads.size()) - 1))]; };

  // --- trees: trunk + ellipsoid canopy (r 1.2-3 m, base 2-3 m), on sidewalks or terrain.
  const int trees = int(rng.integer(4, 20));
  for (int i = 0, tries = 0; i < trees && tries < trees * 10; ++tries) {
    double x, y, hd;
    const Road& r = pick_road();
    sidewalk_point(r, 0.6, 6.0, x, y, hd);
    const double cr = rng.uniform(1.2, 3.0), trunk_r = rng.uniform(0.15, 0.3), base = rng.uniform(2, 3);
    if (!in_world(x, y) || g.region(x, y) == GroundRegion::road || !occ.free(x, y, 1, 0, trunk_r, trunk_r, 0.5) ||
        !occ.free(x, y, 1, 0, cr * 0.6, cr * 0.6, 0))
      continue;
    const double z0 = g.height(x, y), rz = cr * rng.uniform(0.8, 1.25);
    const double trunk_top = base + rz * 0.6;
    sc.primitives.push_back(make(ShapeKind::cylinder_z, Material::trunk, label::vegetation, {x, y, z0 - 0.3 + (trunk_top + 0.3) / 2}, 0,
                                 {trunk_r, trunk_r, (trunk_top + 0.3) / 2}, jitter_colour(rng, {0.25, 0.17, 0.1}, 0.15), rng));
    sc.primitives.push_back(make(ShapeKind::ellipsoid, Material::foliage, label::vegetation, {x, y, z0 + base + rz}, rng.uniform(0, kPi),
                                 {cr, cr * rng.uniform(0.85, 1.0), rz}, jitter_colour(rng, {0.12, 0.3, 0.08}, 0.25), rng));
    occ.mark(x, y, 1, 0, cr * 0.6, cr * 0.6);
    ++sc.num_trees, ++i;
  }

  // --- poles (street lights, signs): r 0.08-0.2 m, h 3-9 m, near the kerb; optional sign or arm.
  const int poles = int(rng.integer(4, 16));
  for (int i = 0, tries = 0; i < poles && tries < poles * 10; ++tries) {
    double x, y, hd;
    const Road& r = pick_road();
    sidewalk_point(r, 0.3, 0.9, x, y, hd);
    const double pr = rng.uniform(0.08, 0.2), h = rng.uniform(3, 9);
    if (!in_world(x, y) || !occ.free(x, y, 1, 0, pr, pr, 0.4)) continue;
    const double z0 = g.height(x, y);
    sc.primitives.push_back(make(ShapeKind::cylinder_z, Material::pole, label::manmade, {x, y, z0 - 0.2 + (h + 0.2) / 2}, 0,
                                 {pr, pr, (h + 0.2) / 2}, jitter_colour(rng, {0.35, 0.36, 0.38}, 0.2), rng));
    const double kind = rng.uniform();
    if (kind < 0.45) {  // a sign plate facing along the road
      const double sh = rng.uniform(0.4, 0.9);
      sc.primitives.push_back(make(ShapeKind::box, Material::sign, label::manmade, {x, y, z0 + h - sh / 2}, hd,
                                   {0.04, sh / 2, sh / 2}, jitter_colour(rng, rng.bernoulli(0.5) ? Vec3{0.7, 0.1, 0.08} : Vec3{0.1, 0.25, 0.6}, 0.1), rng));
    } else if (kind < 0.75) {  // a street-light arm reaching over the road
      const double arm = rng.uniform(1.0, 2.5);
      const double lat_sign = g.roads[0].lat_of(x, y) > 0 ? -1 : 1;
      const double ax = x - r.uy * lat_sign * arm / 2, ay = y + r.ux * lat_sign * arm / 2;
      sc.primitives.push_back(make(ShapeKind::box, Material::pole, label::manmade, {ax, ay, z0 + h - 0.08}, hd + kPi / 2,
                                   {arm / 2, 0.08, 0.08}, jitter_colour(rng, {0.35, 0.36, 0.38}, 0.2), rng));
    }
    occ.mark(x, y, 1, 0, pr, pr);
    ++sc.num_poles, ++i;
  }

  // --- cars: 10-40, parked along kerbs or driving in lanes; 10% trucks/vans at a larger scale.
  const int cars = int(rng.integer(10, 40));
  for (int i = 0, tries = 0; i < cars && tries < cars * 12; ++tries) {
    const Road& r = pick_road();
    const bool truck = rng.bernoulli(0.1);
    const double L = truck ? rng.uniform(5.5, 9) : rng.uniform(3.8, 5.2);
    const double W = truck ? rng.uniform(2.1, 2.5) : rng.uniform(1.7, 2.0);
    const double H = truck ? rng.uniform(2.4, 3.6) : rng.uniform(1.4, 1.9);
    const int lanes = std::max(1, r.lanes);
    const double lw = r.width / lanes;
    double lat;
    double heading = std::atan2(r.uy, r.ux);
    if (rng.bernoulli(0.55)) {  // parked at a kerb
      const int side = rng.bernoulli(0.5) ? 1 : -1;
      lat = side * (0.5 * r.width - W / 2 - rng.uniform(0.15, 0.45));
      if (rng.bernoulli(0.5)) heading += kPi;
      heading += deg2rad(rng.symmetric(3));
    } else {  // in a lane, right-hand traffic: lanes left of the centre drive the other way
      const int lane = int(rng.integer(0, lanes - 1));
      lat = -0.5 * r.width + (lane + 0.5) * lw + rng.symmetric(0.3);
      if (lat > 0) heading += kPi;
      heading += deg2rad(rng.symmetric(2));
    }
    const double s = rng.symmetric(E);
    const double x = r.ox + r.ux * s - r.uy * lat, y = r.oy + r.uy * s + r.ux * lat;
    const double c = std::cos(heading), sn = std::sin(heading);
    if (!in_world(x, y) || !region_is(x, y, c, sn, L / 2, W / 2, GroundRegion::road, true) ||
        !occ.free(x, y, c, sn, L / 2, W / 2, 0.4))
      continue;
    add_car(sc, rng, x, y, heading, L, W, H, truck);
    occ.mark(x, y, c, sn, L / 2, W / 2);
    ++i;
  }

  // --- pedestrians: cylinders r 0.25-0.35, h 1.5-1.9; mostly on sidewalks, some crossing.
  const int peds = int(rng.integer(3, 15));
  for (int i = 0, tries = 0; i < peds && tries < peds * 10; ++tries) {
    double x, y, hd;
    const Road& r = pick_road();
    if (rng.bernoulli(0.85)) {
      sidewalk_point(r, 0.4, 4.0, x, y, hd);
    } else {
      const double s = rng.symmetric(E), lat = rng.symmetric(0.5 * r.width - 0.5);
      x = r.ox + r.ux * s - r.uy * lat, y = r.oy + r.uy * s + r.ux * lat;
    }
    const double pr = rng.uniform(0.25, 0.35), h = rng.uniform(1.5, 1.9);
    if (!in_world(x, y) || !occ.free(x, y, 1, 0, pr, pr, 0.3)) continue;
    const double z0 = g.height(x, y);
    Primitive p = make(ShapeKind::cylinder_z, Material::pedestrian, label::pedestrian, {x, y, z0 + h / 2}, 0, {pr, pr, h / 2},
                       jitter_colour(rng, kClothes[rng.integer(0, 4)], 0.2), rng);
    p.color2 = jitter_colour(rng, kClothes[rng.integer(0, 4)], 0.2);  // trousers
    sc.primitives.push_back(p);
    occ.mark(x, y, 1, 0, pr, pr);
    ++sc.num_pedestrians, ++i;
  }

  // --- traffic cones (on the road by a kerb) and barriers (kerb side).
  const int cones = int(rng.integer(0, 6)), barriers = int(rng.integer(0, 3));
  for (int i = 0, tries = 0; i < cones + barriers && tries < (cones + barriers) * 10; ++tries) {
    const bool is_cone = i < cones;
    const Road& r = pick_road();
    const int side = rng.bernoulli(0.5) ? 1 : -1;
    const double lat = side * (0.5 * r.width - rng.uniform(0.4, 1.2)), s = rng.symmetric(E);
    const double x = r.ox + r.ux * s - r.uy * lat, y = r.oy + r.uy * s + r.ux * lat;
    const double heading = std::atan2(r.uy, r.ux);
    const double hx = is_cone ? 0.15 : rng.uniform(0.6, 1.0), hy = is_cone ? 0.15 : 0.15;
    if (!in_world(x, y) || !occ.free(x, y, std::cos(heading), std::sin(heading), hx, hy, 0.3)) continue;
    const double z0 = g.height(x, y);
    if (is_cone) {
      const double h = rng.uniform(0.5, 0.9);
      sc.primitives.push_back(make(ShapeKind::cylinder_z, Material::cone, label::traffic_cone, {x, y, z0 + h / 2}, 0,
                                   {0.15, 0.15, h / 2}, jitter_colour(rng, {0.85, 0.3, 0.03}, 0.1), rng));
      ++sc.num_cones;
    } else {
      const double h = rng.uniform(0.8, 1.1);
      sc.primitives.push_back(make(ShapeKind::box, Material::barrier, label::barrier, {x, y, z0 + h / 2}, heading,
                                   {hx, hy, h / 2}, jitter_colour(rng, {0.8, 0.78, 0.75}, 0.1), rng));
      ++sc.num_barriers;
    }
    occ.mark(x, y, std::cos(heading), std::sin(heading), hx, hy);
    ++i;
  }

  // --- light: sun elevation 20-70 deg, random azimuth; sky colours; weak fog.
  const double el = deg2rad(rng.uniform(20, 70)), az = rng.uniform(0, 2 * kPi);
  sc.sun.direction = {std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el)};
  sc.sun.intensity = rng.uniform(0.85, 1.25);
  sc.sun.ambient = rng.uniform(0.25, 0.4);
  sc.sky_zenith = jitter_colour(rng, {0.22, 0.38, 0.78}, 0.15);
  sc.sky_horizon = jitter_colour(rng, {0.72, 0.78, 0.88}, 0.08);
  sc.fog_distance = rng.uniform(250, 600);
  return sc;
}

}  // namespace vigt::synth
