// The SIMD GELU (kernels/cpu/elementwise_avx512.cpp) against the exact formula in double, over the whole
// float range that matters, on every ISA this CPU has, plus its special values and its independence of
// where a run starts (thread split, strided fallback).
#include <doctest/doctest.h>

#include <omp.h>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/elementwise.h"
#include "tensor/tensor.h"
#include "tensor/view.h"

using namespace vigt;
using namespace vigt::cpu;

namespace {

std::vector<Isa> available_isas() {
  std::vector<Isa> isas;
  for (Isa isa : {Isa::scalar, Isa::avx2, Isa::avx512})
    if (int(isa) <= int(detected_isa())) isas.push_back(isa);
  return isas;
}

double phi_cdf(double x) { return 0.5 * std::erfc(-x / std::sqrt(2.0)); }
double gelu_ref(double x) { return x * phi_cdf(x); }
double gelu_grad_ref(double x) { return phi_cdf(x) + x * std::exp(-0.5 * x * x) / std::sqrt(2.0 * M_PI); }

// x on a fine grid over [-14, 14] (below -14 the value is under 1e-43, a float denormal) plus odd points.
Tensor grid(int64_t n) {
  Tensor x = empty({n});
  float* p = x.data<float>();
  for (int64_t i = 0; i < n; ++i) p[i] = float(-14.0 + 28.0 * double(i) / double(n - 1));
  return x;
}

// Forward error bound. SIMD path: the polynomial erfc has < 1.2e-7 relative error, the exp of the split
// argument ~2 ulp, the few multiplies 1 ulp each: ~4e-7, so 1e-6 relative, kept even in the negative
// tail (1 + erf(x) would have lost every digit there) down to where the value leaves the normal floats
// (|y| < 1e-30: Phi(x) is then a denormal; there an absolute 1e-36). libm path (scalar, avx2: the formula
// 0.5 x (1 + erf(x / sqrt2)) with glibc's erff, 2 ulp): 1 + erf rounds to ulp(1)/2 = 6e-8, times |x|/2,
// so 1e-6 relative plus 1e-7 max(1, |x|) absolute.
bool forward_ok(double x, double got, bool simd) {
  const double ref = gelu_ref(x), err = std::abs(got - ref);
  if (simd) return std::abs(ref) >= 1e-30 ? err <= 1e-6 * std::abs(ref) : err <= 1e-36;
  return err <= 1e-6 * std::abs(ref) + 1e-7 * std::max(1.0, std::abs(x));
}

}  // namespace

TEST_CASE("elementwise/gelu forward and backward against the double formula, every ISA") {
  const int64_t n = 200003;  // not a multiple of 16: the masked tail runs too
  const Tensor x = grid(n);
  const Tensor gy = full({n}, 1.0);
  for (Isa isa : available_isas()) {
    CAPTURE(isa_name(isa));
    IsaGuard guard(isa);
    Tensor y = empty({n}), gx = empty({n});
    unary(UnaryOp::gelu, x, y);
    unary_backward(UnaryOp::gelu, gy, x, y, gx);
    const float* xp = x.data<float>();
    const float* yp = y.data<float>();
    const float* gp = gx.data<float>();
    // Forward: forward_ok. Backward: Phi + x phi cancels to 0 near x = -0.75, so an absolute floor of
    // 1e-7 (the derivative is O(1) elsewhere) on top of the same 1e-6 relative bound, on every path.
    const bool simd = isa == Isa::avx512;
    int64_t bad_y = 0, at_y = 0, at_g = 0;
    double worst_g = 0;
    for (int64_t i = 0; i < n; ++i) {
      const double xv = xp[i];
      const double rg = gelu_grad_ref(xv);
      if (!forward_ok(xv, yp[i], simd)) bad_y++, at_y = i;
      const double eg = std::abs(gp[i] - rg) / (0.1 + std::abs(rg));  // <= 1e-6 means |err| <= 1e-7 + 1e-6 |ref|
      if (eg > worst_g) worst_g = eg, at_g = i;
    }
    INFO("forward off at x = " << xp[at_y] << ": " << yp[at_y] << " vs " << gelu_ref(xp[at_y]));
    INFO("worst backward at x = " << xp[at_g] << ": " << gp[at_g] << " vs " << gelu_grad_ref(xp[at_g]));
    CHECK(bad_y == 0);
    CHECK(worst_g <= 1e-6);
  }
}

TEST_CASE("elementwise/gelu special values, every ISA") {
  const float inf = std::numeric_limits<float>::infinity(), nan = std::numeric_limits<float>::quiet_NaN();
  const std::vector<float> in = {0.0f, -0.0f, inf, -inf, nan, 30.0f, -30.0f, 1e-30f, -1e-30f};
  for (Isa isa : available_isas()) {
    CAPTURE(isa_name(isa));
    IsaGuard guard(isa);
    Tensor x = empty({int64_t(in.size())}), y = empty({int64_t(in.size())}), gx = empty({int64_t(in.size())});
    for (size_t i = 0; i < in.size(); ++i) x.data<float>()[i] = in[i];
    unary(UnaryOp::gelu, x, y);
    unary_backward(UnaryOp::gelu, full({int64_t(in.size())}, 1.0), x, y, gx);
    const float* yp = y.data<float>();
    const float* gp = gx.data<float>();
    CHECK(yp[0] == 0.0f);
    CHECK(yp[2] == inf);
    CHECK(std::isnan(yp[3]));  // -inf * Phi(-inf) = -inf * 0, as the formula in libm gives
    CHECK(std::isnan(yp[4]));
    CHECK(std::isnan(gp[4]));
    CHECK(yp[5] == 30.0f);
    CHECK(std::abs(yp[6]) == 0.0f);
    CHECK(gp[0] == doctest::Approx(0.5).epsilon(1e-6));
    CHECK(gp[5] == 1.0f);
    CHECK(std::abs(gp[6]) < 1e-40f);  // e^-450: 0, or the smallest denormal after the exp's clamp
    CHECK(yp[7] == doctest::Approx(0.5e-30).epsilon(1e-6));
  }
}

TEST_CASE("elementwise/gelu does not depend on where a run starts or on the strides") {
  // The same values through a strided view (libm path on every ISA) and through offset contiguous runs:
  // with the SIMD path every lane is computed alone, so offsets must give bitwise equal results, and the
  // strided path must agree within the accuracy bound above.
  const int64_t n = 4099;
  const Tensor x = grid(n);
  Tensor y = empty({n});
  unary(UnaryOp::gelu, x, y);
  for (int64_t off : {1, 5, 13}) {
    const Tensor xs = view::narrow(x, 0, off, n - off);
    Tensor ys = empty({n - off});
    unary(UnaryOp::gelu, xs, ys);
    int64_t diff = 0;
    for (int64_t i = 0; i < n - off; ++i) diff += ys.data<float>()[i] != y.data<float>()[i + off];
    CHECK_MESSAGE(diff == 0, "offset " << off);
  }
  Tensor wide = empty({n, 2});
  for (int64_t i = 0; i < n; ++i) wide.data<float>()[2 * i] = x.data<float>()[i];
  const Tensor strided = view::select(wide, 1, 0);  // stride 2
  Tensor ys = empty({n});
  unary(UnaryOp::gelu, strided, ys);
  for (int64_t i = 0; i < n; ++i) REQUIRE(forward_ok(x.data<float>()[i], ys.data<float>()[i], false));
}

TEST_CASE("elementwise/column_sums: against a double loop, bitwise equal on every ISA and thread count") {
  // Products of two floats are exact in double and every path adds them in row order in double, so the
  // scalar loop, the AVX-512 one and any thread split must agree bitwise; the double reference (same
  // order) rounded to float is then the exact expected value.
  const int64_t rows = 517, cols = 203, ld = 211;  // odd sizes: partial 64-column blocks, masked lanes
  Tensor abuf = empty({rows, ld}), bbuf = empty({rows, ld});
  for (int64_t i = 0; i < rows * ld; ++i) {
    abuf.data<float>()[i] = float(std::sin(0.37 * double(i)));
    bbuf.data<float>()[i] = float(std::cos(0.11 * double(i)));
  }
  const Tensor a = view::narrow(abuf, 1, 3, cols), b = view::narrow(bbuf, 1, 5, cols);
  std::vector<float> ref_ab(cols), ref_a(cols);
  for (int64_t j = 0; j < cols; ++j) {
    double sab = 0, sa = 0;
    for (int64_t i = 0; i < rows; ++i) {
      const double av = abuf.data<float>()[i * ld + 3 + j], bv = bbuf.data<float>()[i * ld + 5 + j];
      sab += av * bv;
      sa += av;
    }
    ref_ab[j] = float(sab), ref_a[j] = float(sa);
  }
  for (Isa isa : available_isas()) {
    IsaGuard guard(isa);
    for (int threads : {1, 2}) {
      CAPTURE(isa_name(isa));
      CAPTURE(threads);
      omp_set_num_threads(threads);
      Tensor out_ab = empty({cols}), out_a = empty({cols});
      column_sums(a, b, out_ab);
      column_sums(a, Tensor(), out_a);
      int64_t diff = 0;
      for (int64_t j = 0; j < cols; ++j) diff += (out_ab.data<float>()[j] != ref_ab[j]) + (out_a.data<float>()[j] != ref_a[j]);
      CHECK(diff == 0);
    }
  }
  omp_set_num_threads(omp_get_num_procs());
  CHECK_THROWS_WITH_AS(column_sums(view::transpose(a, 0, 1), Tensor(), empty({rows})), doctest::Contains("kernels/cpu/elementwise.cpp"), std::invalid_argument);
}
