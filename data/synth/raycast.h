#pragma once
// Ray casting against a Scene (domain.md 5.5.1): a uniform 2-D grid over the world (4 m cells)
// holds each primitive in every cell its bounding box touches, and a 2-D DDA walks the cells a
// ray crosses, so a ray tests ~5-15 primitives instead of hundreds. The height-field ground has
// its own coarse grid of height bounds: the ray only marches (and then refines the crossing) inside the
// cells whose height band it actually passes through.
//
// Everything here is in the world frame of the scene (scene.h); the callers (camera renderer,
// LiDAR simulator, tests) convert their ego-frame rays with Scene::ego_to_world.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "data/synth/scene.h"

namespace vigt::synth {

enum class HitKind : uint8_t { none, ground, primitive };

struct Hit {
  HitKind kind = HitKind::none;
  double t = std::numeric_limits<double>::infinity();  // metres along the unit direction
  int primitive = -1;  // index into Scene::primitives for kind == primitive
  Vec3 normal;         // world frame, unit, facing the ray's origin side
  Vec3 local;          // primitive-frame hit point (texture coordinates); world point for the ground
};

// A 2-D grid over world xy: cell (i, j) covers [x0 + i*cell, x0 + (i+1)*cell) x [y0 + j*cell, ...).
struct Grid2D {
  double x0 = 0, y0 = 0, cell = 4;
  int nx = 0, ny = 0;
  // Calls visit(cell_index, t_enter, t_exit) for each cell the ray o + t d crosses within
  // [t_min, t_max], in order; stops when visit returns false.
  template <typename Visit>
  void traverse(const Vec3& o, const Vec3& d, double t_min, double t_max, Visit visit) const;
};

class RayCaster {
 public:
  // Builds the grids for `scene`, which must outlive the caster.
  explicit RayCaster(const Scene& scene);

  // Closest hit of the ray origin + t * dir with t in (t_min, t_max].
  //   origin: world frame, metres; dir: world frame, unit length.
  Hit intersect(const Vec3& origin, const Vec3& dir, double t_max, double t_min = 1e-4) const;
  // True when any primitive blocks the ray within (t_min, t_max) (shadow rays; the ground is not
  // tested: its slopes stay under ~3 deg so it cannot shadow itself at sun elevations >= 20 deg).
  bool occluded(const Vec3& origin, const Vec3& dir, double t_max, double t_min = 1e-4) const;
  // Closest ground hit only.
  Hit intersect_ground(const Vec3& origin, const Vec3& dir, double t_max, double t_min = 1e-4) const;
  // Closest primitive hit only.
  Hit intersect_primitives(const Vec3& origin, const Vec3& dir, double t_max, double t_min = 1e-4) const;

  const Scene& scene() const { return scene_; }

 private:
  const Scene& scene_;
  Grid2D prim_grid_;
  std::vector<int> cell_start_, cell_items_;
  std::vector<float> cell_top_;   // highest primitive top in each cell (sky rays skip cells)
  double global_top_ = -1e30;     // highest primitive top overall
  Grid2D ground_grid_;
  std::vector<float> ground_lo_, ground_hi_;  // conservative height band per ground cell
};

// Ray against one primitive (world frame). Returns the entry distance in (t_min, t_max] or +inf;
// fills normal (world, unit) and the local hit point when hit.
double intersect_primitive(const Primitive& p, const Vec3& origin, const Vec3& dir, double t_min, double t_max,
                           Vec3* normal, Vec3* local);

template <typename Visit>
void Grid2D::traverse(const Vec3& o, const Vec3& d, double t_min, double t_max, Visit visit) const {
  // Clip to the grid rectangle.
  double t0 = t_min, t1 = t_max;
  const double x1 = x0 + nx * cell, y1 = y0 + ny * cell;
  const double lo[2] = {x0, y0}, hi[2] = {x1, y1}, oo[2] = {o.x, o.y}, dd[2] = {d.x, d.y};
  for (int a = 0; a < 2; ++a) {
    if (std::abs(dd[a]) < 1e-12) {
      if (oo[a] < lo[a] || oo[a] >= hi[a]) return;
      continue;
    }
    double ta = (lo[a] - oo[a]) / dd[a], tb = (hi[a] - oo[a]) / dd[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta), t1 = std::min(t1, tb);
  }
  if (t0 > t1) return;
  const double px = o.x + d.x * t0, py = o.y + d.y * t0;
  int ix = std::min(nx - 1, std::max(0, int(std::floor((px - x0) / cell))));
  int iy = std::min(ny - 1, std::max(0, int(std::floor((py - y0) / cell))));
  const int sx = d.x > 0 ? 1 : -1, sy = d.y > 0 ? 1 : -1;
  const double inf = std::numeric_limits<double>::infinity();
  const double dtx = std::abs(d.x) < 1e-12 ? inf : cell / std::abs(d.x);
  const double dty = std::abs(d.y) < 1e-12 ? inf : cell / std::abs(d.y);
  double tx = std::abs(d.x) < 1e-12 ? inf : (x0 + (ix + (sx > 0 ? 1 : 0)) * cell - o.x) / d.x;
  double ty = std::abs(d.y) < 1e-12 ? inf : (y0 + (iy + (sy > 0 ? 1 : 0)) * cell - o.y) / d.y;
  double t_enter = t0;
  while (true) {
    const double t_exit = std::min(std::min(tx, ty), t1);
    if (!visit(ix * ny + iy, t_enter, t_exit)) return;
    if (t_exit >= t1) return;
    t_enter = t_exit;
    if (tx < ty) {
      ix += sx, tx += dtx;
      if (ix < 0 || ix >= nx) return;
    } else {
      iy += sy, ty += dty;
      if (iy < 0 || iy >= ny) return;
    }
  }
}

}  // namespace vigt::synth
