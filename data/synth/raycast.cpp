#include "data/synth/raycast.h"

#include <algorithm>
#include <cmath>

namespace vigt::synth {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

// Interval of t where |o_a + t d_a| <= h (a slab); false when empty.
inline bool slab(double o, double d, double h, double& lo, double& hi) {
  if (std::abs(d) < 1e-14) {
    if (std::abs(o) > h) return false;
    lo = -kInf, hi = kInf;
    return true;
  }
  const double inv = 1.0 / d;
  double a = (-h - o) * inv, b = (h - o) * inv;
  if (a > b) std::swap(a, b);
  lo = a, hi = b;
  return true;
}

// Interval of t inside the infinite cylinder u^2 + v^2 <= r^2 (u, v: two local coordinates).
inline bool disc(double ou, double ov, double du, double dv, double r, double& lo, double& hi) {
  const double a = du * du + dv * dv, c = ou * ou + ov * ov - r * r;
  if (a < 1e-14) {
    if (c > 0) return false;
    lo = -kInf, hi = kInf;
    return true;
  }
  const double b = ou * du + ov * dv, disc2 = b * b - a * c;
  if (disc2 < 0) return false;
  const double s = std::sqrt(disc2);
  lo = (-b - s) / a, hi = (-b + s) / a;
  return true;
}

}  // namespace

double intersect_primitive(const Primitive& p, const Vec3& origin, const Vec3& dir, double t_min, double t_max,
                           Vec3* normal, Vec3* local) {
  const Vec3 o = p.to_local(origin), d = p.dir_to_local(dir);
  double t = kInf;
  Vec3 n;
  switch (p.shape) {
    case ShapeKind::box: {
      double lo[3], hi[3];
      if (!slab(o.x, d.x, p.half.x, lo[0], hi[0]) || !slab(o.y, d.y, p.half.y, lo[1], hi[1]) ||
          !slab(o.z, d.z, p.half.z, lo[2], hi[2]))
        return kInf;
      int axis = 0;
      double enter = lo[0];
      if (lo[1] > enter) enter = lo[1], axis = 1;
      if (lo[2] > enter) enter = lo[2], axis = 2;
      const double exit = std::min(hi[0], std::min(hi[1], hi[2]));
      if (enter > exit || enter <= t_min || enter > t_max) return kInf;
      t = enter;
      const double da = axis == 0 ? d.x : (axis == 1 ? d.y : d.z);
      n = {axis == 0 ? (da > 0 ? -1.0 : 1.0) : 0.0, axis == 1 ? (da > 0 ? -1.0 : 1.0) : 0.0,
           axis == 2 ? (da > 0 ? -1.0 : 1.0) : 0.0};
      break;
    }
    case ShapeKind::cylinder_z:
    case ShapeKind::cylinder_y: {
      const bool vertical = p.shape == ShapeKind::cylinder_z;
      double clo, chi, slo, shi;
      const bool in_disc = vertical ? disc(o.x, o.y, d.x, d.y, p.half.x, clo, chi) : disc(o.x, o.z, d.x, d.z, p.half.x, clo, chi);
      if (!in_disc) return kInf;
      const bool in_slab = vertical ? slab(o.z, d.z, p.half.z, slo, shi) : slab(o.y, d.y, p.half.y, slo, shi);
      if (!in_slab) return kInf;
      const double enter = std::max(clo, slo), exit = std::min(chi, shi);
      if (enter > exit || enter <= t_min || enter > t_max) return kInf;
      t = enter;
      const Vec3 q = o + d * t;
      if (clo >= slo) {  // entered through the curved side
        n = vertical ? Vec3{q.x, q.y, 0} : Vec3{q.x, 0, q.z};
        n = n * (1.0 / p.half.x);
      } else {  // through a cap
        const double da = vertical ? d.z : d.y;
        n = vertical ? Vec3{0, 0, da > 0 ? -1.0 : 1.0} : Vec3{0, da > 0 ? -1.0 : 1.0, 0};
      }
      break;
    }
    case ShapeKind::ellipsoid: {
      const Vec3 inv{1.0 / p.half.x, 1.0 / p.half.y, 1.0 / p.half.z};
      const Vec3 os = mul(o, inv), ds = mul(d, inv);
      const double a = dot(ds, ds), b = dot(os, ds), c = dot(os, os) - 1.0;
      const double disc2 = b * b - a * c;
      if (disc2 < 0) return kInf;
      const double enter = (-b - std::sqrt(disc2)) / a;
      if (enter <= t_min || enter > t_max) return kInf;
      t = enter;
      const Vec3 q = o + d * t;
      n = normalized(mul(q, mul(inv, inv)));
      break;
    }
  }
  if (normal) *normal = normalized(p.dir_to_world(n));
  if (local) *local = o + d * t;
  return t;
}

RayCaster::RayCaster(const Scene& scene) : scene_(scene) {
  // --- primitive grid over the primitives' bounds
  double xlo = -scene.world_half_extent, ylo = xlo, xhi = -xlo, yhi = -xlo;
  std::vector<Vec3> lo(scene.primitives.size()), hi(scene.primitives.size());
  for (size_t i = 0; i < scene.primitives.size(); ++i) {
    scene.primitives[i].world_bounds(lo[i], hi[i]);
    xlo = std::min(xlo, lo[i].x), ylo = std::min(ylo, lo[i].y), xhi = std::max(xhi, hi[i].x), yhi = std::max(yhi, hi[i].y);
  }
  Grid2D& g = prim_grid_;
  g.cell = 4;
  g.x0 = std::floor(xlo / g.cell) * g.cell, g.y0 = std::floor(ylo / g.cell) * g.cell;
  g.nx = int(std::ceil((xhi - g.x0) / g.cell)) + 1, g.ny = int(std::ceil((yhi - g.y0) / g.cell)) + 1;
  const size_t cells = size_t(g.nx) * size_t(g.ny);
  std::vector<int> count(cells, 0);
  cell_top_.assign(cells, -1e30f);
  auto range = [&](size_t i, int& ix0, int& ix1, int& iy0, int& iy1) {
    ix0 = std::max(0, int(std::floor((lo[i].x - g.x0) / g.cell))), ix1 = std::min(g.nx - 1, int(std::floor((hi[i].x - g.x0) / g.cell)));
    iy0 = std::max(0, int(std::floor((lo[i].y - g.y0) / g.cell))), iy1 = std::min(g.ny - 1, int(std::floor((hi[i].y - g.y0) / g.cell)));
  };
  for (size_t i = 0; i < scene.primitives.size(); ++i) {
    int ix0, ix1, iy0, iy1;
    range(i, ix0, ix1, iy0, iy1);
    for (int ix = ix0; ix <= ix1; ++ix)
      for (int iy = iy0; iy <= iy1; ++iy) {
        ++count[size_t(ix * g.ny + iy)];
        cell_top_[size_t(ix * g.ny + iy)] = std::max(cell_top_[size_t(ix * g.ny + iy)], float(hi[i].z) + 1e-3f);
      }
    global_top_ = std::max(global_top_, hi[i].z + 1e-3);
  }
  cell_start_.assign(cells + 1, 0);
  for (size_t c = 0; c < cells; ++c) cell_start_[c + 1] = cell_start_[c] + count[c];
  cell_items_.assign(size_t(cell_start_[cells]), 0);
  std::vector<int> fill(cell_start_.begin(), cell_start_.end() - 1);
  for (size_t i = 0; i < scene.primitives.size(); ++i) {
    int ix0, ix1, iy0, iy1;
    range(i, ix0, ix1, iy0, iy1);
    for (int ix = ix0; ix <= ix1; ++ix)
      for (int iy = iy0; iy <= iy1; ++iy) cell_items_[size_t(fill[size_t(ix * g.ny + iy)]++)] = int(i);
  }

  // --- ground grid: 4 m cells over +-128 m (camera rays that reach further see fog and sky).
  // Bounds from 3x3 samples per cell (2 m apart: every point lies within sqrt(2) m of one, so
  // within lipschitz * 1.5 of its value on smooth parts), widened by the crown and curb because a
  // kerb step can fall between samples.
  const Ground& gr = scene.ground;
  Grid2D& q = ground_grid_;
  q.cell = 4, q.x0 = -128, q.y0 = -128, q.nx = 64, q.ny = 64;
  ground_lo_.resize(size_t(q.nx * q.ny)), ground_hi_.resize(size_t(q.nx * q.ny));
  const double slack = gr.lipschitz * 1.5 + gr.crown + gr.curb + 1e-3;
  for (int ix = 0; ix < q.nx; ++ix)
    for (int iy = 0; iy < q.ny; ++iy) {
      double mn = kInf, mx = -kInf;
      for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) {
          const double h = gr.height(q.x0 + ix * q.cell + a * 2.0, q.y0 + iy * q.cell + b * 2.0);
          mn = std::min(mn, h), mx = std::max(mx, h);
        }
      ground_lo_[size_t(ix * q.ny + iy)] = float(mn - slack);
      ground_hi_[size_t(ix * q.ny + iy)] = float(mx + slack);
    }
}

Hit RayCaster::intersect_primitives(const Vec3& o, const Vec3& d, double t_max, double t_min) const {
  Hit best;
  best.t = t_max;
  bool found = false;
  prim_grid_.traverse(o, d, t_min, t_max, [&](int cell, double ta, double tb) {
    // Skip the cell when the ray stays above everything in it.
    const double top = cell_top_[size_t(cell)];
    if (o.z + d.z * ta > top && o.z + d.z * tb > top) return d.z < 0 || o.z + d.z * tb <= global_top_;
    for (int k = cell_start_[size_t(cell)]; k < cell_start_[size_t(cell) + 1]; ++k) {
      const int i = cell_items_[size_t(k)];
      Vec3 n, l;
      const double t = intersect_primitive(scene_.primitives[size_t(i)], o, d, t_min, best.t, &n, &l);
      if (t < kInf) {
        best.t = t, best.primitive = i, best.normal = n, best.local = l, best.kind = HitKind::primitive;
        found = true;
      }
    }
    // A hit inside this cell is final: later cells only hold farther surfaces.
    return !(found && best.t <= tb);
  });
  if (!found) return Hit{};
  return best;
}

bool RayCaster::occluded(const Vec3& o, const Vec3& d, double t_max, double t_min) const {
  bool blocked = false;
  prim_grid_.traverse(o, d, t_min, t_max, [&](int cell, double ta, double tb) {
    const double top = cell_top_[size_t(cell)];
    // Above this cell's content: go on, unless the ray is rising and above everything.
    if (o.z + d.z * ta > top && o.z + d.z * tb > top) return d.z < 0 || o.z + d.z * tb <= global_top_;
    for (int k = cell_start_[size_t(cell)]; k < cell_start_[size_t(cell) + 1]; ++k) {
      if (intersect_primitive(scene_.primitives[size_t(cell_items_[size_t(k)])], o, d, t_min, t_max, nullptr, nullptr) < kInf) {
        blocked = true;
        return false;
      }
    }
    return true;
  });
  return blocked;
}

namespace {

// The crossing of f in [a, b] with f(a) > 0 >= f(b), to a bracket of kGroundTol, its midpoint returned.
// Illinois (regula falsi whose end that stays twice in a row has its f halved): ~5 evaluations of the
// height field where bisection took 16, which was most of a frame's rendering time. f has jumps (the
// kerbs), where the secant crawls: any step that does not halve the bracket is followed by a bisection,
// so the bracket at least halves every two evaluations.
template <typename F>
double refine_crossing(const F& f, double a, double fa, double b, double fb) {
  constexpr double kGroundTol = 1e-5;  // metres along the ray; bisection of a 1 m step to 16 halvings gave 1.5e-5
  constexpr double kHeightTol = 1e-7;  // metres above / below the surface: the point is on it
  int kept = 0;                        // +1: b moved last time, -1: a moved last time
  bool bisect = false;
  for (int it = 0; it < 64 && b - a > kGroundTol; ++it) {
    const double width = b - a;
    double m = bisect ? 0.5 * (a + b) : b - fb * (b - a) / (fb - fa);  // fb - fa < 0: no division by zero
    if (!(m > a && m < b)) m = 0.5 * (a + b);                          // rounding at a tiny bracket
    const double fm = f(m);
    if (std::abs(fm) <= kHeightTol) return m;
    if (fm > 0) {
      a = m, fa = fm;
      if (kept == -1) fb *= 0.5;
      kept = -1;
    } else {
      b = m, fb = fm;
      if (kept == +1) fa *= 0.5;
      kept = +1;
    }
    bisect = b - a > 0.5 * width;
  }
  return 0.5 * (a + b);
}

}  // namespace

Hit RayCaster::intersect_ground(const Vec3& o, const Vec3& d, double t_max, double t_min) const {
  const Ground& g = scene_.ground;
  // Only the part of the ray inside the global height band can touch the ground.
  double t0 = t_min, t1 = t_max;
  if (std::abs(d.z) < 1e-14) {
    if (o.z > g.h_max || o.z < g.h_min) return Hit{};
  } else {
    double a = (g.h_min - o.z) / d.z, b = (g.h_max - o.z) / d.z;
    if (a > b) std::swap(a, b);
    t0 = std::max(t0, a), t1 = std::min(t1, b);
  }
  if (t0 > t1) return Hit{};
  const double rate = std::max(-d.z, 0.0) + g.lipschitz * std::hypot(d.x, d.y);
  const double two_steps = 2 * (g.curb + g.crown);
  Hit hit;
  ground_grid_.traverse(o, d, t0, t1, [&](int cell, double ta, double tb) {
    const double lo = ground_lo_[size_t(cell)], hi = ground_hi_[size_t(cell)];
    const double za = o.z + d.z * ta, zb = o.z + d.z * tb;
    if (std::min(za, zb) > hi) return true;  // above this cell's band
    if (std::max(za, zb) < lo) {             // wholly below it: the ray started under the ground
      hit.t = ta, hit.kind = HitKind::ground;
      return false;
    }
    // March from where the ray enters the band.
    double t = ta;
    if (za > hi && d.z < 0) t = std::max(ta, (hi - o.z) / d.z);
    auto f = [&](double tt) { const Vec3 p = o + d * tt; return p.z - g.height(p.x, p.y); };
    double ft = f(t);
    if (ft <= 0) {  // already below the surface at the cell entry (grazing ray met a kerb face)
      hit.t = t, hit.kind = HitKind::ground;
      return false;
    }
    while (t < tb) {
      // Conservative step: far above the surface the smooth-part bound alone is safe even with a
      // kerb; close to it, steps of <= 1 m cannot jump a whole road (>= 6 m) or sidewalk (>= 2 m).
      double step = ft > two_steps ? (ft - 0.5 * two_steps) / std::max(rate, 1e-6) : std::clamp(ft / std::max(rate, 1e-6), 0.02, 1.0);
      double tn = std::min(t + step, tb);
      const double fn = f(tn);
      if (fn <= 0) {
        hit.t = refine_crossing(f, t, ft, tn, fn), hit.kind = HitKind::ground;
        return false;
      }
      t = tn, ft = fn;
      if (tn >= tb) break;
    }
    return true;
  });
  if (hit.kind == HitKind::none || hit.t <= t_min) return Hit{};
  const Vec3 p = o + d * hit.t;
  // The smooth part's gradient exactly; the relief's by central differences 2 cm wide, so a hit
  // within 2 cm of a kerb gets the kerb face's steep normal (and no trigonometry: the waves were most
  // of the four height evaluations this took).
  const double e = 0.02;
  double gx, gy;
  g.base_gradient(p.x, p.y, gx, gy);
  gx += (g.relief(p.x + e, p.y) - g.relief(p.x - e, p.y)) / (2 * e);
  gy += (g.relief(p.x, p.y + e) - g.relief(p.x, p.y - e)) / (2 * e);
  hit.normal = normalized(Vec3{-gx, -gy, 1});
  if (dot(hit.normal, d) > 0) hit.normal = -hit.normal;
  hit.local = p;
  return hit;
}

Hit RayCaster::intersect(const Vec3& o, const Vec3& d, double t_max, double t_min) const {
  Hit best = intersect_primitives(o, d, t_max, t_min);
  const Hit ground = intersect_ground(o, d, std::min(t_max, best.t), t_min);
  if (ground.kind != HitKind::none && ground.t < best.t) return ground;
  return best;
}

}  // namespace vigt::synth
