// AVX-512 packers of the implicit-GEMM convolution (see conv_internal.h for the column matrix and
// the two panel layouts). Built with the AVX-512 flags (kernels/cpu/CMakeLists.txt) and reached only
// when active_isa() is avx512.
//
// A run of 16 consecutive output pixels q0 .. q0+15 covers one or a few output rows ("segments"). For a
// column-matrix row r = (c, ki, kj), the lanes of one segment read consecutive input columns of input row
// iy = oy*sh - ph + ki, so each segment is one masked unaligned load; the mask drops the lanes whose
// input column falls into the left/right padding, a segment whose iy is in the top/bottom padding is
// skipped. Segments and masks depend only on the pixels and kj, so they are built once per panel.
// GCC 12 false positive: the unpack/shuffle intrinsics pass _mm512_undefined_ps() (which initialises
// itself with itself) as the unused merge source, and once inlined into transpose16 GCC reports it.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include <immintrin.h>

#include <algorithm>
#include <cstdint>

#include "kernels/cpu/conv_internal.h"
#include "kernels/cpu/simd_avx512.h"

namespace vigt::cpu::conv_detail {

using avx512::transpose16;

namespace {

constexpr int kNR = 32;  // B micropanel width of the 12 x 32 kernel

struct Segment {
  int64_t iy0;  // input row of ki = 0: oy*sh - ph
  int64_t col;  // element offset (within the input row) of lane 0's column for kj = 0
  __mmask16 mask[kImplicitMaxKw];  // lanes of this segment whose input column is inside, per kj
};

struct LaneGroup {
  int count = 0;
  Segment seg[16];
};

// Valid output columns per kernel column: ox in [lo[kj], hi[kj]) reads input column ox - pw + kj in [0, w).
struct ColumnRanges {
  int64_t lo[kImplicitMaxKw], hi[kImplicitMaxKw];
  explicit ColumnRanges(const ImplicitImage& im) {
    for (int64_t kj = 0; kj < im.kw; ++kj) {
      lo[kj] = std::max<int64_t>(0, im.pw - kj);
      hi[kj] = std::max(lo[kj], std::min(im.wo, im.w + im.pw - kj));
    }
  }
};

inline __mmask16 lane_range(int64_t a, int64_t b) {  // lanes [a, b) of 16, empty when b <= a
  if (b <= a) return 0;
  return __mmask16((uint32_t(1) << b) - (uint32_t(1) << a));
}

// An unmasked load that stays one: GCC would fold load + blend into a masked load (vmovups m, zmm{k}),
// which is the slow instruction this avoids.
inline __m512 plain_load(const float* p) {
  __m512 v = _mm512_loadu_ps(p);
  asm("" : "+v"(v));
  return v;
}

// One past the last element of the image view: every address in [base, last) lies in its buffer.
inline const float* view_end(const ImplicitImage& im) {
  return im.base + ((im.c - 1) * im.plane_stride + (im.h - 1) * im.row_stride + im.w);
}

// Segments of the lanes l < nl holding pixels q0 + l.
void build_group(const ImplicitImage& im, const ColumnRanges& cr, int64_t q0, int nl, LaneGroup& lg) {
  lg.count = 0;
  int64_t l = 0;
  while (l < nl) {
    const int64_t q = q0 + l, oy = q / im.wo, ox0 = q % im.wo;
    const int64_t cnt = std::min<int64_t>(nl - l, im.wo - ox0);
    Segment& s = lg.seg[lg.count++];
    s.iy0 = oy * im.sh - im.ph;
    s.col = ox0 - l - im.pw;
    for (int64_t kj = 0; kj < im.kw; ++kj)
      s.mask[kj] = lane_range(l + std::max<int64_t>(0, cr.lo[kj] - ox0), l + std::min(cnt, cr.hi[kj] - ox0));
    l += cnt;
  }
}

// The 16 lanes of column-matrix row (plane, ki, kj) for one lane group; lanes outside it are zero.
inline __m512 load_row(const ImplicitImage& im, const float* last, const LaneGroup& lg, const float* plane, int64_t ki, int64_t kj) {
  __m512 v = _mm512_setzero_ps();
  for (int s = 0; s < lg.count; ++s) {
    const Segment& sg = lg.seg[s];
    const int64_t iy = sg.iy0 + ki;
    if (uint64_t(iy) >= uint64_t(im.h)) continue;
    // Lane l reads plane[iy*row_stride + col + kj + l]; the masked-off lanes (padding) are not accessed.
    const float* p = plane + (iy * im.row_stride + sg.col + kj);
    const __mmask16 m = sg.mask[kj];
    // Masked loads cost several times a plain one here (measured: 30 % of a 32-channel conv's time went
    // to them). Inside the view's span [base, last) a plain load is safe - the padding lanes then read
    // neighbouring elements of the same buffer, which the blend drops; only at the span's ends the
    // masked load is needed, so that no lane touches memory outside the tensor.
    if (p >= im.base && p + 16 <= last) v = _mm512_mask_mov_ps(v, m, plain_load(p));
    else if (m != 0) v = _mm512_mask_loadu_ps(v, m, p);
  }
  return v;
}

// The fast path, for a lane group of at most one segment (the pixels lie in one output row: always
// for Wo a multiple of 16): each kernel tap t = ki*kw + kj is then one load at a fixed offset from the
// channel's plane, with one lane mask (zero when the tap's input row is padding), so a row of the
// column matrix costs one load and one blend, without the per-segment bookkeeping of load_row.
constexpr int64_t kMaxTaps = 64;

struct TapTable {
  int64_t off[kMaxTaps];
  __mmask16 mask[kMaxTaps];
};

bool fast_path_ok(const ImplicitImage& im, const LaneGroup& lg) { return lg.count <= 1 && im.kh * im.kw <= kMaxTaps; }

void build_taps(const ImplicitImage& im, const LaneGroup& lg, TapTable& t) {
  for (int64_t ki = 0; ki < im.kh; ++ki)
    for (int64_t kj = 0; kj < im.kw; ++kj) {
      const int64_t tap = ki * im.kw + kj;
      if (lg.count == 0) {
        t.off[tap] = 0, t.mask[tap] = 0;
        continue;
      }
      const Segment& sg = lg.seg[0];
      const int64_t iy = sg.iy0 + ki;
      const bool inside = uint64_t(iy) < uint64_t(im.h);
      t.off[tap] = inside ? iy * im.row_stride + sg.col + kj : 0;
      t.mask[tap] = inside ? sg.mask[kj] : __mmask16(0);
    }
}

inline __m512 load_tap(const float* plane, const TapTable& t, int64_t tap, const float* base, const float* last) {
  const __mmask16 m = t.mask[tap];
  const float* p = plane + t.off[tap];
  if (p >= base && p + 16 <= last) return _mm512_maskz_mov_ps(m, plain_load(p));
  return _mm512_maskz_loadu_ps(m, p);
}

// Row index r -> (c, ki, kj), advanced one row at a time.
struct RowCursor {
  int64_t c, ki, kj;
  RowCursor(const ImplicitImage& im, int64_t r) : c(r / (im.kh * im.kw)), ki((r / im.kw) % im.kh), kj(r % im.kw) {}
  void next(const ImplicitImage& im) {
    if (++kj == im.kw) {
      kj = 0;
      if (++ki == im.kh) ki = 0, ++c;
    }
  }
};

}  // namespace

void pack_col_avx512(const gemm_detail::GemmArgs<float>& g, int64_t j0, int64_t nv, int64_t p0, int64_t kc, float* dst) {
  const ImplicitImage& im = *reinterpret_cast<const ImplicitImage*>(g.b);
  const ColumnRanges cr(im);
  const float* last = view_end(im);
  LaneGroup lg[2];
  build_group(im, cr, j0, int(std::min<int64_t>(16, nv)), lg[0]);
  build_group(im, cr, j0 + 16, int(std::max<int64_t>(0, nv - 16)), lg[1]);
  if (fast_path_ok(im, lg[0]) && fast_path_ok(im, lg[1])) {
    TapTable t0, t1;
    build_taps(im, lg[0], t0);
    build_taps(im, lg[1], t1);
    const int64_t taps = im.kh * im.kw;
    int64_t c = p0 / taps, tap = p0 % taps;
    const float* plane = im.base + c * im.plane_stride;
    for (int64_t p = 0; p < kc; ++p) {
      _mm512_store_ps(dst + p * kNR, load_tap(plane, t0, tap, im.base, last));
      _mm512_store_ps(dst + p * kNR + 16, load_tap(plane, t1, tap, im.base, last));
      if (++tap == taps) tap = 0, plane += im.plane_stride;
    }
    return;
  }
  RowCursor rc(im, p0);
  for (int64_t p = 0; p < kc; ++p, rc.next(im)) {
    const float* plane = im.base + rc.c * im.plane_stride;
    _mm512_store_ps(dst + p * kNR, load_row(im, last, lg[0], plane, rc.ki, rc.kj));
    _mm512_store_ps(dst + p * kNR + 16, load_row(im, last, lg[1], plane, rc.ki, rc.kj));
  }
}

void pack_col_t_avx512(const gemm_detail::GemmArgs<float>& g, int64_t j0, int64_t nv, int64_t p0, int64_t kc, float* dst) {
  const ImplicitImage& im = *reinterpret_cast<const ImplicitImage*>(g.b);
  const ColumnRanges cr(im);
  const float* last = view_end(im);
  LaneGroup lg;
  TapTable taps;
  for (int64_t q = 0; q < kc; q += 16) {
    const int nl = int(std::min<int64_t>(16, kc - q));
    build_group(im, cr, p0 + q, nl, lg);
    const bool fast = fast_path_ok(im, lg);
    if (fast) build_taps(im, lg, taps);
    for (int half = 0; half < 2; ++half) {
      const int64_t rows = std::clamp<int64_t>(nv - 16 * half, 0, 16);
      if (rows == 0) {
        for (int l = 0; l < nl; ++l) _mm512_store_ps(dst + (q + l) * kNR + 16 * half, _mm512_setzero_ps());
        continue;
      }
      const float* planes[16];
      int64_t kis[16], kjs[16], tap_of[16];
      RowCursor rc(im, j0 + 16 * half);
      for (int i = 0; i < rows; ++i, rc.next(im))
        planes[i] = im.base + rc.c * im.plane_stride, kis[i] = rc.ki, kjs[i] = rc.kj, tap_of[i] = rc.ki * im.kw + rc.kj;
      __m512 r[16];
      if (fast) {
#pragma GCC unroll 16
        for (int i = 0; i < 16; ++i) r[i] = i < rows ? load_tap(planes[i], taps, tap_of[i], im.base, last) : _mm512_setzero_ps();
      } else {
#pragma GCC unroll 16
        for (int i = 0; i < 16; ++i) r[i] = i < rows ? load_row(im, last, lg, planes[i], kis[i], kjs[i]) : _mm512_setzero_ps();
      }
      transpose16(r);
      for (int l = 0; l < nl; ++l) _mm512_store_ps(dst + (q + l) * kNR + 16 * half, r[l]);
    }
  }
}

}  // namespace vigt::cpu::conv_detail
