// Bilinear grid_sample and its two gradients; see grid_sample.h for the conventions.
//
// With tx = ix - floor(ix), ty = iy - floor(iy) and the four taps v00 (nw), v01 (ne), v10 (sw), v11 (se):
//   out       = v00 (1-tx)(1-ty) + v01 tx (1-ty) + v10 (1-tx) ty + v11 tx ty
//   d out/dix = (v01 - v00)(1-ty) + (v11 - v10) ty
//   d out/diy = (v10 - v00)(1-tx) + (v11 - v01) tx
// (with v = 0 for taps outside the image under zeros padding), and the grid gradient is
// d out/dix * d ix/d g per axis, summed over channels with grad_out as weights.
// Derivation: docs/derivations/grid_sample.md
#include "kernels/cpu/grid_sample.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

namespace vigt::cpu {

namespace {

constexpr int64_t kParallelElems = 1 << 14;

// One axis: the (possibly clamped) pixel coordinate and d coordinate / d grid.
template <typename T>
struct AxisCoord {
  T coord;
  T dcoord;
};

template <typename T>
AxisCoord<T> pixel_coord(T g, int64_t size, GridPadding padding, bool align_corners) {
  AxisCoord<T> a;
  if (align_corners) {
    a.coord = (g + T(1)) / T(2) * T(size - 1);
    a.dcoord = T(size - 1) / T(2);
  } else {
    a.coord = ((g + T(1)) * T(size) - T(1)) / T(2);
    a.dcoord = T(size) / T(2);
  }
  if (padding == GridPadding::border) {
    // The border itself counts as clamped (gradient 0), as PyTorch's clip_coordinates_set_grad.
    if (a.coord <= T(0)) {
      a.coord = T(0);
      a.dcoord = T(0);
    } else if (a.coord >= T(size - 1)) {
      a.coord = T(size - 1);
      a.dcoord = T(0);
    }
  }
  return a;
}

// The 2x2 taps of one sample point: offsets into a plane (-1 where the tap is outside the image)
// and the bilinear weights, as PyTorch forms them: nw = (ix_se - ix)(iy_se - iy), etc.
template <typename T>
struct Sample {
  int64_t off[4];  // nw, ne, sw, se
  T w[4];
  T ix, iy, ix0, iy0;  // coordinate and its floor
  T dix, diy;          // d coordinate / d grid
};

template <typename T>
Sample<T> make_sample(T gx, T gy, int64_t h, int64_t w, int64_t sh, int64_t sw, GridPadding padding, bool align_corners) {
  const AxisCoord<T> cx = pixel_coord(gx, w, padding, align_corners), cy = pixel_coord(gy, h, padding, align_corners);
  Sample<T> s;
  s.ix = cx.coord, s.iy = cy.coord, s.dix = cx.dcoord, s.diy = cy.dcoord;
  s.ix0 = std::floor(s.ix), s.iy0 = std::floor(s.iy);
  const T ix1 = s.ix0 + T(1), iy1 = s.iy0 + T(1);
  s.w[0] = (ix1 - s.ix) * (iy1 - s.iy);
  s.w[1] = (s.ix - s.ix0) * (iy1 - s.iy);
  s.w[2] = (ix1 - s.ix) * (s.iy - s.iy0);
  s.w[3] = (s.ix - s.ix0) * (s.iy - s.iy0);
  // NaN or huge coordinates: no tap is inside, the sample is 0 (and its taps get no gradient).
  const bool finite = std::isfinite(s.ix0) && std::isfinite(s.iy0) && std::abs(s.ix0) < T(1e15) && std::abs(s.iy0) < T(1e15);
  const int64_t x0 = finite ? int64_t(s.ix0) : -2, y0 = finite ? int64_t(s.iy0) : -2;
  const int64_t xs[4] = {x0, x0 + 1, x0, x0 + 1}, ys[4] = {y0, y0, y0 + 1, y0 + 1};
  for (int k = 0; k < 4; ++k) s.off[k] = (finite && xs[k] >= 0 && xs[k] < w && ys[k] >= 0 && ys[k] < h) ? ys[k] * sh + xs[k] * sw : -1;
  return s;
}

struct GridView {
  int64_t sn, sh, sw, s2;
};

// Sampling points (a 1 x P grid, the decoder's case) reads x channels-last, so a tap's C values are
// contiguous instead of H * W apart: x itself when it already is, else a copy ([N, H, W, C], made once
// per call: 0.5 MB for the tiny decoder's 32 x 64 x 64 map, against the ~4 C scattered reads per point
// it saves). The arithmetic and its order per element are the plane path's, so the bits are the same.
bool points_path(const Tensor& grid, int64_t channels) { return grid.size(1) == 1 && channels >= 4; }

template <typename T>
Tensor channels_last_copy(const Tensor& x) {  // [N, H, W, C] contiguous
  const Shape xs = x.strides();  // Tensor::stride(d) checks d: not in a loop
  const int64_t n_img = x.size(0), c_count = x.size(1), h = x.size(2), w = x.size(3);
  Tensor t = empty({n_img, h, w, c_count}, x.dtype());
  const T* src = x.data<T>();
  T* dst = t.data<T>();
  for (int64_t n = 0; n < n_img; ++n)
    for (int64_t c = 0; c < c_count; ++c)
      for (int64_t y = 0; y < h; ++y)
        for (int64_t xx = 0; xx < w; ++xx)
          dst[((n * h + y) * w + xx) * c_count + c] = src[n * xs[0] + c * xs[1] + y * xs[2] + xx * xs[3]];
  return t;
}

// x as channels-last: strides {n, c, h, w} of the data actually read (x's own when its channels are
// contiguous), with `keep` holding a copy when one was made.
template <typename T>
const T* channels_last(const Tensor& x, Tensor& keep, int64_t (&st)[4]) {
  if (x.stride(1) == 1) {
    for (int d = 0; d < 4; ++d) st[d] = x.stride(d);
    return x.data<T>();
  }
  keep = channels_last_copy<T>(x);
  const int64_t c_count = x.size(1), h = x.size(2), w = x.size(3);
  st[0] = h * w * c_count, st[1] = 1, st[2] = w * c_count, st[3] = c_count;
  return keep.data<T>();
}

void check_shapes(const Tensor& x, const Tensor& grid, const char* op) {
  if (x.dim() != 4 || grid.dim() != 4 || grid.size(3) != 2 || grid.size(0) != x.size(0))
    throw std::invalid_argument(std::string("kernels/cpu/grid_sample.cpp: ") + op + ": expected x [N, C, H, W] and grid [N, Ho, Wo, 2], got x " +
                                shape_str(x.shape()) + " and grid " + shape_str(grid.shape()));
}

void check_contiguous_out(const Tensor& t, const Shape& expected, const char* what) {
  if (t.shape() != expected || !t.is_contiguous())
    throw std::invalid_argument(std::string("kernels/cpu/grid_sample.cpp: ") + what + " must be a contiguous " + shape_str(expected) + " tensor, got " +
                                shape_str(t.shape()));
}

template <typename T>
void forward_typed(const Tensor& x, const Tensor& grid, GridPadding padding, bool ac, const Tensor& out) {
  const Shape xs = x.strides(), os = out.strides();  // Tensor::stride(d) checks d: not in a loop
  const int64_t n_img = x.size(0), c_count = x.size(1), h = x.size(2), w = x.size(3), ho = grid.size(1), wo = grid.size(2);
  const int64_t p_count = ho * wo, points = n_img * p_count;
  const T* xp = x.data<T>();
  const T* gp = grid.data<T>();
  T* op = out.data<T>();
  const GridView gv{grid.stride(0), grid.stride(1), grid.stride(2), grid.stride(3)};
  if (points_path(grid, c_count)) {
    Tensor keep;
    int64_t st[4];
    const T* xl = channels_last<T>(x, keep, st);
    const std::vector<T> zero_row(size_t(c_count), T(0));
    auto sample_point = [&](int64_t q) {
      const int64_t n = q / p_count, p = q % p_count;
      const T* g = gp + n * gv.sn + p * gv.sw;
      const Sample<T> s = make_sample<T>(g[0], g[gv.s2], h, w, st[2], st[3], padding, ac);
      // A missing tap reads a row of zeros with weight 0: it adds +0, which leaves every partial sum as
      // the plane path's skip does (the sum starts at +0, so it is never -0), and no NaN weight of an
      // unusable coordinate is ever multiplied in.
      const T* __restrict r[4];
      T wt[4];
      for (int k = 0; k < 4; ++k) {
        r[k] = s.off[k] >= 0 ? xl + n * st[0] + s.off[k] : zero_row.data();
        wt[k] = s.off[k] >= 0 ? s.w[k] : T(0);
      }
      T* __restrict dst = op + n * os[0] + p * os[3];
      const int64_t so = os[1];
      if (so == 1) {  // the op's channels-last output: one contiguous run, vectorized
        for (int64_t c = 0; c < c_count; ++c) dst[c] = (((T(0) + r[0][c] * wt[0]) + r[1][c] * wt[1]) + r[2][c] * wt[2]) + r[3][c] * wt[3];
      } else {
        for (int64_t c = 0; c < c_count; ++c) dst[c * so] = (((T(0) + r[0][c] * wt[0]) + r[1][c] * wt[1]) + r[2][c] * wt[2]) + r[3][c] * wt[3];
      }
    };
    if (points * c_count >= kParallelElems && points > 1 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
      for (int64_t q = 0; q < points; ++q) sample_point(q);
    } else {
      for (int64_t q = 0; q < points; ++q) sample_point(q);
    }
    return;
  }
  auto point = [&](int64_t q) {
    const int64_t n = q / p_count, p = q % p_count;
    const T* g = gp + n * gv.sn + (p / wo) * gv.sh + (p % wo) * gv.sw;
    const Sample<T> s = make_sample<T>(g[0], g[gv.s2], h, w, xs[2], xs[3], padding, ac);
    const T* plane = xp + n * xs[0];
    T* dst = op + n * os[0] + (p / wo) * os[2] + (p % wo) * os[3];
    for (int64_t c = 0; c < c_count; ++c, plane += xs[1], dst += os[1]) {
      T v = T(0);
      for (int k = 0; k < 4; ++k)
        if (s.off[k] >= 0) v += plane[s.off[k]] * s.w[k];
      *dst = v;
    }
  };
  if (points * c_count >= kParallelElems && points > 1 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (int64_t q = 0; q < points; ++q) point(q);
  } else {
    for (int64_t q = 0; q < points; ++q) point(q);
  }
}

template <typename T>
void grid_grad_typed(const Tensor& gy, const Tensor& x, const Tensor& grid, GridPadding padding, bool ac, const Tensor& grad_grid) {
  const Shape xs = x.strides(), gys = gy.strides();  // Tensor::stride(d) checks d: not in a loop
  const int64_t n_img = x.size(0), c_count = x.size(1), h = x.size(2), w = x.size(3), ho = grid.size(1), wo = grid.size(2);
  const int64_t p_count = ho * wo, points = n_img * p_count;
  const T* xp = x.data<T>();
  const T* gp = grid.data<T>();
  const T* gyp = gy.data<T>();
  T* gg = grad_grid.data<T>();
  const GridView gv{grid.stride(0), grid.stride(1), grid.stride(2), grid.stride(3)};
  // Points read x channels-last (see points_path); other grids read it as it is.
  Tensor keep;
  int64_t st[4] = {xs[0], xs[1], xs[2], xs[3]};
  if (points_path(grid, c_count)) xp = channels_last<T>(x, keep, st);
  auto point = [&](int64_t q) {
    const int64_t n = q / p_count, p = q % p_count, ph = p / wo, pw = p % wo;
    const T* g = gp + n * gv.sn + ph * gv.sh + pw * gv.sw;
    const Sample<T> s = make_sample<T>(g[0], g[gv.s2], h, w, st[2], st[3], padding, ac);
    // Per-tap factors of d out / d ix and d out / d iy (the formulas in the file comment).
    const T ax[4] = {-(s.iy0 + T(1) - s.iy), (s.iy0 + T(1) - s.iy), -(s.iy - s.iy0), (s.iy - s.iy0)};
    const T ay[4] = {-(s.ix0 + T(1) - s.ix), -(s.ix - s.ix0), (s.ix0 + T(1) - s.ix), (s.ix - s.ix0)};
    double gix = 0, giy = 0;
    const T* plane = xp + n * st[0];
    const T* gout = gyp + n * gys[0] + ph * gys[2] + pw * gys[3];
    for (int64_t c = 0; c < c_count; ++c, plane += st[1], gout += gys[1]) {
      const double go = double(*gout);
      for (int k = 0; k < 4; ++k)
        if (s.off[k] >= 0) {
          const double v = double(plane[s.off[k]]) * go;
          gix += v * double(ax[k]);
          giy += v * double(ay[k]);
        }
    }
    gg[q * 2] = T(gix * double(s.dix));
    gg[q * 2 + 1] = T(giy * double(s.diy));
  };
  if (points * c_count >= kParallelElems && points > 1 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (int64_t q = 0; q < points; ++q) point(q);
  } else {
    for (int64_t q = 0; q < points; ++q) point(q);
  }
}

template <typename T>
void input_grad_typed(const Tensor& gy, const Tensor& grid, GridPadding padding, bool ac, const Tensor& grad_x) {
  const Shape gys = gy.strides();  // Tensor::stride(d) checks d: not in a loop
  const int64_t n_img = grad_x.size(0), c_count = grad_x.size(1), h = grad_x.size(2), w = grad_x.size(3), ho = grid.size(1), wo = grid.size(2);
  const int64_t p_count = ho * wo, planes = n_img * c_count, plane_size = h * w;
  const T* gp = grid.data<T>();
  const T* gyp = gy.data<T>();
  T* gx = grad_x.data<T>();
  const GridView gv{grid.stride(0), grid.stride(1), grid.stride(2), grid.stride(3)};
  if (points_path(grid, c_count)) {
    // Points scatter into a channels-last accumulator, each tap's C values contiguous. Threads split
    // the channels in runs of 16 (a cache line of floats), each walks every point in order and adds
    // only into its own channels: every element gets the plane path's additions in the plane path's
    // order (point by point, tap by tap), so the bits are the same at any thread count.
    Tensor acc = zeros({n_img, h, w, c_count}, grad_x.dtype());
    T* ap = acc.data<T>();
    auto run_channels = [&](int64_t c0, int64_t c1) {
      T go[16];  // the point's incoming gradients for this run, read once (they may be far apart)
      for (int64_t n = 0; n < n_img; ++n)
        for (int64_t p = 0; p < p_count; ++p) {
          const T* g = gp + n * gv.sn + p * gv.sw;
          const Sample<T> s = make_sample<T>(g[0], g[gv.s2], h, w, w * c_count, c_count, padding, ac);
          const T* gout = gyp + n * gys[0] + p * gys[3];
          for (int64_t c = c0; c < c1; ++c) go[c - c0] = gout[c * gys[1]];
          T* base = ap + n * plane_size * c_count;
          for (int k = 0; k < 4; ++k)
            if (s.off[k] >= 0) {
              T* __restrict row = base + s.off[k] + c0;
              for (int64_t c = 0; c < c1 - c0; ++c) row[c] += s.w[k] * go[c];
            }
        }
    };
    const int64_t runs = (c_count + 15) / 16;
    if (runs > 1 && planes * p_count >= kParallelElems && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
      for (int64_t r = 0; r < runs; ++r) run_channels(r * 16, std::min(c_count, r * 16 + 16));
    } else {
      for (int64_t r = 0; r < runs; ++r) run_channels(r * 16, std::min(c_count, r * 16 + 16));
    }
    auto to_planes = [&](int64_t q) {  // plane q = (n, c) of grad_x from the accumulator
      const int64_t n = q / c_count, c = q % c_count;
      const T* src = ap + n * plane_size * c_count + c;
      T* dst = gx + q * plane_size;
      for (int64_t i = 0; i < plane_size; ++i) dst[i] = src[i * c_count];
    };
    if (planes > 1 && planes * plane_size >= kParallelElems && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
      for (int64_t q = 0; q < planes; ++q) to_planes(q);
    } else {
      for (int64_t q = 0; q < planes; ++q) to_planes(q);
    }
    return;
  }
  // Thread t owns planes [q0, q1) of the flattened (n, c) list and walks every point of the images
  // those planes belong to, computing each point's taps once for all its planes.
  auto run = [&](int64_t q0, int64_t q1) {
    std::fill(gx + q0 * plane_size, gx + q1 * plane_size, T(0));
    for (int64_t n = q0 / c_count; n < n_img && n * c_count < q1; ++n) {
      const int64_t c0 = std::max(q0, n * c_count) - n * c_count, c1 = std::min(q1, (n + 1) * c_count) - n * c_count;
      for (int64_t p = 0; p < p_count; ++p) {
        const int64_t ph = p / wo, pw = p % wo;
        const T* g = gp + n * gv.sn + ph * gv.sh + pw * gv.sw;
        const Sample<T> s = make_sample<T>(g[0], g[gv.s2], h, w, w, 1, padding, ac);
        const T* gout = gyp + n * gys[0] + ph * gys[2] + pw * gys[3];
        for (int64_t c = c0; c < c1; ++c) {
          const T go = gout[c * gys[1]];
          T* plane = gx + (n * c_count + c) * plane_size;
          for (int k = 0; k < 4; ++k)
            if (s.off[k] >= 0) plane[s.off[k]] += s.w[k] * go;
        }
      }
    }
  };
  if (planes * p_count >= kParallelElems && planes > 1 && !omp_in_parallel()) {
#pragma omp parallel
    {
      const int64_t nt = omp_get_num_threads(), t = omp_get_thread_num();
      const int64_t chunk = (planes + nt - 1) / nt;
      const int64_t q0 = std::min(planes, t * chunk), q1 = std::min(planes, q0 + chunk);
      if (q0 < q1) run(q0, q1);
    }
  } else {
    run(0, planes);
  }
}

}  // namespace

void grid_sample_forward(const Tensor& x, const Tensor& grid, GridPadding padding, bool align_corners, const Tensor& out) {
  check_shapes(x, grid, "grid_sample_forward");
  const Shape out_shape{x.size(0), x.size(1), grid.size(1), grid.size(2)};
  // out: contiguous [N, C, Ho, Wo], or channels-last (stored [N, Ho, Wo, C]: the op's layout for points).
  const bool channels_last_out = out.shape() == out_shape && out.stride(1) == 1 && out.stride(3) == out.size(1) &&
                                 out.stride(2) == out.size(3) * out.size(1) && out.stride(0) == out.size(2) * out.size(3) * out.size(1);
  if (!channels_last_out) check_contiguous_out(out, out_shape, "grid_sample output");
  VIGT_DISPATCH_FLOATING(x.dtype(), "grid_sample", [&] { forward_typed<scalar_t>(x, grid, padding, align_corners, out); });
}

void grid_sample_backward(const Tensor& grad_out, const Tensor& x, const Tensor& grid, GridPadding padding, bool align_corners,
                          const Tensor& grad_x, const Tensor& grad_grid) {
  check_shapes(x, grid, "grid_sample_backward");
  if (grad_out.shape() != Shape{x.size(0), x.size(1), grid.size(1), grid.size(2)})
    throw std::invalid_argument("kernels/cpu/grid_sample.cpp: grid_sample_backward: grad_out " + shape_str(grad_out.shape()) + ", expected " +
                                shape_str({x.size(0), x.size(1), grid.size(1), grid.size(2)}));
  VIGT_DISPATCH_FLOATING(x.dtype(), "grid_sample_backward", [&] {
    if (grad_x.defined()) {
      check_contiguous_out(grad_x, x.shape(), "grid_sample grad_x");
      input_grad_typed<scalar_t>(grad_out, grid, padding, align_corners, grad_x);
    }
    if (grad_grid.defined()) {
      check_contiguous_out(grad_grid, grid.shape(), "grid_sample grad_grid");
      grid_grad_typed<scalar_t>(grad_out, x, grid, padding, align_corners, grad_grid);
    }
  });
}

}  // namespace vigt::cpu
