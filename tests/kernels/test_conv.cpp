// The CPU convolution kernels in float: the implicit-GEMM path (AVX-512) and the explicit im2col path
// (any other ISA, strided columns, stride > 1 in width), forward and all three gradients, against naive
// double loops. The op tests (tests/ops/test_conv.cpp) gradcheck in f64, which never reaches the float
// implicit path, so its backward is checked here.
//
// Exact check: inputs are small integers (|v| <= 3), so every product, every partial sum (|.| <= 9 K
// with K <= 2^12 here, far below 2^24) and the bias add is an integer exactly representable in float.
// The float result then does not depend on the summation order, the blocking or the thread split:
// any correct kernel returns bitwise the double reference, and any indexing bug (a wrong tap, a lost
// padding mask, a panel boundary off by one) shows up as a mismatch.
#include <doctest/doctest.h>
#include <omp.h>

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "kernels/cpu/conv.h"
#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/gemm_block_sizes.h"
#include "tensor/tensor.h"
#include "tensor/view.h"

using namespace vigt;
using vigt::cpu::Conv2dGeometry;

namespace {

struct Case {
  int64_t n, c, h, w, o;
  Conv2dGeometry g;
  bool bias;
};

std::string label(const Case& k) {
  return "N" + std::to_string(k.n) + " C" + std::to_string(k.c) + " " + std::to_string(k.h) + "x" + std::to_string(k.w) + " O" +
         std::to_string(k.o) + " k" + std::to_string(k.g.kh) + "x" + std::to_string(k.g.kw) + " s" + std::to_string(k.g.sh) + "x" +
         std::to_string(k.g.sw) + " p" + std::to_string(k.g.ph) + "x" + std::to_string(k.g.pw);
}

// Integers in [-3, 3] as float.
Tensor small_ints(const Shape& shape, std::mt19937& rng) {
  Tensor t = empty(shape, DType::f32);
  std::uniform_int_distribution<int> d(-3, 3);
  float* p = t.data<float>();
  for (int64_t i = 0; i < t.numel(); ++i) p[i] = float(d(rng));
  return t;
}

std::vector<float> floats(const Tensor& t) {
  std::vector<float> v;
  for (double d : to_vector(t)) v.push_back(float(d));
  return v;
}

struct Result {
  std::vector<float> y, gx, gw, gb;
};

// Naive loops in double over contiguous x [N,C,H,W], w [O,C,kh,kw], gy [N,O,Ho,Wo].
Result reference(const Case& k, const Tensor& x, const Tensor& w, const Tensor& b, const Tensor& gy, int64_t ho, int64_t wo) {
  const Conv2dGeometry& g = k.g;
  Result r;
  r.y.assign(size_t(k.n * k.o * ho * wo), 0.0f);
  r.gx.assign(size_t(x.numel()), 0.0f);
  r.gw.assign(size_t(w.numel()), 0.0f);
  r.gb.assign(size_t(k.o), 0.0f);
  std::vector<double> gx(r.gx.size(), 0.0), gw(r.gw.size(), 0.0);
  const float *xp = x.data<float>(), *wp = w.data<float>(), *gyp = gy.data<float>();
  for (int64_t n = 0; n < k.n; ++n)
    for (int64_t o = 0; o < k.o; ++o)
      for (int64_t oy = 0; oy < ho; ++oy)
        for (int64_t ox = 0; ox < wo; ++ox) {
          double s = k.bias ? double(b.data<float>()[o]) : 0.0;
          const double go = gyp[((n * k.o + o) * ho + oy) * wo + ox];
          for (int64_t c = 0; c < k.c; ++c)
            for (int64_t i = 0; i < g.kh; ++i)
              for (int64_t j = 0; j < g.kw; ++j) {
                const int64_t iy = oy * g.sh - g.ph + i, ix = ox * g.sw - g.pw + j;
                if (iy < 0 || iy >= k.h || ix < 0 || ix >= k.w) continue;
                const int64_t xi = ((n * k.c + c) * k.h + iy) * k.w + ix, wi = ((o * k.c + c) * g.kh + i) * g.kw + j;
                s += double(xp[xi]) * double(wp[wi]);
                gx[size_t(xi)] += go * double(wp[wi]);
                gw[size_t(wi)] += go * double(xp[xi]);
              }
          r.y[size_t(((n * k.o + o) * ho + oy) * wo + ox)] = float(s);
          r.gb[size_t(o)] += float(go);
        }
  for (size_t i = 0; i < gx.size(); ++i) r.gx[i] = float(gx[i]);
  for (size_t i = 0; i < gw.size(); ++i) r.gw[i] = float(gw[i]);
  return r;
}

// The kernels on (possibly strided) views of the same values.
Result run_kernels(const Case& k, const Tensor& x, const Tensor& w, const Tensor& b, const Tensor& gy, int64_t ho, int64_t wo) {
  Result r;
  Tensor y = empty({k.n, k.o, ho, wo}, DType::f32);
  cpu::conv2d_forward(x, w, k.bias ? b : Tensor(), k.g, y);
  Tensor gx = empty(x.shape(), DType::f32), gw = empty(w.shape(), DType::f32), gb = empty({k.o}, DType::f32);
  cpu::conv2d_backward(gy, x, w, k.g, gx, gw, gb);
  r.y = floats(y), r.gx = floats(gx), r.gw = floats(gw), r.gb = floats(gb);
  return r;
}

// x as a view with padded row and plane strides (row stride w+3, plane stride (h+1)*(w+3)): the implicit
// packer must follow the strides, not assume a dense image.
Tensor padded_view(const Tensor& x) {
  const int64_t n = x.size(0), c = x.size(1), h = x.size(2), w = x.size(3);
  Tensor big = zeros({n, c, h + 1, w + 3}, DType::f32);
  Tensor v = view::narrow(view::narrow(big, 2, 0, h), 3, 1, w);
  copy_into(v, x);
  return v;
}

void check_case(const Case& k, uint32_t seed) {
  int64_t ho, wo;
  cpu::conv2d_output_size(k.g, k.h, k.w, ho, wo, "test");
  std::mt19937 rng(seed);
  const Tensor x = small_ints({k.n, k.c, k.h, k.w}, rng), w = small_ints({k.o, k.c, k.g.kh, k.g.kw}, rng);
  const Tensor b = small_ints({k.o}, rng), gy = small_ints({k.n, k.o, ho, wo}, rng);
  const Result want = reference(k, x, w, b, gy, ho, wo);
  for (bool strided : {false, true}) {
    CAPTURE(strided);
    const Result got = run_kernels(k, strided ? padded_view(x) : x, w, b, gy, ho, wo);
    CHECK(got.y == want.y);
    CHECK(got.gx == want.gx);
    CHECK(got.gw == want.gw);
    CHECK(got.gb == want.gb);
  }
}

std::vector<Case> cases() {
  auto geo = [](int64_t kh, int64_t kw, int64_t sh, int64_t sw, int64_t ph, int64_t pw) {
    Conv2dGeometry g;
    g.kh = kh, g.kw = kw, g.sh = sh, g.sw = sw, g.ph = ph, g.pw = pw;
    return g;
  };
  return {
      // 3x3 pad 1, the DPT's conv, at widths below, at and across the 16-lane vectors and the 32-pixel panels,
      // with O and C across the 12-row and 32-column tiles.
      {1, 32, 8, 8, 32, geo(3, 3, 1, 1, 1, 1), true},
      {1, 13, 16, 16, 25, geo(3, 3, 1, 1, 1, 1), false},
      {2, 7, 9, 37, 14, geo(3, 3, 1, 1, 1, 1), true},
      {1, 5, 5, 1, 3, geo(3, 3, 1, 1, 1, 1), true},     // one pixel wide: 16 segments per vector
      {1, 3, 3, 5, 2, geo(3, 3, 1, 1, 1, 1), false},    // fewer pixels than one vector
      {1, 6, 20, 24, 13, geo(3, 3, 1, 1, 0, 0), true},  // no padding
      {1, 4, 12, 11, 5, geo(3, 3, 1, 1, 2, 2), true},   // padding = k - 1 (the input gradient's pad is 0)
      {1, 4, 7, 9, 6, geo(3, 3, 1, 1, 3, 1), true},     // padding > k - 1: input gradient by col2im
      {1, 3, 10, 13, 4, geo(5, 5, 1, 1, 2, 2), true},
      {1, 5, 9, 17, 7, geo(1, 3, 1, 1, 0, 1), true},
      {1, 6, 17, 18, 9, geo(3, 3, 2, 1, 1, 1), true},   // row stride 2: implicit forward/grad_w, col2im grad_x
      {1, 6, 17, 18, 9, geo(3, 3, 2, 2, 1, 1), true},   // stride 2: explicit im2col
      {1, 3, 28, 42, 10, geo(14, 14, 14, 14, 0, 0), true},  // patch embedding
      {2, 9, 6, 7, 11, geo(1, 1, 1, 1, 0, 0), true},    // 1x1: the plain GEMM
      {1, 40, 12, 12, 20, geo(3, 3, 1, 1, 1, 1), true}, // K = 360 crosses the small KC below mid-kernel
      // Column matrices over conv.cpp's small-path limit (2^16 panel floats): the packed driver, for the
      // forward, the weight gradient (k = Ho*Wo > 512) and the flipped-kernel input gradient.
      {1, 20, 40, 40, 14, geo(3, 3, 1, 1, 1, 1), true},
      {1, 16, 70, 8, 13, geo(3, 3, 1, 1, 1, 1), false},  // Wo = 8: two output rows per 16-lane vector
      {2, 9, 33, 45, 26, geo(3, 3, 1, 1, 0, 1), true},
  };
}

}  // namespace

TEST_CASE("kernels/conv2d float forward and gradients are exact on integer inputs, every ISA") {
  std::vector<cpu::Isa> isas = {cpu::Isa::scalar};
  if (cpu::detected_isa() >= cpu::Isa::avx2) isas.push_back(cpu::Isa::avx2);
  if (cpu::detected_isa() >= cpu::Isa::avx512) isas.push_back(cpu::Isa::avx512);
  uint32_t seed = 1;
  for (cpu::Isa isa : isas) {
    const cpu::IsaGuard guard(isa);
    CAPTURE(cpu::isa_name(isa));
    for (const Case& k : cases()) {
      CAPTURE(label(k));
      check_case(k, seed++);
    }
  }
}

TEST_CASE("kernels/conv2d float is exact across GEMM block boundaries") {
  // KC 40 splits the column-matrix rows in the middle of a (c, ki, kj) kernel, MC 24 and NC 64 give
  // several row blocks and pixel blocks per image: the packers must restart correctly at any offset.
  const cpu::GemmBlockSizeOverride blocks(40, 24, 64);
  uint32_t seed = 100;
  for (const Case& k : cases()) {
    CAPTURE(label(k));
    check_case(k, seed++);
  }
}

TEST_CASE("kernels/conv2d float gives the same bits at 1 and 2 threads") {
  // Random reals (rounding depends on the order): the thread split (over M or N, never K) must not
  // change any element. Sizes above the 4 MFLOP threshold so that 2 threads really run.
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> d(-1, 1);
  auto fill = [&](const Shape& s) {
    Tensor t = empty(s, DType::f32);
    for (int64_t i = 0; i < t.numel(); ++i) t.data<float>()[i] = d(rng);
    return t;
  };
  // 32x32 maps: the packed driver; 12x12 with 96 outputs: the small path (panels <= 2^16 floats) at
  // 8 MFLOP, above the 2-thread threshold.
  const Case all[] = {{2, 48, 32, 32, 32, Conv2dGeometry{3, 3, 1, 1, 1, 1}, true},
                      {2, 48, 32, 32, 96, Conv2dGeometry{3, 3, 1, 1, 1, 1}, true},
                      {1, 32, 12, 12, 96, Conv2dGeometry{3, 3, 1, 1, 1, 1}, true}};
  for (const Case& k : all) {
    CAPTURE(label(k));
    const int64_t ho = k.h, wo = k.w;  // 3x3 pad 1
    const Tensor x = fill({k.n, k.c, k.h, k.w}), w = fill({k.o, k.c, 3, 3}), b = fill({k.o}), gy = fill({k.n, k.o, ho, wo});
    auto at = [&](int threads) {
      const int before = omp_get_max_threads();
      omp_set_num_threads(threads);
      Result r = run_kernels(k, x, w, b, gy, ho, wo);
      omp_set_num_threads(before);
      return r;
    };
    const Result one = at(1), two = at(2);
    CHECK(one.y == two.y);
    CHECK(one.gx == two.gx);
    CHECK(one.gw == two.gw);
    CHECK(one.gb == two.gb);
  }
}
