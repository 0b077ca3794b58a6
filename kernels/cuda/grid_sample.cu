// Bilinear grid_sample; conventions: kernels/cpu/grid_sample.h, the determinism scheme of the
// backward: grid_sample.h here. Derivation: docs/derivations/grid_sample.md.
#include <cub/device/device_radix_sort.cuh>

#include "kernels/cuda/copy.h"
#include "kernels/cuda/grid_sample.h"
#include "kernels/cuda/launch.cuh"
#include "tensor/view.h"

namespace vigt::cuda {

namespace {

// Products and sums rounded one at a time (the CPU is built without FMA contraction).
__device__ __forceinline__ float mul_rn(float a, float b) { return __fmul_rn(a, b); }
__device__ __forceinline__ double mul_rn(double a, double b) { return __dmul_rn(a, b); }
__device__ __forceinline__ float add_rn(float a, float b) { return __fadd_rn(a, b); }
__device__ __forceinline__ double add_rn(double a, double b) { return __dadd_rn(a, b); }
__device__ __forceinline__ float sub_rn(float a, float b) { return __fsub_rn(a, b); }
__device__ __forceinline__ double sub_rn(double a, double b) { return __dsub_rn(a, b); }
__device__ __forceinline__ float div_rn(float a, float b) { return __fdiv_rn(a, b); }
__device__ __forceinline__ double div_rn(double a, double b) { return __ddiv_rn(a, b); }

template <typename T>
struct Sample {
  int64_t off[4];  // tap offsets into a plane (h * sh + w * sw), -1 outside the image
  int64_t pix[4];  // tap pixel index y * W + x, -1 outside
  T w[4];
  T ix, iy, ix0, iy0, dix, diy;
};

template <typename T>
__device__ void axis_coord(T g, int64_t size, GridPadding padding, bool ac, T& coord, T& dcoord) {
  if (ac) {
    coord = mul_rn(div_rn(add_rn(g, T(1)), T(2)), T(size - 1));
    dcoord = div_rn(T(size - 1), T(2));
  } else {
    coord = div_rn(sub_rn(mul_rn(add_rn(g, T(1)), T(size)), T(1)), T(2));
    dcoord = div_rn(T(size), T(2));
  }
  if (padding == GridPadding::border) {
    if (coord <= T(0)) {
      coord = T(0);
      dcoord = T(0);
    } else if (coord >= T(size - 1)) {
      coord = T(size - 1);
      dcoord = T(0);
    }
  }
}

template <typename T>
__device__ Sample<T> make_sample(T gx, T gy, int64_t h, int64_t w, int64_t sh, int64_t sw, GridPadding padding, bool ac) {
  Sample<T> s;
  axis_coord(gx, w, padding, ac, s.ix, s.dix);
  axis_coord(gy, h, padding, ac, s.iy, s.diy);
  s.ix0 = floor(s.ix);
  s.iy0 = floor(s.iy);
  const T ix1 = add_rn(s.ix0, T(1)), iy1 = add_rn(s.iy0, T(1));
  s.w[0] = mul_rn(sub_rn(ix1, s.ix), sub_rn(iy1, s.iy));
  s.w[1] = mul_rn(sub_rn(s.ix, s.ix0), sub_rn(iy1, s.iy));
  s.w[2] = mul_rn(sub_rn(ix1, s.ix), sub_rn(s.iy, s.iy0));
  s.w[3] = mul_rn(sub_rn(s.ix, s.ix0), sub_rn(s.iy, s.iy0));
  const bool finite = isfinite(s.ix0) && isfinite(s.iy0) && fabs(s.ix0) < T(1e15) && fabs(s.iy0) < T(1e15);
  const int64_t x0 = finite ? int64_t(s.ix0) : -2, y0 = finite ? int64_t(s.iy0) : -2;
  const int64_t xs[4] = {x0, x0 + 1, x0, x0 + 1}, ys[4] = {y0, y0, y0 + 1, y0 + 1};
#pragma unroll
  for (int k = 0; k < 4; ++k) {
    const bool in = finite && xs[k] >= 0 && xs[k] < w && ys[k] >= 0 && ys[k] < h;
    s.off[k] = in ? ys[k] * sh + xs[k] * sw : -1;
    s.pix[k] = in ? ys[k] * w + xs[k] : -1;
  }
  return s;
}

struct Geometry {
  int64_t n, c, h, w, ho, wo;
  int64_t xs[4], gs[4], gos[4];  // strides of x, grid, grad_out
  GridPadding padding;
  bool ac;
};

template <typename T>
__device__ __forceinline__ Sample<T> sample_of(const Geometry& g, const T* grid, int64_t q) {
  const int64_t p_count = g.ho * g.wo, n = q / p_count, p = q % p_count;
  const T* gp = grid + n * g.gs[0] + (p / g.wo) * g.gs[1] + (p % g.wo) * g.gs[2];
  return make_sample<T>(gp[0], gp[g.gs[3]], g.h, g.w, g.xs[2], g.xs[3], g.padding, g.ac);
}

// One thread per sample point, every channel (as the CPU): out[n, c, p] = sum of the 4 taps.
template <typename T>
__global__ void forward_kernel(Geometry g, const T* x, const T* grid, T* out) {
  const int64_t p_count = g.ho * g.wo, points = g.n * p_count;
  for (int64_t q = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; q < points; q += int64_t(gridDim.x) * blockDim.x) {
    const Sample<T> s = sample_of(g, grid, q);
    const int64_t n = q / p_count, p = q % p_count;
    const T* plane = x + n * g.xs[0];
    T* dst = out + n * g.c * p_count + p;
    for (int64_t c = 0; c < g.c; ++c, plane += g.xs[1], dst += p_count) {
      T v = T(0);
#pragma unroll
      for (int k = 0; k < 4; ++k)
        if (s.off[k] >= 0) v = add_rn(v, mul_rn(plane[s.off[k]], s.w[k]));
      *dst = v;
    }
  }
}

// Point sampling with both x and out channels-last (x [N, H, W, C] and out [N, Ho, Wo, C] in memory; g.xs
// are x's strides as [N, C, H, W], so xs[1] == 1): one warp per point, lanes across channels, so each
// tap's read and the store are C consecutive values. The per-point kernel above reads one float per
// 32-byte sector from an NCHW x and ran the decoder's two 300K-point x 256-channel samples at ~0.2 TB/s
// (1.7 ms each, bench/NOTES.md). Same taps, order and roundings as forward_kernel: the same bits.
template <typename T>
__global__ void forward_channels_last_kernel(Geometry g, const T* x, const T* grid, T* out) {
  const int64_t p_count = g.ho * g.wo, points = g.n * p_count;
  const int lane = int(threadIdx.x % 32);
  const int64_t warps = int64_t(gridDim.x) * (blockDim.x / 32);
  for (int64_t q = (int64_t(blockIdx.x) * blockDim.x + threadIdx.x) / 32; q < points; q += warps) {
    const Sample<T> s = sample_of(g, grid, q);
    const T* img = x + (q / p_count) * g.xs[0];
    T* dst = out + q * g.c;
    for (int64_t c = lane; c < g.c; c += 32) {
      T v = T(0);
#pragma unroll
      for (int k = 0; k < 4; ++k)
        if (s.off[k] >= 0) v = add_rn(v, mul_rn(img[s.off[k] + c], s.w[k]));
      dst[c] = v;
    }
  }
}

template <typename T>
__global__ void grid_grad_kernel(Geometry g, const T* gy, const T* x, const T* grid, T* gg) {
  const int64_t p_count = g.ho * g.wo, points = g.n * p_count;
  for (int64_t q = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; q < points; q += int64_t(gridDim.x) * blockDim.x) {
    const Sample<T> s = sample_of(g, grid, q);
    const int64_t n = q / p_count, p = q % p_count, ph = p / g.wo, pw = p % g.wo;
    const T ax[4] = {-sub_rn(add_rn(s.iy0, T(1)), s.iy), sub_rn(add_rn(s.iy0, T(1)), s.iy), -sub_rn(s.iy, s.iy0), sub_rn(s.iy, s.iy0)};
    const T ay[4] = {-sub_rn(add_rn(s.ix0, T(1)), s.ix), -sub_rn(s.ix, s.ix0), sub_rn(add_rn(s.ix0, T(1)), s.ix), sub_rn(s.ix, s.ix0)};
    double gix = 0, giy = 0;
    const T* plane = x + n * g.xs[0];
    const T* gout = gy + n * g.gos[0] + ph * g.gos[2] + pw * g.gos[3];
    for (int64_t c = 0; c < g.c; ++c, plane += g.xs[1], gout += g.gos[1]) {
      const double go = double(*gout);
#pragma unroll
      for (int k = 0; k < 4; ++k)
        if (s.off[k] >= 0) {
          const double v = __dmul_rn(double(plane[s.off[k]]), go);
          gix = __dadd_rn(gix, __dmul_rn(v, double(ax[k])));
          giy = __dadd_rn(giy, __dmul_rn(v, double(ay[k])));
        }
    }
    gg[q * 2] = T(__dmul_rn(gix, double(s.dix)));
    gg[q * 2 + 1] = T(__dmul_rn(giy, double(s.diy)));
  }
}

// Entry e = 4 q + k: key = global pixel (n * H * W + pix) of tap k of point q, or `invalid`
// (sorts last) when that tap is outside the image; weight[e] = the tap's bilinear weight.
template <typename T>
__global__ void tap_keys_kernel(Geometry g, const T* grid, uint32_t invalid, uint32_t* keys, uint32_t* entries, T* weights) {
  const int64_t p_count = g.ho * g.wo, points = g.n * p_count, plane = g.h * g.w;
  for (int64_t q = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; q < points; q += int64_t(gridDim.x) * blockDim.x) {
    const Sample<T> s = sample_of(g, grid, q);
    const int64_t n = q / p_count;
#pragma unroll
    for (int k = 0; k < 4; ++k) {
      keys[4 * q + k] = s.pix[k] >= 0 ? uint32_t(n * plane + s.pix[k]) : invalid;
      entries[4 * q + k] = uint32_t(4 * q + k);
      weights[4 * q + k] = s.w[k];
    }
  }
}

// start[pix] = first sorted position whose key is >= pix, for pix in [0, pixels].
__global__ void segment_starts_kernel(const uint32_t* keys, int64_t count, int64_t pixels, int64_t* start) {
  for (int64_t pix = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; pix <= pixels; pix += int64_t(gridDim.x) * blockDim.x) {
    int64_t lo = 0, hi = count;
    while (lo < hi) {
      const int64_t mid = (lo + hi) / 2;
      if (int64_t(keys[mid]) < pix) lo = mid + 1;
      else hi = mid;
    }
    start[pix] = lo;
  }
}

// grad_x = sum over each pixel's entries, in point order, of w * g; one thread per (n, c, pixel).
// CHANNEL_FASTEST: thread i = (n * H * W + pix) * C + c, for a gradient whose channels are contiguous
// (points, whose output is channels-last): a warp then walks one pixel's entries (warp-uniform bounds)
// and reads each entry's C gradients as one coalesced run instead of a 32-byte sector per value.
// Otherwise i = (n * C + c) * H * W + pix. Either way each element's sum is the same chain in the same
// order: the same bits.
template <typename T, bool CHANNEL_FASTEST>
__global__ void input_grad_kernel(Geometry g, const T* gy, const int64_t* start, const uint32_t* entries, const T* weights, T* gx) {
  const int64_t plane = g.h * g.w, total = g.n * g.c * plane, p_count = g.ho * g.wo;
  for (int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < total; i += int64_t(gridDim.x) * blockDim.x) {
    int64_t n, c, pix;
    if (CHANNEL_FASTEST) {
      c = i % g.c;
      const int64_t gp = i / g.c;
      n = gp / plane, pix = gp % plane;
    } else {
      pix = i % plane;
      const int64_t nc = i / plane;
      c = nc % g.c, n = nc / g.c;
    }
    const int64_t gpix = n * plane + pix;
    T acc = T(0);
    for (int64_t j = start[gpix]; j < start[gpix + 1]; ++j) {
      const uint32_t e = entries[j];
      const int64_t q = e / 4, p = q % p_count;
      const T go = gy[n * g.gos[0] + c * g.gos[1] + (p / g.wo) * g.gos[2] + (p % g.wo) * g.gos[3]];
      acc = add_rn(acc, mul_rn(weights[e], go));
    }
    gx[(n * g.c + c) * plane + pix] = acc;
  }
}

void check_shapes(const Tensor& x, const Tensor& grid, const char* op) {
  detail::require_cuda(op, {&x, &grid});
  if (x.dim() != 4 || grid.dim() != 4 || grid.size(3) != 2 || grid.size(0) != x.size(0))
    throw std::invalid_argument(std::string("kernels/cuda/grid_sample.cu: ") + op + ": expected x [N, C, H, W] and grid [N, Ho, Wo, 2], got x " +
                                shape_str(x.shape()) + " and grid " + shape_str(grid.shape()));
}

void check_contiguous_out(const Tensor& t, const Shape& expected, const char* what) {
  if (t.device() != Device::cuda || t.shape() != expected || !t.is_contiguous())
    throw std::invalid_argument(std::string("kernels/cuda/grid_sample.cu: ") + what + " must be a contiguous cuda " + shape_str(expected) + " tensor, got " +
                                shape_str(t.shape()));
}

Geometry geometry(const Tensor& x, const Tensor& grid, const Tensor& gy, GridPadding padding, bool ac) {
  Geometry g{x.size(0), x.size(1), x.size(2), x.size(3), grid.size(1), grid.size(2), {}, {}, {}, padding, ac};
  for (int d = 0; d < 4; ++d) {
    g.xs[d] = x.stride(d);
    g.gs[d] = grid.stride(d);
    g.gos[d] = gy.defined() ? gy.stride(d) : 0;
  }
  return g;
}

template <typename T>
void input_grad(const Geometry& g, const Tensor& gy, const Tensor& grid, const Tensor& gx) {
  const int64_t points = g.n * g.ho * g.wo, count = 4 * points, pixels = g.n * g.h * g.w;
  if (gx.numel() == 0) return;
  if (count >= int64_t(UINT32_MAX) || pixels >= int64_t(UINT32_MAX))
    throw std::invalid_argument("kernels/cuda/grid_sample.cu: grid_sample backward: more than 2^32 taps or pixels");
  // One workspace from the caching pool: keys, sorted keys, entries, sorted entries, weights, starts, cub scratch.
  size_t sort_bytes = 0;
  int end_bit = 1;
  while (end_bit < 32 && (uint64_t(1) << end_bit) <= uint64_t(pixels)) ++end_bit;  // `invalid` = pixels fits in end_bit bits
  VIGT_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(nullptr, sort_bytes, static_cast<const uint32_t*>(nullptr), static_cast<uint32_t*>(nullptr),
                                                  static_cast<const uint32_t*>(nullptr), static_cast<uint32_t*>(nullptr), count, 0, end_bit));
  auto align = [](size_t b) { return (b + 255) / 256 * 256; };
  const size_t u32 = align(size_t(count) * 4), wbytes = align(size_t(count) * sizeof(T)), sbytes = align(size_t(pixels + 1) * 8);
  Tensor work = empty({int64_t(4 * u32 + wbytes + sbytes + align(sort_bytes))}, DType::u8, Device::cuda);
  char* base = static_cast<char*>(work.raw_data());
  uint32_t* keys = reinterpret_cast<uint32_t*>(base);
  uint32_t* keys_sorted = reinterpret_cast<uint32_t*>(base + u32);
  uint32_t* entries = reinterpret_cast<uint32_t*>(base + 2 * u32);
  uint32_t* entries_sorted = reinterpret_cast<uint32_t*>(base + 3 * u32);
  T* weights = reinterpret_cast<T*>(base + 4 * u32);
  int64_t* start = reinterpret_cast<int64_t*>(base + 4 * u32 + wbytes);
  void* scratch = base + 4 * u32 + wbytes + sbytes;
  tap_keys_kernel<T><<<detail::grid_for(points), detail::kThreads>>>(g, grid.data<T>(), uint32_t(pixels), keys, entries, weights);
  detail::check_launch("grid_sample tap_keys");
  VIGT_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(scratch, sort_bytes, keys, keys_sorted, entries, entries_sorted, count, 0, end_bit));
  segment_starts_kernel<<<detail::grid_for(pixels + 1), detail::kThreads>>>(keys_sorted, count, pixels, start);
  detail::check_launch("grid_sample segment_starts");
  if (g.gos[1] == 1)
    input_grad_kernel<T, true><<<detail::grid_for(gx.numel()), detail::kThreads>>>(g, gy.data<T>(), start, entries_sorted, weights, gx.data<T>());
  else
    input_grad_kernel<T, false><<<detail::grid_for(gx.numel()), detail::kThreads>>>(g, gy.data<T>(), start, entries_sorted, weights, gx.data<T>());
  detail::check_launch("grid_sample input_grad");
}

}  // namespace

bool is_channels_last(const Tensor& t) {
  // [N, C, H, W] stored as [N, H, W, C]: exactly the strides of permute(contiguous [N, H, W, C], {0, 3, 1, 2}).
  const int64_t c = t.size(1), h = t.size(2), w = t.size(3);
  return t.stride(1) == 1 && t.stride(3) == c && t.stride(2) == w * c && t.stride(0) == h * w * c;
}

// x itself when it is channels-last, else a channels-last copy (same shape and values, from the pool).
Tensor channels_last_copy(const Tensor& x) {
  if (is_channels_last(x)) return x;
  Tensor xl = view::permute(empty({x.size(0), x.size(2), x.size(3), x.size(1)}, x.dtype(), Device::cuda), {0, 3, 1, 2});
  copy_strided(xl, x);
  return xl;
}

void grid_sample_forward(const Tensor& x, const Tensor& grid, GridPadding padding, bool align_corners, const Tensor& out) {
  check_shapes(x, grid, "grid_sample_forward");
  const Shape out_shape{x.size(0), x.size(1), grid.size(1), grid.size(2)};
  const bool channels_last = out.device() == Device::cuda && out.shape() == out_shape && is_channels_last(out);
  if (!channels_last) check_contiguous_out(out, out_shape, "grid_sample output");
  if (x.dtype() != grid.dtype() || out.dtype() != x.dtype()) throw std::invalid_argument("kernels/cuda/grid_sample.cu: dtypes differ");
  const int64_t points = x.size(0) * grid.size(1) * grid.size(2);
  if (points == 0) return;
  if (channels_last) {
    // x to channels-last first unless it is already: one pass over x (67 MB for the paper's BEV map, ~0.05 ms)
    // buys coalesced taps for every point. The copy goes back to the pool once its kernels are queued
    // (workspace.h's rule: one stream).
    const Tensor xl = channels_last_copy(x);
    const Geometry g = geometry(xl, grid, Tensor(), padding, align_corners);
    const unsigned blocks = detail::grid_for(points * 32);
    VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), "grid_sample", [&] {
      forward_channels_last_kernel<scalar_t><<<blocks, detail::kThreads>>>(g, xl.data<scalar_t>(), grid.data<scalar_t>(), out.data<scalar_t>());
      detail::check_launch("grid_sample forward (channels-last)");
    });
    return;
  }
  const Geometry g = geometry(x, grid, Tensor(), padding, align_corners);
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), "grid_sample", [&] {
    forward_kernel<scalar_t><<<detail::grid_for(points), detail::kThreads>>>(g, x.data<scalar_t>(), grid.data<scalar_t>(), out.data<scalar_t>());
    detail::check_launch("grid_sample forward");
  });
}

void grid_sample_backward(const Tensor& grad_out, const Tensor& x, const Tensor& grid, GridPadding padding, bool align_corners,
                          const Tensor& grad_x, const Tensor& grad_grid) {
  check_shapes(x, grid, "grid_sample_backward");
  detail::require_cuda("grid_sample_backward", {&grad_out, &grad_x, &grad_grid});
  if (grad_out.shape() != Shape{x.size(0), x.size(1), grid.size(1), grid.size(2)})
    throw std::invalid_argument("kernels/cuda/grid_sample.cu: grid_sample_backward: grad_out " + shape_str(grad_out.shape()) + ", expected " +
                                shape_str({x.size(0), x.size(1), grid.size(1), grid.size(2)}));
  const Geometry g = geometry(x, grid, grad_out, padding, align_corners);
  const int64_t points = g.n * g.ho * g.wo;
  VIGT_CUDA_DISPATCH_FLOATING(x.dtype(), "grid_sample_backward", [&] {
    using T = scalar_t;
    if (grad_x.defined()) {
      check_contiguous_out(grad_x, x.shape(), "grid_sample grad_x");
      if (points == 0) {
        cuda::fill(grad_x, 0.0);
      } else {
        input_grad<T>(g, grad_out, grid, grad_x);
      }
    }
    if (grad_grid.defined() && points > 0) {
      check_contiguous_out(grad_grid, grid.shape(), "grid_sample grad_grid");
      // A thread walks its point's channels in order: with x and the gradient channels-last those reads
      // are consecutive in the thread (8 channels a 32-byte sector) instead of one sector per value.
      // So when the gradient is channels-last (points, as the decoder hands it back), x is read from a
      // channels-last copy unless it already is one (the forward's rule). Same values, same order.
      const Tensor xl = g.gos[1] == 1 && x.size(1) > 1 ? channels_last_copy(x) : x;
      const Geometry gl = geometry(xl, grid, grad_out, padding, align_corners);
      grid_grad_kernel<T><<<detail::grid_for(points), detail::kThreads>>>(gl, grad_out.data<T>(), xl.data<T>(), grid.data<T>(), grad_grid.data<T>());
      detail::check_launch("grid_sample grid_grad");
    }
  });
}

}  // namespace vigt::cuda
